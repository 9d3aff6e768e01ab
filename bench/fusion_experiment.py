"""Bench: the thesis's Table 7.1 on the simulated corridor and lab, all fusion modes.

    .venv/bin/python bench/fusion_experiment.py [--seed 7] [--worlds corridor,lab] [--external] [--fused-repeats 3]

Runs ``fusemap experiment`` for each world in bench/results/tmp/fusion_<world>/ (ignored by git:
it holds the rendered run) and copies the table and plots to bench/results/fusion_<world>.*.
Open3D's multi-threaded CPU reductions make runs differ, so ``--fused-repeats N`` maps the same
corridor data N more times in the fused mode alone and writes the spread to
bench/results/fusion_corridor_fused_repeats.md and .json. A full corridor run maps ~1500 frames
(half-resolution Kinect v2, 15 fps, 2 cm voxels) once per mode, about a minute each on a
2-core CPU; the simulation is rendered once (about a minute) and reused.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
WORK = RESULTS / "tmp"
REPEAT_KEYS = ("ate_rmse_m", "length_error_pct", "wheel_scale_error_pct", "final_position_error_m")


def _experiment(fusemap: str, world: str, out: Path, seed: int, extra: list[str]) -> int:
    cmd = [fusemap, "experiment", world, "--out", str(out), "--seed", str(seed), *extra]
    print(" ".join(cmd), flush=True)
    return subprocess.call(cmd)


def _repeats(fusemap: str, data: Path, seed: int, n: int, extra: list[str]) -> int:
    rows = []
    for i in range(1, n + 1):
        out = WORK / f"fusion_corridor_fused_{i}"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        (out / "data").symlink_to(data)  # the same rendered run: only the mapping differs
        rc = _experiment(fusemap, "corridor", out, seed, ["--modes", "fused", *extra])
        if rc != 0:
            return rc
        row = json.loads((out / "experiment.json").read_text())["modes"]["fused"]
        rows.append({k: row.get(k) for k in REPEAT_KEYS})
    lines = [
        f"# Fused mode, {n} runs on the same simulated corridor (seed {seed})",
        "",
        "| run | ATE RMSE [m] | length error [%] | wheel-scale error [%] | final position error [m] |",
        "|---|---|---|---|---|",
    ]
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    for i, r in enumerate(rows, 1):
        lines.append(f"| {i} | {fmt(r['ate_rmse_m'], '.4f')} | {fmt(r['length_error_pct'], '+.3f')} | "
                     f"{fmt(r['wheel_scale_error_pct'], '+.3f')} | {fmt(r['final_position_error_m'], '.3f')} |")
    lines += ["", f"Produced by `python bench/fusion_experiment.py --worlds corridor --fused-repeats {n}`."]
    (RESULTS / "fusion_corridor_fused_repeats.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "fusion_corridor_fused_repeats.json").write_text(json.dumps({"seed": seed, "runs": rows}, indent=2))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--worlds", default="corridor,lab")
    ap.add_argument("--external", action="store_true", help="also the external-pose mode (ground truth + 2 cm at 10 Hz)")
    ap.add_argument("--fused-repeats", type=int, default=0, help="map the corridor N more times in the fused mode alone")
    ap.add_argument("--device", default=None)
    args = ap.parse_args()
    fusemap = str(Path(sys.executable).with_name("fusemap"))
    device = ["--device", args.device] if args.device else []
    for world in args.worlds.split(","):
        out = WORK / f"fusion_{world}"
        extra = device + (["--external"] if args.external and world == "corridor" else [])
        rc = _experiment(fusemap, world, out, args.seed, extra)
        if rc != 0:
            return rc
        shutil.copy(out / "experiment.md", RESULTS / f"fusion_{world}.md")
        shutil.copy(out / "experiment.json", RESULTS / f"fusion_{world}.json")
        for png in out.glob("*.png"):
            shutil.copy(png, RESULTS / f"fusion_{world}_{png.name}")
        if world == "corridor" and args.fused_repeats > 0:
            rc = _repeats(fusemap, (out / "data").resolve(), args.seed, args.fused_repeats, device)
            if rc != 0:
                return rc
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
