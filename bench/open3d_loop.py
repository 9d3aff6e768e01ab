#!/usr/bin/env python3
"""The anchor: Open3D's own dense RGB-D SLAM loop, configured as its t_reconstruction_system
example runs it (frame-to-model point-to-plane, voxel 3/512 m, 16^3 blocks, depth_max 3 m,
truncation 8 voxels, raw images without undistortion, tracking from the previous pose).

usage: open3d_loop.py TUM_FOLDER OUT.tum [--device CPU:0] [--json OUT.json] [--undistort] [--depth-max 3.0]
(--undistort --depth-max 2.2: the tuned configuration, a second anchor)
Prints and writes: frames, seconds, fps, peak_rss_mb.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from drivers.tum import TumFolderSource  # noqa: E402  (same association and intrinsics as fusemap)
from slam.camera import CameraModel  # noqa: E402
from slam.trajectory_io import Trajectory, write_tum  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--device", default="CPU:0")
    ap.add_argument("--json")
    ap.add_argument("--undistort", action="store_true", help="remove the lens distortion first (OpenCV remap, depth nearest)")
    ap.add_argument("--depth-max", type=float, default=3.0)
    a = ap.parse_args()
    src = TumFolderSource.open(a.data)
    dev = o3c.Device(a.device)
    K = src.intrinsics
    camera = CameraModel(K, undistort=True, depth_max_m=10.0) if a.undistort and K.has_distortion else None
    if camera is not None:
        K = camera.intrinsics
    intr = o3c.Tensor(K.matrix, dtype=o3c.float64)
    voxel, depth_max, depth_diff, trunc = 3.0 / 512, a.depth_max, 0.07, 8.0
    T = o3c.Tensor(np.eye(4))
    model = o3d.t.pipelines.slam.Model(voxel, 16, 40000, T, dev)
    frame = o3d.t.pipelines.slam.Frame(K.height, K.width, intr, dev)
    ray = o3d.t.pipelines.slam.Frame(K.height, K.width, intr, dev)
    stamps, poses = [], []
    t0 = time.perf_counter()
    for i, (ts, frgb, _, fdep) in enumerate(src.pairs):
        depth = o3d.t.io.read_image(str(src.root / fdep))
        colour = o3d.t.io.read_image(str(src.root / frgb))
        if camera is not None:  # the tuned configuration: undistorted images
            depth = o3d.t.geometry.Image(o3c.Tensor(cv2.remap(depth.as_tensor().numpy(), *camera._maps, cv2.INTER_NEAREST)))
            colour = o3d.t.geometry.Image(o3c.Tensor(cv2.remap(colour.as_tensor().numpy(), *camera._maps, cv2.INTER_LINEAR)))
        frame.set_data_from_image("depth", depth.to(dev))
        frame.set_data_from_image("color", colour.to(dev))
        if i > 0:
            r = model.track_frame_to_model(frame, ray, src.depth_scale, depth_max, depth_diff)
            T = T @ r.transformation
        stamps.append(int(round(ts * 1e9)))
        poses.append(T.cpu().numpy())
        model.update_frame_pose(i, T)
        model.integrate(frame, src.depth_scale, depth_max, trunc)
        model.synthesize_model_frame(ray, src.depth_scale, 0.1, depth_max, trunc, False)
    seconds = time.perf_counter() - t0
    write_tum(a.out, Trajectory(np.array(stamps, dtype=np.int64), np.array(poses)))
    rec = {
        "frames": len(stamps),
        "seconds": round(seconds, 3),
        "fps": round(len(stamps) / seconds, 3),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "device": a.device,
    }
    print(json.dumps(rec))
    if a.json:
        Path(a.json).write_text(json.dumps(rec, indent=2))


if __name__ == "__main__":
    main()
