#!/usr/bin/env python3
"""fusemap's engine side by side with Open3D's own dense SLAM loop, in one run on one TUM folder.

usage: python bench/engine.py [TUM_FOLDER] [--device CPU:0] [--repeat 1] [--out bench/results]

Each configuration runs in its own process (so peak RSS is its own), in turn, on the same
data: the Open3D loop (anchor), `fusemap map` with default settings, and `fusemap map --fast`.
Writes engine_<data>_<device>.json and .md: ATE RMSE (SE(3)-aligned, the same figure as
`evo_ape tum GT EST -a`), fps, peak RSS, and the ratios to the anchor.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from slam.evaluation import ate  # noqa: E402
from slam.trajectory_io import read_tum  # noqa: E402

DEFAULT_DATA = Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data")) / "tum_fr1_rpy_head"


def _fusemap(data: Path, out: Path, device: str, extra: list[str]) -> dict:
    exe = Path(sys.executable).with_name("fusemap")
    cmd = [str(exe), "map", str(data), "--out", str(out), "--device", device, "--no-mesh", *extra]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    s = json.loads((out / "summary.json").read_text())
    return {"fps": s["fps"], "peak_rss_mb": s["peak_rss_mb"], "traj": out / "trajectory.tum", "lost": s["lost_frames"]}


def _open3d(data: Path, out: Path, device: str) -> dict:
    traj = out / "trajectory.tum"
    out.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "open3d_loop.py"), str(data), str(traj), "--device", device],
        check=True, capture_output=True, text=True,
    )
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    return {"fps": rec["fps"], "peak_rss_mb": rec["peak_rss_mb"], "traj": traj, "lost": None}


CONFIGS = {
    "open3d loop (anchor)": lambda d, o, dev: _open3d(d, o, dev),
    "fusemap default": lambda d, o, dev: _fusemap(d, o, dev, []),
    "fusemap --fast": lambda d, o, dev: _fusemap(d, o, dev, ["--fast"]),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=str(DEFAULT_DATA))
    ap.add_argument("--device", default="CPU:0")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    a = ap.parse_args()
    data = Path(a.data)
    gt = read_tum(data / "groundtruth.txt")
    rows: dict[str, dict] = {name: {"ate_rmse_m": [], "fps": [], "peak_rss_mb": [], "lost": []} for name in CONFIGS}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(a.repeat):
            for name, run in CONFIGS.items():
                r = run(data, Path(tmp) / f"{rep}_{name.split()[0]}_{len(rows[name]['fps'])}", a.device)
                rows[name]["ate_rmse_m"].append(ate(gt, read_tum(r["traj"])).rmse)
                rows[name]["fps"].append(r["fps"])
                rows[name]["peak_rss_mb"].append(r["peak_rss_mb"])
                rows[name]["lost"].append(r["lost"])
                print(f"{name}: ATE {rows[name]['ate_rmse_m'][-1]:.4f} m, {r['fps']:.2f} fps", flush=True)
    anchor = rows["open3d loop (anchor)"]
    a_fps = statistics.median(anchor["fps"])
    a_ate = statistics.median(anchor["ate_rmse_m"])
    table = []
    for name, r in rows.items():
        fps = statistics.median(r["fps"])
        ate_m = statistics.median(r["ate_rmse_m"])
        table.append({
            "config": name,
            "ate_rmse_m": round(ate_m, 4),
            "ate_rmse_max_m": round(max(r["ate_rmse_m"]), 4),
            "fps": round(fps, 2),
            "peak_rss_mb": round(max(r["peak_rss_mb"]), 0),
            "fps_ratio": round(fps / a_fps, 2),
            "ate_ratio": round(ate_m / a_ate, 2),
            "lost_frames": None if r["lost"][0] is None else max(r["lost"]),  # the worst run
        })
    meta = {
        "data": data.name, "device": a.device, "repeat": a.repeat, "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(), "python": platform.python_version(),
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"engine_{data.name}_{a.device.replace(':', '').lower()}"
    (out / f"{stem}.json").write_text(json.dumps({"meta": meta, "rows": table}, indent=2))
    lines = [
        f"# Engine vs Open3D's dense SLAM loop: {data.name}, {a.device}, {a.repeat} run(s), {os.cpu_count()} cores",
        "",
        "| config | ATE RMSE (m) | worst run | fps | fps / anchor | ATE / anchor | peak RSS (MB) | lost |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in table:
        lines.append(
            f"| {t['config']} | {t['ate_rmse_m']:.4f} | {t['ate_rmse_max_m']:.4f} | {t['fps']:.2f} | "
            f"{t['fps_ratio']:.2f} | {t['ate_ratio']:.2f} | {t['peak_rss_mb']:.0f} | {t['lost_frames']} |"
        )
    lines += ["", f"Produced by `python bench/engine.py {a.data} --device {a.device} --repeat {a.repeat}`."]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
