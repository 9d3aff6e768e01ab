"""The fusion experiment of the original thesis (Table 7.1), as plain functions.

One recorded run is mapped in four modes -- ``visual`` (constant-velocity prior, vision
only), ``wheel`` (dead reckoning), ``fused`` (the error-state EKF) and ``thesis`` (three 1-D
Kalman filters forced every N frames) -- and each is scored by the corridor length measured
in its mesh (door plane to door plane), the trajectory-based length, ATE and lost frames.
Reading the data and running the engine is the caller's business (``app/commands/experiment``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from slam.evaluation import ate, associate
from slam.measure import door_distance, door_in_map, length_error_pct
from slam.trajectory_io import Trajectory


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
