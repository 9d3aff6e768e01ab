#!/usr/bin/env python3
"""How hard the simulator's replay is against the real recording it replays, one realism term at a time.

usage: python bench/realism.py [--seed 1] [--out bench/results] [--docs]

Maps the real tum_fr1_rpy_head with the defaults, then the simulator's replay of the same real
motion in the lab (Kinect v1) with the sensor's realism terms added one after the other
(``drivers.sim.realism``): nominal frame times with jitter and per-pixel noise only; the real
capture times of colour and depth (the head's rgb.txt and depth.txt); the colour camera's rolling
shutter; its motion blur; disparity quantisation; spatially correlated depth error (all of them:
the defaults of ``fusemap simulate ... --camera kinect1``). Each row: per-frame RPE (translation,
rotation; delta one frame, as ``evo_rpe``), ATE, the translation RPE as a multiple of the real
head's, and the depth the camera sees (the median over every tenth depth image of its valid
pixels' median: the replay should look at things as near as the real camera did). Replays are rendered once into bench/results/tmp/realism (delete to re-render).
``--docs`` rewrites the table in docs/ACCURACY.md and the README between their markers.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from drivers.sim.realism import KINECT1, NONE  # noqa: E402
from slam.evaluation import ate, rpe  # noqa: E402
from slam.trajectory_io import read_tum  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from doc_tables import write_between_markers  # noqa: E402

DATA = Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data"))
HEAD = DATA / "tum_fr1_rpy_head"

TERMS = [  # (row label, realism, real stamps)
    ("replay, nominal frame times, per-pixel depth noise only", NONE, False),
    ("+ real capture times (colour and depth apart)", NONE, True),
    (f"+ rolling shutter ({1e3 * KINECT1.readout_s:g} ms read-out)", replace(NONE, readout_s=KINECT1.readout_s), True),
    (f"+ motion blur ({1e3 * KINECT1.exposure_s:g} ms exposure)", replace(NONE, readout_s=KINECT1.readout_s, exposure_s=KINECT1.exposure_s), True),
    (f"+ disparity quantisation (1/{1 / KINECT1.disparity_step_px:g} px)",
     replace(KINECT1, correlated_share=0.0), True),
    (f"+ correlated depth error ({KINECT1.correlated_share:.0%} of the variance over {KINECT1.correlated_px} px): the defaults", KINECT1, True),
]

DOCS_BEGIN, DOCS_END = "<!-- realism table: written by bench/realism.py --docs -->", "<!-- end of realism table -->"


def depth_seen_m(data: Path, every: int = 10) -> float:
    """The median over every ``every``-th depth image of a TUM folder of its valid pixels' median depth (m)."""
    import cv2
    import numpy as np

    from drivers.sim.handheld import TUM_DEPTH_SCALE

    names = [ln.split()[1] for ln in (data / "depth.txt").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    medians = []
    for name in names[::every]:
        z = cv2.imread(str(data / name), cv2.IMREAD_UNCHANGED)
        if z is not None and (z > 0).any():
            medians.append(float(np.median(z[z > 0])) / TUM_DEPTH_SCALE)
    return float(np.median(medians)) if medians else float("nan")


def map_folder(data: Path, out: Path, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "app.cli", "map", str(data), "--out", str(out), "--no-mesh", *extra]
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    s = json.loads((out / "summary.json").read_text())
    gt, est = read_tum(data / "groundtruth.txt"), read_tum(out / "trajectory.tum")
    r = rpe(gt, est, 1, "frames")
    return {"ate_m": ate(gt, est).rmse, "rpe_mm": 1000 * r.rmse, "rpe_deg": r.rotation.rmse, "lost": s["lost_frames"]}


def main() -> None:
    from drivers.sim.handheld import is_current_replay, write_handheld

    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--docs", action="store_true", help="rewrite the table in docs/ACCURACY.md")
    ap.add_argument("--rows", default="", help="comma-separated row numbers to run (default: all)")
    a = ap.parse_args()
    tmp = ROOT / "bench" / "results" / "tmp" / "realism"
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    real = map_folder(HEAD, tmp / "map_real", [])
    rows.append({"row": "tum_fr1_rpy_head (real)", **real, "ratio": 1.0, "depth_m": depth_seen_m(HEAD)})
    print(f"real head: RPE {real['rpe_mm']:.2f} mm {real['rpe_deg']:.3f} deg, ATE {real['ate_m']:.4f} m", flush=True)
    wanted = {int(x) for x in a.rows.split(",") if x}
    for i, (label, realism, real_stamps) in enumerate(TERMS):
        if wanted and i not in wanted:
            continue
        sim = tmp / f"replay_{i}"
        if not is_current_replay(sim):
            stamps = [HEAD / "rgb.txt", HEAD / "depth.txt"] if real_stamps else None
            write_handheld("lab", HEAD / "groundtruth.txt", sim, camera="kinect1", seed=a.seed, stamps=stamps, realism=realism,
                           overwrite=True)
        r = map_folder(sim, tmp / f"map_{i}", [])
        rows.append({"row": label, **r, "ratio": r["rpe_mm"] / real["rpe_mm"], "depth_m": depth_seen_m(sim)})
        print(f"{label}: RPE {r['rpe_mm']:.2f} mm {r['rpe_deg']:.3f} deg, ATE {r['ate_m']:.4f} m, x{rows[-1]['ratio']:.2f}", flush=True)
    out = Path(a.out)
    (out / "realism.json").write_text(json.dumps({"seed": a.seed, "rows": rows}, indent=2))
    lines = ["| sequence | RPE / frame (mm) | RPE / frame (deg) | ATE RMSE (m) | translation RPE / real | lost | depth seen (m) |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['row']} | {r['rpe_mm']:.2f} | {r['rpe_deg']:.3f} | {r['ate_m']:.4f} | {r['ratio']:.2f} | {r['lost']} | {r['depth_m']:.2f} |")
    lines += ["", f"Produced by `python bench/realism.py --seed {a.seed}` (`fusemap map` defaults; replays: "
              "`fusemap simulate lab --trajectory HEAD/groundtruth.txt --camera kinect1`, each term added to the row above)."]
    (out / "realism.md").write_text("# The replay of tum_fr1_rpy_head's motion against the real head, per realism term\n\n"
                                    + "\n".join(lines) + "\n")
    print("\n".join(lines))
    if a.docs:
        for doc in (ROOT / "docs" / "ACCURACY.md", ROOT / "README.md"):
            write_between_markers(doc, DOCS_BEGIN, DOCS_END, lines)


if __name__ == "__main__":
    main()
