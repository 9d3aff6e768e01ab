#!/usr/bin/env python3
"""Tracking settings one at a time against the defaults, on one TUM folder.

usage: python bench/engine_sweep.py [TUM_FOLDER] [--out bench/results]

Each row maps the folder with the default settings plus one override (the same dotted
settings as a --config YAML) and records ATE RMSE (SE(3)-aligned), fps and lost frames.
Writes engine_sweep_<data>.md and .json. Runs share one process: fps are comparable within
the table, not with bench/engine.py's separate processes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from app.settings import load_settings  # noqa: E402
from drivers.tum import TumFolderSource  # noqa: E402
from slam.evaluation import ate  # noqa: E402
from slam.pipeline import MappingPipeline  # noqa: E402
from slam.trajectory_io import Trajectory  # noqa: E402

DEFAULT_DATA = Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data")) / "tum_fr1_rpy_head"

# (label, overrides): what the README's engine section says about the feature term and its neighbours
SWEEP: list[tuple[str, dict]] = [
    ("defaults", {}),
    ("features off (dense point-to-plane alone)", {"tracking": {"features": False}}),
    ("feature weight 0.5", {"tracking": {"feature_weight": 0.5}}),
    ("feature weight 3", {"tracking": {"feature_weight": 3.0}}),
    ("500 features", {"tracking": {"feature_count": 500}}),
    ("2000 features", {"tracking": {"feature_count": 2000}}),
    ("RANSAC 3 px", {"tracking": {"feature_ransac_px": 3.0}}),
    ("optical-flow corners instead of ORB", {"tracking": {"feature_matcher": "flow"}}),
    ("hybrid (colour) dense method", {"tracking": {"method": "hybrid"}}),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=str(DEFAULT_DATA))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    a = ap.parse_args()
    src = TumFolderSource.open(a.data)
    gt = src.groundtruth()
    rows = []
    for label, overrides in SWEEP:
        p = MappingPipeline.from_config(src.intrinsics, load_settings(None, overrides).engine())
        r = p.run(src)
        e = ate(gt, Trajectory(r.stamps_ns(), r.poses())).rmse
        rows.append({"setting": label, "overrides": overrides, "ate_rmse_m": round(e, 4), "fps": round(r.fps, 2),
                     "lost_frames": r.lost_frames})
        print(f"{label}: ATE {e:.4f} m, {r.fps:.2f} fps, lost {r.lost_frames}", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"engine_sweep_{Path(a.data).name}"
    (out / f"{stem}.json").write_text(json.dumps({"data": Path(a.data).name, "rows": rows}, indent=2))
    lines = [f"# Tracking settings one at a time: {Path(a.data).name}, CPU:0", "",
             "| setting | ATE RMSE (m) | fps | lost frames |", "|---|---|---|---|"]
    lines += [f"| {r['setting']} | {r['ate_rmse_m']:.4f} | {r['fps']:.2f} | {r['lost_frames']} |" for r in rows]
    lines += ["", "Produced by `python bench/engine_sweep.py`; single runs (Open3D's CPU runs differ by about 1 mm)."]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
