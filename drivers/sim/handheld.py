"""A hand-held camera in a simulated world that follows a given real trajectory.

The real motion of a TUM recording (its ground truth, e.g. freiburg1_rpy or freiburg1_xyz)
is replayed from the world's usual start, camera at hand height, with the chosen depth
camera's noise (Kinect v1: structured light, sigma growing with z squared) and the timing of
a real sensor: frames every 1/fps s with jitter of a few milliseconds, each rendered at the
pose of its own capture time. The folder is a TUM RGB-D folder (``rgb/``, ``depth/``,
``rgb.txt``, ``depth.txt``, ``groundtruth.txt``) with ``camera.yaml``: no wheels, no IMU, so
``fusemap map`` tracks it with vision alone, as it tracks the real recording.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import numpy.typing as npt
import yaml
from scipy.spatial.transform import Rotation, Slerp

from drivers.sim.camera import base_camera_transform, camera_model
from drivers.sim.config import NoiseConfig, RobotConfig, SimError
from drivers.sim.motion import script_for
from drivers.sim.noise import NoiseBank, apply_colour_noise, apply_depth_noise
from drivers.sim.renderer import Renderer
from drivers.sim.worlds import make_world
from slam.trajectory_io import Trajectory, read_tum

TUM_DEPTH_SCALE = 5000.0
HAND_HEIGHT_M = 1.3  # the camera's height above the floor at the start
TIMING_JITTER_S = 0.002  # std of a frame's capture time about its nominal 1/fps slot


@dataclass(frozen=True)
class HandheldSummary:
    path: Path
    n_frames: int
    duration_s: float
    path_length_m: float
    rotation_deg: float


def poses_at(traj: Trajectory, times_s: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(N, 4, 4) the trajectory interpolated at ``times_s`` seconds after its first stamp
    (positions linearly, rotations by slerp; of repeated stamps the last pose is kept)."""
    t = (traj.stamps_ns - traj.stamps_ns[0]) / 1e9
    keep = np.append(np.diff(t) > 0, True)
    t, P = t[keep], traj.poses[keep]
    if len(t) < 2:
        raise SimError("a hand-held trajectory needs at least two poses at different times")
    times_s = np.clip(times_s, t[0], t[-1])
    out = np.tile(np.eye(4), (len(times_s), 1, 1))
    out[:, :3, :3] = Slerp(t, Rotation.from_matrix(P[:, :3, :3]))(times_s).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(times_s, t, P[:, k, 3])
    return out


def start_pose(world_name: str) -> npt.NDArray[np.float64]:
    """T_world_camera where the replay starts: the world's usual start, camera level at hand height."""
    robot = RobotConfig()
    x, y, yaw = script_for(world_name, robot).start_xy_yaw
    T_world_base = np.eye(4)
    T_world_base[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T_world_base[:3, 3] = [x, y, 0.0]
    T = T_world_base @ base_camera_transform(robot)
    T[2, 3] = HAND_HEIGHT_M
    return T


def write_handheld(
    world_name: str,
    trajectory: str | Path | Trajectory,
    out: str | Path,
    camera: str = "kinect1",
    seed: int = 0,
    fps: float = 30.0,
    scale: float = 1.0,
    duration_s: float | None = None,
    noise: NoiseConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
) -> HandheldSummary:
    """Render the replay of ``trajectory`` (a TUM file or a Trajectory) in ``world_name`` into ``out``."""
    traj = trajectory if isinstance(trajectory, Trajectory) else read_tum(trajectory)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise SimError(f"{out} is not empty; choose a new folder or pass --overwrite")
    noise = noise or NoiseConfig()
    world = make_world(world_name)
    cam = camera_model(camera).with_noise_override(noise.depth).scaled(scale)
    span = (traj.stamps_ns[-1] - traj.stamps_ns[0]) / 1e9
    span = min(span, duration_s) if duration_s else span
    rng = np.random.default_rng([seed, 7])
    n = int(np.floor(span * fps + 1e-9)) + 1
    times = np.clip(np.arange(n) / fps + rng.normal(0.0, TIMING_JITTER_S, n), 0.0, span)
    times = np.maximum.accumulate(times)
    T_rel = poses_at(traj, times)
    T0_inv = np.linalg.inv(poses_at(traj, np.zeros(1))[0])
    T_world = start_pose(world_name) @ T0_inv @ T_rel  # (n, 4, 4) camera poses in the world
    start_ns = int(traj.stamps_ns[0])
    stamps = start_ns + np.rint(times * 1e9).astype(np.int64)
    stamps = np.maximum(stamps, start_ns + np.arange(n) * 1000)  # strictly increasing for the image names
    for i in range(1, n):
        stamps[i] = max(stamps[i], stamps[i - 1] + 1000)
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    renderer = Renderer(world, cam.intrinsics)
    bank = NoiseBank(seed)
    rgb_lines, depth_lines, gt_lines = [], [], []
    for k in range(n):
        view = renderer.render(T_world[k])
        frng = np.random.default_rng([seed, 11, k])
        depth = apply_depth_noise(view.depth_m, view.cos_incidence, cam, noise.depth, frng, bank)
        colour = apply_colour_noise(view.colour, noise.colour, frng, bank)
        raw = np.clip(np.rint(depth * TUM_DEPTH_SCALE), 0, 65535).astype(np.uint16)
        s = f"{stamps[k] // 1_000_000_000}.{stamps[k] % 1_000_000_000:09d}"
        cv2.imwrite(str(out / "rgb" / f"{s}.png"), cv2.cvtColor(colour, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out / "depth" / f"{s}.png"), raw)
        rgb_lines.append(f"{s} rgb/{s}.png")
        depth_lines.append(f"{s} depth/{s}.png")
        q = Rotation.from_matrix(T_world[k][:3, :3]).as_quat()
        gt_lines.append(f"{s} " + " ".join(f"{v:.9f}" for v in (*T_world[k][:3, 3], *q)))
        if progress is not None:
            progress(k + 1, n)
    (out / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
    (out / "depth.txt").write_text("# timestamp filename\n" + "\n".join(depth_lines) + "\n")
    (out / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt_lines) + "\n")
    k = cam.intrinsics
    (out / "camera.yaml").write_text(yaml.safe_dump({"camera": {
        "model": cam.name, "width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
        "depth_scale": TUM_DEPTH_SCALE}}, sort_keys=False))
    steps = np.linalg.norm(np.diff(T_world[:, :3, 3], axis=0), axis=1)
    angles = [Rotation.from_matrix(T_world[i][:3, :3].T @ T_world[i + 1][:3, :3]).magnitude() for i in range(n - 1)]
    summary = HandheldSummary(out, n, float(span), float(steps.sum()), float(np.degrees(np.sum(angles))))
    (out / "sim.json").write_text(json.dumps({
        "handheld": {"world": world_name, "camera": cam.name, "seed": seed, "fps": fps, "scale": scale,
                     "trajectory": str(trajectory) if not isinstance(trajectory, Trajectory) else "<in memory>",
                     "timing_jitter_s": TIMING_JITTER_S, "hand_height_m": HAND_HEIGHT_M},
        "frames": n, "duration_s": span, "path_length_m": summary.path_length_m, "rotation_deg": summary.rotation_deg,
    }, indent=2))
    return summary
