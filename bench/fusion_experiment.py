"""Bench: the thesis's Table 7.1 on the simulated corridor and lab, all fusion modes.

    .venv/bin/python bench/fusion_experiment.py [--seed 7] [--worlds corridor,lab] [--external]

Runs ``fusemap experiment`` for each world into bench/results/fusion_<world>/ and copies the
table to bench/results/fusion_<world>.md and .json. A full corridor run maps ~1500 frames
(half-resolution Kinect v2, 15 fps, 2 cm voxels) four times: the simulation is rendered once
into <out>/data (about a minute) and reused by every mode; each mode then takes about a minute
on a 2-core CPU (~50 ms a frame: TSDF integration ~40 %, ray cast ~20 %, odometry ~10 %, the
filter's prediction and re-filtering ~25 %).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--worlds", default="corridor,lab")
    ap.add_argument("--external", action="store_true", help="also the external-pose mode (ground truth + 2 cm at 10 Hz)")
    ap.add_argument("--device", default=None)
    args = ap.parse_args()
    fusemap = str(Path(sys.executable).with_name("fusemap"))
    for world in args.worlds.split(","):
        out = RESULTS / f"fusion_{world}"
        cmd = [fusemap, "experiment", world, "--out", str(out), "--seed", str(args.seed)]
        if args.external and world == "corridor":
            cmd.append("--external")
        if args.device:
            cmd += ["--device", args.device]
        print(" ".join(cmd), flush=True)
        rc = subprocess.call(cmd)
        if rc != 0:
            return rc
        shutil.copy(out / "experiment.md", RESULTS / f"fusion_{world}.md")
        shutil.copy(out / "experiment.json", RESULTS / f"fusion_{world}.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
