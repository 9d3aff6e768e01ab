"""The fusion experiment of the original thesis (Table 7.1), as plain functions.

One recorded run is mapped in four modes -- ``visual`` (constant-velocity prior, vision
only), ``wheel`` (dead reckoning), ``fused`` (the error-state EKF) and ``thesis`` (three 1-D
Kalman filters forced every N frames) -- and each is scored by the corridor length measured
in its mesh (door plane to door plane), the trajectory-based length, ATE and lost frames.
Reading the data and running the engine is the caller's business (``app/commands/experiment``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from slam.evaluation import ate, associate
from slam.fusion import FusionConfig
from slam.geometry import transform_or_identity
from slam.measure import door_distance, door_in_map, length_error_pct
from slam.motion import ConstantVelocityPrior, MotionPrior
from slam.priors import FusedPrior, GravityAidedPrior, ThesisPrior, WheelPrior
from slam.trajectory_io import Trajectory
from slam.wheel_odometry import WheelCalibration

MODES = ("visual", "wheel", "fused", "thesis")


@dataclass(frozen=True)
class Rig:
    """What a user of the robot knows: nominal wheel calibration and sensor mounts."""

    calibration: WheelCalibration
    T_base_camera: npt.NDArray[np.float64]
    T_base_imu: npt.NDArray[np.float64]

    @classmethod
    def from_yaml(cls, path: str | Path) -> "Rig":
        import yaml

        d = yaml.safe_load(Path(path).read_text()) or {}
        return cls(
            WheelCalibration.from_yaml(path),
            np.asarray(d.get("T_base_camera", np.eye(4)), dtype=np.float64),
            np.asarray(d.get("T_base_imu", np.eye(4)), dtype=np.float64),
        )


def rig_of(root: str | Path) -> Rig | None:
    """The rig described by ``calibration.yaml`` in a recording folder, if it has a wheel section."""
    p = Path(root) / "calibration.yaml"
    if not p.is_file():
        return None
    import yaml

    d = yaml.safe_load(p.read_text()) or {}
    return Rig.from_yaml(p) if isinstance(d, dict) and "wheel" in d else None


def make_prior(
    mode: str,
    rig: Rig | None,
    T_world_camera0: npt.NDArray[np.float64] | None = None,
    fusion_config: FusionConfig | None = None,
    force_every: int = 2,
    R_camera_imu: npt.NDArray[np.float64] | None = None,
    fusion_settings: dict[str, Any] | None = None,
) -> MotionPrior:
    """The motion prior of one mode. Without a rig (hand-held camera), ``fused`` is vision levelled
    by the accelerometer when its mount ``R_camera_imu`` is known, else vision alone.
    ``fusion_settings``: ``FusionConfig`` fields for the fused mode (the settings' ``fusion`` section).
    ``T_world_camera0``: the first camera pose; by default, on a rig, the base stands at the world's
    origin on the floor (z up, so gravity and the floor plane are where the filter expects them),
    and a hand-held camera starts at the identity."""
    if T_world_camera0 is None and rig is not None:
        T_world_camera0 = rig.T_base_camera
    T0 = transform_or_identity(T_world_camera0)
    if mode == "visual":
        return ConstantVelocityPrior(T0)
    if rig is None:
        if mode != "fused":
            raise ValueError(f"mode {mode!r} needs wheel odometry; this recording has none")
        # No rig: no wheel odometry. The full filter's vision-only constant-velocity path loses
        # hand-held fast rotations that the visual prior keeps, so a hand-held camera keeps the
        # visual prediction and uses its accelerometer (when the mount is known) for tilt only.
        if R_camera_imu is not None:
            return GravityAidedPrior(R_camera_imu, T0)
        return ConstantVelocityPrior(T0)
    if mode == "wheel":
        return WheelPrior(rig.calibration, rig.T_base_camera, T0)
    if mode == "fused":
        cfg = fusion_config or FusionConfig.from_dict(
            {"wheel_noise_per_sqrt_m": rig.calibration.noise_per_sqrt_m, **(fusion_settings or {})}
        )
        return FusedPrior(rig.calibration, rig.T_base_camera, rig.T_base_imu, T0, cfg, visual_at_keyframes_only=True)
    if mode == "thesis":
        return ThesisPrior(rig.calibration, rig.T_base_camera, T0, force_every=force_every)
    raise ValueError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")


def trajectory_length_m(traj: Trajectory) -> float:
    """Horizontal distance between the first and the last camera position (start door to end door)."""
    p = traj.positions
    return float(np.linalg.norm(p[-1, :2] - p[0, :2]))


def score_mode(
    est: Trajectory,
    gt: Trajectory,
    mesh_vertices: npt.NDArray[np.float64] | None,
    doors: tuple[npt.ArrayLike, npt.ArrayLike] | None,
    true_length_m: float | None,
    lost_frames: int,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Table 7.1's columns for one mode, plus ATE and the trajectory-based length."""
    row: dict[str, Any] = {"lost_frames": int(lost_frames)}
    row["ate_rmse_m"] = float(ate(gt, est, align=True).rmse)
    # Every mode starts at the true pose, so the error without alignment is what the map shows:
    # a constant heading error after a turn aligns away in ATE but bends the map off the truth.
    unaligned = ate(gt, est, align=False)
    row["ate_unaligned_rmse_m"] = float(unaligned.rmse)
    row["final_position_error_m"] = float(unaligned.errors[-1])
    L_est, L_gt = trajectory_length_m(est), trajectory_length_m(gt)
    row["trajectory_length_m"] = L_est
    row["trajectory_length_error_pct"] = length_error_pct(L_est, L_gt)
    if mesh_vertices is not None and doors is not None and true_length_m is not None:
        try:
            da, db = doors_in_map(est, gt, doors)
            L, fa, fb = door_distance(mesh_vertices, da, db)
            row["length_m"] = L
            row["length_error_pct"] = length_error_pct(L, true_length_m)
            row["door_planes"] = {"a_centre": fa.centre.tolist(), "b_centre": fb.centre.tolist(), "rms_m": [fa.rms_m, fb.rms_m]}
        except ValueError as e:
            row["length_m"] = None
            row["length_error_pct"] = None
            row["length_note"] = str(e)
    if extra:
        row.update(extra)
    return row


def doors_in_map(
    est: Trajectory, gt: Trajectory, doors: tuple[npt.ArrayLike, npt.ArrayLike]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The two doors' rough centres as this run's map drew them: each moved by the map's error
    at the frame whose true camera position is nearest that door (see ``slam.measure``)."""
    g, e = associate(gt, est, 0.01, 0.0)
    out = []
    for door in doors:
        d = np.asarray(door, dtype=np.float64)
        i = int(np.argmin(np.linalg.norm(g.positions - d, axis=1)))
        out.append(door_in_map(d, e.poses[i], g.poses[i]))
    return out[0], out[1]


def error_along_distance(est: Trajectory, gt: Trajectory) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Distance travelled (ground truth) and position error of each frame, after ATE alignment."""
    a = ate(gt, est, align=True)
    T = a.T_ref_est if hasattr(a, "T_ref_est") else np.eye(4)
    p_est = (np.asarray(T)[:3, :3] @ est.positions.T).T + np.asarray(T)[:3, 3]
    p_gt = gt.positions
    n = min(len(p_est), len(p_gt))
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_gt[:n], axis=0), axis=1))])
    return d, np.linalg.norm(p_est[:n] - p_gt[:n], axis=1)


def table_markdown(rows: dict[str, dict[str, Any]], true_length_m: float | None, title: str) -> str:
    """Table 7.1 side by side with this run."""
    # the thesis's Table 7.1 (its corridor); other worlds have no counterpart
    thesis = {"visual": (42.30, 2.70), "wheel": (43.02, 1.04), "fused": (43.29, 0.41)} if true_length_m is not None else {}
    lines = [
        f"# {title}",
        "",
        "| mode | mesh length [m] | error [%] | trajectory error [%] | ATE RMSE [m] | unaligned RMSE [m] | lost frames | thesis length [m] | thesis error [%] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, r in rows.items():
        L = r.get("length_m")
        e = r.get("length_error_pct")
        th = thesis.get(m)
        lines.append(
            f"| {m} | {'-' if L is None else f'{L:.3f}'} | {'-' if e is None else f'{e:+.3f}'} | "
            f"{r['trajectory_length_error_pct']:+.3f} | {r['ate_rmse_m']:.4f} | {r.get('ate_unaligned_rmse_m', float('nan')):.4f} | {r['lost_frames']} | "
            f"{'-' if th is None else th[0]} | {'-' if th is None else th[1]} |"
        )
    if true_length_m is not None:
        lines.append(f"| ground truth | {true_length_m:.2f} | - | - | - | - | - | 43.47 | - |")
    return "\n".join(lines) + "\n"


def write_plots(out_dir: Path, gt: Trajectory, trajectories: dict[str, Trajectory]) -> list[str]:
    """Top-down trajectories against ground truth, and error against distance travelled (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    # the view is the ground truth's extent: a lost mode wandering off would otherwise shrink
    # the run to a line; below it the same with the y axis stretched, where a map's
    # bend of a few decimetres over a 40 m corridor shows
    lo, hi = gt.positions[:, :2].min(axis=0), gt.positions[:, :2].max(axis=0)
    pad = max(1.0, 0.05 * float(np.max(hi - lo)))
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), height_ratios=[3, 2])
    for k, ax in enumerate(axes):
        ax.plot(gt.positions[:, 0], gt.positions[:, 1], "k-", lw=2, label="ground truth")
        for m, t in trajectories.items():
            p = t.positions
            off = bool(np.any((p[:, :2] < lo - pad) | (p[:, :2] > hi + pad)))
            ax.plot(p[:, 0], p[:, 1], lw=1, label=m + (" (leaves the view)" if off else ""))
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        if k == 0:
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_aspect("equal", adjustable="box")
            ax.set_title("camera trajectories, top view (world frame)")
            ax.legend(fontsize=8)
        else:
            ax.set_ylim(lo[1] - 0.5, hi[1] + 0.5)
            ax.set_title("the same, y axis stretched")
    fig.tight_layout()
    fig.savefig(out_dir / "trajectories_top.png", dpi=110)
    plt.close(fig)
    files.append("trajectories_top.png")
    fig, ax = plt.subplots(figsize=(8, 4))
    for m, t in trajectories.items():
        d, e = error_along_distance(t, gt)
        ax.plot(d, e, lw=1, label=m)
    ax.set_xlabel("distance travelled [m]")
    ax.set_ylabel("position error after alignment [m]")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "error_vs_distance.png", dpi=110)
    plt.close(fig)
    files.append("error_vs_distance.png")
    return files


def write_results(out_dir: Path, rows: dict[str, dict[str, Any]], meta: dict[str, Any], markdown: str) -> None:
    (out_dir / "experiment.json").write_text(json.dumps({"modes": rows, **meta}, indent=2, default=float))
    (out_dir / "experiment.md").write_text(markdown)
