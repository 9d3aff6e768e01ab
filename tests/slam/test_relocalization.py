"""Relocalization: a frame is found among keyframes of real data, and a frame of another place is not."""

from __future__ import annotations

import numpy as np

from drivers.threedmatch import ThreeDMatchSource
from drivers.tum import TumFolderSource
from slam.camera import CameraModel
from slam.config import CameraConfig
from slam.evaluation import associate
from slam.features import FeatureOdometry
from slam.keyframes import Keyframe, sparse_cloud, thumbnail_descriptor
from slam.place_recognition import PlaceRecognizer
from slam.pose_graph import edge_residual
from slam.relocalization import Relocalizer
from slam.trajectory_io import Trajectory


def _prepared(source):
    cam = CameraModel.from_config(source.intrinsics, CameraConfig())
    return [cam.prepare(f) for f in source]


def _keyframe(kid, frame, T, feats):
    d = np.asarray(frame.depth, np.float32) / np.float32(frame.depth_scale)
    f = feats.extract(np.asarray(frame.colour), d, frame.intrinsics, frame.stamp_ns)
    p, n = sparse_cloud(d, frame.intrinsics)
    return Keyframe(kid, frame.index, frame.stamp_ns, T, 0, f, thumbnail_descriptor(np.asarray(frame.colour)), p, n)


def test_a_frame_is_found_among_keyframes_at_its_true_pose(fr1_desk9, threedmatch5):
    src = TumFolderSource.open(fr1_desk9)
    frames = _prepared(src)
    est = Trajectory(np.array([f.stamp_ns for f in frames]), np.stack([np.eye(4)] * len(frames)))
    gt, _ = associate(src.groundtruth(), est, max_diff_s=0.02)
    feats = FeatureOdometry(1000, depth_max_m=3.0)
    keyframes = [_keyframe(k, frames[i], gt.poses[i], feats) for k, i in enumerate((0, 4, 8))]
    T_world = {k.id: k.T_odom_camera for k in keyframes}
    reloc = Relocalizer(PlaceRecognizer())
    query = _keyframe(-1, frames[6], np.eye(4), feats)
    found = reloc.locate(query, keyframes, T_world)
    assert found is not None
    T, match = found
    assert match.i in (1, 2)  # a neighbour in time, not the far first keyframe
    m, deg = edge_residual(np.eye(4), T, gt.poses[6])
    assert m < 0.03 and deg < 2.0, (m, deg)
    # a frame of another room is not placed in this map
    other = _prepared(ThreeDMatchSource.open(threedmatch5))[2]
    assert reloc.locate(_keyframe(-1, other, np.eye(4), feats), keyframes, T_world) is None
