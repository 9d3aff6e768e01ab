#!/usr/bin/env python3
"""Two suspects for the real head's per-frame rotation error that the replay lacks, measured.

usage: python bench/rotation_gap.py [--out bench/results]

The replay of tum_fr1_rpy_head's motion errs 0.25 deg per frame in rotation, the real head 0.53
(``bench/realism.py``). Two things of the real recording's that the replay does not have, and
that need no images to measure:

1. **The motion capture's noise.** The ground truth (100 Hz) is compared with itself: each sample
   against the interpolation of its neighbours ``h`` samples away. For white noise of standard
   deviation s the residual's RMS is s * sqrt(1.5) at every ``h``; the hand's own acceleration
   adds a part growing with ``h``. The ``h = 1`` figure bounds the noise from above.
2. **Stamp jitter.** The stamps in rgb.txt and depth.txt are the host's receive times; the
   Kinect captures on its own regular 30 Hz clock. Each list is fitted with a regular clock (the
   period whose grid leaves the smallest median deviation, then its slow drift by a moving
   median over 31 frames); the deviation of the stamps from it is the jitter. The real head is
   then mapped twice with the defaults, with its stamps as recorded and moved onto the fitted
   clocks; the second is evaluated at the recorded stamps (only the estimate differs) and at the
   fitted ones (what the evaluation gains if they are the true capture times).

Writes ``rotation_gap.json`` and ``rotation_gap.md`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from slam.evaluation import ate, rpe  # noqa: E402
from slam.trajectory_io import Trajectory, read_tum  # noqa: E402

DATA = Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data"))
HEAD = DATA / "tum_fr1_rpy_head"
WHOLE = DATA / "trajectories" / "freiburg1_rpy"


def mocap_residuals(gt: Path, h: int) -> tuple[float, float]:
    """RMS of each ground-truth sample against the interpolation of its neighbours ``h`` away: (deg, mm)."""
    a = np.loadtxt(gt)
    t, p, r = a[:, 0], a[:, 1:4], Rotation.from_quat(a[:, 4:8])
    i = np.arange(h, len(t) - h)
    w = (t[i] - t[i - h]) / (t[i + h] - t[i - h])
    r0, r1 = r[i - h], r[i + h]
    mid = r0 * Rotation.from_rotvec(w[:, None] * (r0.inv() * r1).as_rotvec())
    rot = np.degrees(np.linalg.norm((r[i].inv() * mid).as_rotvec(), axis=1))
    pos = np.linalg.norm(p[i] - (p[i - h] + w[:, None] * (p[i + h] - p[i - h])), axis=1)
    return float(np.sqrt(np.mean(rot**2))), float(1e3 * np.sqrt(np.mean(pos**2)))


def stamps(path: Path) -> tuple[np.ndarray, list[str], list[str]]:
    head, rows = [], []
    for line in path.read_text().splitlines():
        (head if line.startswith("#") else rows).append(line)
    rows = [r.split() for r in rows if r.strip()]
    return np.array([float(r[0]) for r in rows]), [r[1] for r in rows], head


def fitted_clock(t: np.ndarray) -> tuple[np.ndarray, float]:
    """The regular clock nearest the stamps (with its slow drift) at each stamp, and its period (s)."""
    best = None
    for period in np.linspace(0.0325, 0.0340, 3001):
        k = np.round((t - t[0]) / period)
        r = (t - t[0]) - k * period
        spread = float(np.median(np.abs(r - np.median(r))))
        if best is None or spread < best[0]:
            best = (spread, period, k)
    _, period, k = best
    grid = t[0] + k * period
    drift = median_filter(t - grid, size=min(31, len(t) - (1 - len(t) % 2)), mode="nearest")
    return grid + drift, float(period)


def map_head(folder: Path, out: Path) -> Trajectory:
    subprocess.run([sys.executable, "-m", "app.cli", "map", str(folder), "--out", str(out), "--no-mesh", "--no-grid"],
                   cwd=ROOT, check=True, capture_output=True, text=True)
    return read_tum(out / "trajectory.tum")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    a = ap.parse_args()
    if not HEAD.is_dir():
        print(f"no {HEAD}: set FUSEMAP_DATA to the folder holding tum_fr1_rpy_head", file=sys.stderr)
        return 2
    res: dict = {"mocap": {}, "jitter": {}, "mapped": {}}
    for name, gt in (("head", HEAD / "groundtruth.txt"), ("whole fr1_rpy", WHOLE / "groundtruth.txt")):
        if gt.is_file():
            res["mocap"][name] = {h: dict(zip(("rot_deg", "pos_mm"), mocap_residuals(gt, h))) for h in (1, 2, 3)}
    for name, folder in (("head", HEAD), ("whole fr1_rpy", WHOLE)):
        for which in ("rgb", "depth"):
            if (folder / f"{which}.txt").is_file():
                t, _, _ = stamps(folder / f"{which}.txt")
                c, period = fitted_clock(t)
                d = 1e3 * (t - c)
                res["jitter"][f"{name} {which}"] = {"frames": len(t), "period_ms": 1e3 * period,
                                                   "std_ms": float(d.std()), "max_ms": float(np.abs(d).max())}
    with tempfile.TemporaryDirectory(prefix="rotation-gap-") as tmp:
        moved = Path(tmp) / "rgbd_dataset_freiburg1_rpy"  # the name tells the TUM driver its camera
        shutil.copytree(HEAD, moved)
        recorded = {}
        for which in ("rgb", "depth"):
            t, files, head = stamps(HEAD / f"{which}.txt")
            c, _ = fitted_clock(t)
            (moved / f"{which}.txt").write_text("\n".join(head + [f"{s:.6f} {f}" for s, f in zip(c, files)]) + "\n")
            recorded[which] = (t, c)
        gt = read_tum(HEAD / "groundtruth.txt")
        t_depth, c_depth = recorded["depth"]
        runs = {"as recorded": map_head(HEAD, Path(tmp) / "map recorded")}
        fitted = map_head(moved, Path(tmp) / "map fitted")
        order = np.searchsorted(c_depth, fitted.stamps_ns / 1e9 - 1e-7)  # back onto the recorded stamps, row for row
        runs["on the fitted clock, evaluated at the recorded stamps"] = Trajectory(
            (t_depth[order] * 1e9).round().astype(np.int64), fitted.poses)
        runs["on the fitted clock, evaluated at the fitted stamps"] = fitted
        for label, est in runs.items():
            r = rpe(gt, est, delta=1).as_dict()
            res["mapped"][label] = {"ate_m": float(ate(gt, est).rmse), "rpe_mm": 1e3 * r["rmse"],
                                    "rpe_deg": r["rotation_deg"]["rmse"]}
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "rotation_gap.json").write_text(json.dumps(res, indent=2))
    lines = ["# The real head's rotation error per frame: two suspects measured", "",
             "**Motion capture noise**: RMS of each ground-truth sample against its neighbours h samples away "
             "(white noise: the same at every h; the hand's acceleration: growing with h).", "",
             "| ground truth | h = 1 | h = 2 | h = 3 |", "|---|---|---|---|"]
    for name, by_h in res["mocap"].items():
        lines.append(f"| {name} | " + " | ".join(f"{v['rot_deg']:.3f} deg, {v['pos_mm']:.2f} mm" for v in by_h.values()) + " |")
    lines += ["", "**Stamp jitter**: the stamps against a regular clock fitted to them (with its slow drift).", "",
              "| stamps | frames | period (ms) | std (ms) | max (ms) |", "|---|---:|---:|---:|---:|"]
    for name, j in res["jitter"].items():
        lines.append(f"| {name} | {j['frames']} | {j['period_ms']:.3f} | {j['std_ms']:.2f} | {j['max_ms']:.2f} |")
    lines += ["", "**The real head mapped with the defaults**:", "",
              "| stamps given to the engine | ATE RMSE (m) | RPE / frame (mm) | RPE / frame (deg) |", "|---|---:|---:|---:|"]
    for label, m in res["mapped"].items():
        lines.append(f"| {label} | {m['ate_m']:.4f} | {m['rpe_mm']:.2f} | {m['rpe_deg']:.3f} |")
    lines += ["", "Produced by `python bench/rotation_gap.py`."]
    (a.out / "rotation_gap.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
