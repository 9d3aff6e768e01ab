"""A hand-held camera in a simulated world that follows a given real trajectory.

The real motion of a TUM recording (its ground truth, e.g. freiburg1_rpy or freiburg1_xyz)
is replayed where a person holding the camera would stand in the world (``placement``), with the chosen depth
camera's noise (Kinect v1: structured light, sigma growing with z squared) and the timing of
a real sensor: frames every 1/fps s with jitter of a few milliseconds, each rendered at the
pose of its own capture time. The folder is a TUM RGB-D folder (``rgb/``, ``depth/``,
``rgb.txt``, ``depth.txt``, ``groundtruth.txt``) with ``camera.yaml``: no wheels, no IMU, so
``fusemap map`` tracks it with vision alone, as it tracks the real recording.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import cv2
import numpy as np
import numpy.typing as npt
import yaml
from scipy.spatial.transform import Rotation, Slerp

from drivers.sim.camera import base_camera_transform, camera_model
from drivers.sim.config import NoiseConfig, RobotConfig, SimError
from drivers.sim.motion import script_for
from drivers.sim.noise import NoiseBank, apply_colour_noise, apply_depth_noise
from drivers.sim.realism import (PoseTrack, SensorRealism, correlated_noise, motion_blur, quantise_disparity, realism_for,
                                 row_poses)
from drivers.sim.renderer import Renderer
from drivers.sim.worlds import make_world
from slam.trajectory_io import Trajectory, TrajectoryFormatError, parse_stamp_ns, read_tum

TUM_DEPTH_SCALE = 5000.0
HAND_HEIGHT_M = 1.3  # the camera's height above the floor at the start of a trajectory without a floor frame
# where a person holding the camera stands in each world: (x, y, the direction faced in rad). In the
# lab: 0.4 m in front of the middle of the table by the north shelves, facing it (the table top 0.75 m high,
# boxes on it, the shelves behind): what a real hand-held recording at a desk sees. Other worlds: the
# robot's start (``start_pose``).
HAND_STANDS: dict[str, tuple[float, float, float]] = {"lab": (2.0, 4.0, np.pi / 2)}
# what a replay folder was rendered by: raised whenever the same command renders different images
# (2: floor-frame trajectories placed at the hand stand), so kept replays are rendered again
REPLAY_VERSION = 2
TIMING_JITTER_S = 0.002  # std of a frame's capture time about its nominal 1/fps slot


@dataclass(frozen=True)
class HandheldSummary:
    path: Path
    n_frames: int
    duration_s: float
    path_length_m: float
    rotation_deg: float
    placement: str  # "upright": a floor-frame trajectory at the world's hand stand; "level" (``placement``)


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


def is_current_replay(folder: str | Path) -> bool:
    """Whether ``folder`` holds a hand-held replay rendered by this version of the simulator."""
    try:
        return json.loads((Path(folder) / "sim.json").read_text())["handheld"].get("version") == REPLAY_VERSION
    except (OSError, ValueError, KeyError, AttributeError):
        return False


def upright(T_first: npt.NDArray[np.float64]) -> bool:
    """Whether a trajectory's frame has z up with the floor at z = 0, as TUM's motion-capture frame
    and ROS's conventions do: its first camera's image-down axis points downward and the camera is
    at a height a hand holds it at (0.3-2.5 m)."""
    return bool(T_first[2, 1] < -0.1 and 0.3 <= T_first[2, 3] <= 2.5)


def placement(world_name: str, T_first: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], str]:
    """T_world_traj: where the replay puts a trajectory whose first pose is ``T_first``, and how.

    A trajectory in a floor frame (``upright``) keeps its attitude to gravity and its height: it is
    only turned about the vertical and moved along the floor, so that its first camera stands at
    the world's hand stand (``HAND_STANDS``) facing that way, looking down at what is in front of it
    as the real camera looked down at its desk (the real freiburg1 cameras are pitched 25-50 deg
    down from 1.3-1.9 m). Other frames start level at hand height at the world's start."""
    if not upright(T_first):
        return start_pose(world_name) @ np.linalg.inv(T_first), "level"
    x, y, yaw = hand_stand(world_name)
    view = T_first[:3, 2]  # the optical axis; a camera looking straight down faces its image top
    ahead = view[:2] if np.hypot(*view[:2]) > 0.1 else -T_first[:2, 1]
    turn = yaw - float(np.arctan2(ahead[1], ahead[0]))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", turn).as_matrix()
    T[:2, 3] = np.array([x, y]) - T[:2, :2] @ T_first[:2, 3]
    return T, "upright"


def hand_stand(world_name: str) -> tuple[float, float, float]:
    """(x, y, direction faced) where a person holding the camera stands: ``HAND_STANDS``, else the robot's start."""
    return HAND_STANDS.get(world_name) or _robot_start(world_name)


def _robot_start(world_name: str) -> tuple[float, float, float]:
    return script_for(world_name, RobotConfig()).start_xy_yaw


def start_pose(world_name: str) -> npt.NDArray[np.float64]:
    """T_world_camera where the replay starts: the world's usual start, camera level at hand height."""
    robot = RobotConfig()
    x, y, yaw = _robot_start(world_name)
    T_world_base = np.eye(4)
    T_world_base[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T_world_base[:3, 3] = [x, y, 0.0]
    T = T_world_base @ base_camera_transform(robot)
    T[2, 3] = HAND_HEIGHT_M
    return T


def read_stamp_list(path: str | Path) -> list[tuple[str, int]]:
    """(text, nanoseconds) of each image stamp of a TUM list file (``rgb.txt`` / ``depth.txt``)."""
    p = Path(path)
    if not p.is_file():
        raise SimError(f"{p} does not exist; --stamps takes a TUM rgb.txt (and optionally depth.txt), comma-separated")
    out: list[tuple[str, int]] = []
    for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        text = line.split()[0]
        try:
            out.append((text, parse_stamp_ns(text)))
        except (ArithmeticError, ValueError, TrajectoryFormatError):
            raise SimError(f"line {n} of {p}: {text[:40]!r} is not a time stamp in seconds ('timestamp filename' lines)") from None
    if not out:
        raise SimError(f"{p} lists no images; give a TUM rgb.txt or depth.txt")
    return out


def _nominal_stamps(traj: Trajectory, span: float, fps: float, seed: int) -> list[tuple[str, int]]:
    """A frame every 1/fps s with a few milliseconds of jitter (strictly increasing microseconds)."""
    rng = np.random.default_rng([seed, 7])
    n = int(np.floor(span * fps + 1e-9)) + 1
    times = np.clip(np.arange(n) / fps + rng.normal(0.0, TIMING_JITTER_S, n), 0.0, span)
    times = np.maximum.accumulate(times)
    start_ns = int(traj.stamps_ns[0])
    stamps = start_ns + np.rint(times * 1e9).astype(np.int64)
    stamps = np.maximum(stamps, start_ns + np.arange(n) * 1000)  # strictly increasing for the image names
    for i in range(1, n):
        stamps[i] = max(stamps[i], stamps[i - 1] + 1000)
    return [(f"{s // 1_000_000_000}.{s % 1_000_000_000:09d}", int(s)) for s in stamps]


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
    stamps: Sequence[str | Path] | None = None,
    realism: SensorRealism | None = None,
) -> HandheldSummary:
    """Render the replay of ``trajectory`` (a TUM file or a Trajectory) in ``world_name`` into ``out``.

    ``stamps``: a real ``rgb.txt`` (and ``depth.txt``): each colour and depth image is rendered
    at its own listed stamp (those within the trajectory's span), written under that stamp; with
    ``rgb.txt`` alone depth shares the colour stamps. Without, frames every 1/fps s with jitter.
    ``realism``: the sensor's effects beyond per-pixel noise (``drivers.sim.realism``; None: the
    camera's defaults, Kinect v1's for ``kinect1``). ``groundtruth.txt`` holds the camera's pose
    at every colour and every depth stamp.
    """
    traj = trajectory if isinstance(trajectory, Trajectory) else read_tum(trajectory)
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise SimError(f"{out} is not empty; choose a new folder or pass --overwrite")
    if stamps is not None and not 1 <= len(stamps) <= 2:
        raise SimError("--stamps takes RGB_TXT or RGB_TXT,DEPTH_TXT (one or two TUM list files)")
    noise = noise or NoiseConfig()
    realism = realism_for(camera) if realism is None else realism
    if not noise.depth.enabled:  # --noise none: an ideal sensor
        realism = replace(realism, disparity_step_px=0.0, correlated_share=0.0)
    world = make_world(world_name)
    cam = camera_model(camera).with_noise_override(noise.depth).scaled(scale)
    t0_ns, t_end_ns = int(traj.stamps_ns[0]), int(traj.stamps_ns[-1])
    if stamps is None:
        span = (t_end_ns - t0_ns) / 1e9
        span = min(span, duration_s) if duration_s else span
        colour_st = _nominal_stamps(traj, span, fps, seed)
        depth_st = colour_st
        t_first_ns = t0_ns
    else:
        colour_st = [s for s in read_stamp_list(stamps[0]) if t0_ns <= s[1] <= t_end_ns]
        depth_st = [s for s in read_stamp_list(stamps[1]) if t0_ns <= s[1] <= t_end_ns] if len(stamps) == 2 else colour_st
        if not colour_st or not depth_st:
            raise SimError(f"no stamp of {', '.join(map(str, stamps))} lies within the trajectory's span; give the lists of the same recording")
        t_first_ns = min(colour_st[0][1], depth_st[0][1])
        if duration_s:
            last = t_first_ns + int(duration_s * 1e9)
            colour_st = [s for s in colour_st if s[1] <= last]
            depth_st = [s for s in depth_st if s[1] <= last]
        span = (max(colour_st[-1][1], depth_st[-1][1]) - t_first_ns) / 1e9
    track = PoseTrack((traj.stamps_ns - t0_ns) / 1e9, traj.poses)
    T_anchor, placed = placement(world_name, track.at([(t_first_ns - t0_ns) / 1e9])[0])

    def pose_at(times_ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 4, 4) camera poses in the world at absolute stamps."""
        return T_anchor @ track.at((np.asarray(times_ns, dtype=np.float64) - t0_ns) / 1e9)

    def pose_at_s(times_s: npt.ArrayLike) -> npt.NDArray[np.float64]:
        return T_anchor @ track.at(np.asarray(times_s, dtype=np.float64) - t0_ns / 1e9)

    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    renderer = Renderer(world, cam.intrinsics)
    bank = NoiseBank(seed)
    K = cam.intrinsics
    together = depth_st is colour_st
    jobs = [("rgb", s) for s in colour_st] + ([] if together else [("depth", s) for s in depth_st])
    jobs.sort(key=lambda j: (j[1][1], j[0]))
    rgb_lines, depth_lines = [], []
    for k, (kind, (text, t_ns)) in enumerate(jobs):
        T = pose_at([t_ns])[0]
        frng = np.random.default_rng([seed, 11, t_ns % (1 << 62)])
        if kind == "rgb" or together:
            T_rows = None
            if realism.readout_s > 0:
                T_rows = row_poses(lambda ts: pose_at_s(ts), t_ns / 1e9, K.height, realism.readout_s)
            view = renderer.render(T, T_rows)
            colour_f = view.colour
            if realism.exposure_s > 0 and realism.blur_samples > 1:
                offs = (np.arange(realism.blur_samples) / (realism.blur_samples - 1) - 0.5) * realism.exposure_s
                T_sub = np.linalg.inv(T) @ pose_at_s(t_ns / 1e9 + offs)
                colour_f = motion_blur(colour_f, view.depth_m, K, T_sub)
            colour = apply_colour_noise(colour_f, noise.colour, frng, bank)
            cv2.imwrite(str(out / "rgb" / f"{text}.png"), cv2.cvtColor(colour, cv2.COLOR_RGB2BGR))
            rgb_lines.append(f"{text} rgb/{text}.png")
        if kind == "depth" or together:
            if kind == "depth":
                view = renderer.render(T)
            smooth = correlated_noise(view.depth_m.shape, max(1, round(realism.correlated_px * scale)), frng) \
                if realism.correlated_share > 0 and noise.depth.enabled else None
            depth = apply_depth_noise(view.depth_m, view.cos_incidence, cam, noise.depth, frng, bank, smooth, realism.correlated_share)
            depth = quantise_disparity(depth, realism)
            raw = np.clip(np.rint(depth * TUM_DEPTH_SCALE), 0, 65535).astype(np.uint16)
            cv2.imwrite(str(out / "depth" / f"{text}.png"), raw)
            depth_lines.append(f"{text} depth/{text}.png")
        if progress is not None:
            progress(k + 1, len(jobs))
    gt_st = sorted({s[1]: s[0] for s in (*colour_st, *depth_st)}.items())
    T_gt = pose_at([s for s, _ in gt_st])
    gt_lines = [f"{text} " + " ".join(f"{v:.9f}" for v in (*Tk[:3, 3], *Rotation.from_matrix(Tk[:3, :3]).as_quat()))
                for (_, text), Tk in zip(gt_st, T_gt)]
    T_world = pose_at([s for _, s in colour_st])
    n = len(colour_st)
    (out / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
    (out / "depth.txt").write_text("# timestamp filename\n" + "\n".join(depth_lines) + "\n")
    (out / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt_lines) + "\n")
    k = cam.intrinsics
    (out / "camera.yaml").write_text(yaml.safe_dump({"camera": {
        "model": cam.name, "width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
        "depth_scale": TUM_DEPTH_SCALE}}, sort_keys=False))
    steps = np.linalg.norm(np.diff(T_world[:, :3, 3], axis=0), axis=1)
    angles = [Rotation.from_matrix(T_world[i][:3, :3].T @ T_world[i + 1][:3, :3]).magnitude() for i in range(n - 1)]
    summary = HandheldSummary(out, n, float(span), float(steps.sum()), float(np.degrees(np.sum(angles))), placed)
    (out / "sim.json").write_text(json.dumps({
        "handheld": {"version": REPLAY_VERSION, "world": world_name, "camera": cam.name, "seed": seed, "fps": fps, "scale": scale,
                     "trajectory": str(trajectory) if not isinstance(trajectory, Trajectory) else "<in memory>",
                     "timing_jitter_s": None if stamps is not None else TIMING_JITTER_S, "placement": placed,
                     "hand_stand": list(hand_stand(world_name)) if placed == "upright" else None,
                     "hand_height_m": HAND_HEIGHT_M if placed == "level" else None,
                     "stamps": None if stamps is None else [str(p) for p in stamps], "realism": asdict(realism)},
        "frames": n, "duration_s": span, "path_length_m": summary.path_length_m, "rotation_deg": summary.rotation_deg,
    }, indent=2))
    return summary
