#!/usr/bin/env python3
"""A run recorded to MCAP as a live session records it, then replayed: does the replay give the
recorded trajectory, within the spread of two runs over the same input?

usage: python bench/record_replay.py [TUM_FOLDER] [--max N] [--jpeg-quality Q] [--out bench/results]

Run A maps the folder through ``RecordingSource`` (frames, IMU into an ``McapRecorder``, colour
JPEG as in live sessions; each integrated pose written with ``write_output``). Run B maps the
recording (``fusemap map recording.mcap``'s path). Run C maps the folder again (no recorder):
A vs C is the run-to-run spread, A vs B what recording and replay change (JPEG colour), and
B's trajectory is compared with the poses A recorded in the file. Writes record_replay_q<Q>.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from app.mapping_job import run_mapping  # noqa: E402
from app.settings import load_settings  # noqa: E402
from drivers.logs.mcap_writer import McapRecorder  # noqa: E402
from drivers.logs.tee import RecordingSource  # noqa: E402
from drivers.registry import open_source  # noqa: E402


def diff_m(a, b) -> float:
    assert np.array_equal(a.stamps_ns, b.stamps_ns), "different frames"
    return float(np.abs(a.poses[:, :3, 3] - b.poses[:, :3, 3]).max())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=str(ROOT.parent / "shared" / "data" / "tum_fr1_rpy_head"))
    ap.add_argument("--max", type=int, default=60)
    ap.add_argument("--jpeg-quality", type=int, default=90)
    ap.add_argument("--repeats", type=int, default=3, help="runs over the folder for the run-to-run spread")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    a = ap.parse_args()
    settings = load_settings(None, {})
    quiet = dict(write_mesh=False, write_map=False)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folder = open_source(a.data, max_frames=a.max)
        jpeg, png = tmp / "session_jpeg.mcap", tmp / "session_png.mcap"
        rj = McapRecorder(jpeg, folder.intrinsics, folder.depth_scale, jpeg_quality=a.jpeg_quality)
        rp = McapRecorder(png, folder.intrinsics, folder.depth_scale, colour_format="png")

        def outputs(o) -> None:
            for r in (rj, rp):
                r.write_output(o.stamp_ns, o.T_world_camera, o.tracking.status)

        t0 = time.perf_counter()
        live = run_mapping(RecordingSource(RecordingSource(folder, rj), rp), tmp / "live", settings, on_frame=outputs, **quiet)
        ta = time.perf_counter() - t0
        rj.close()
        rp.close()
        runs = [live] + [run_mapping(open_source(a.data, max_frames=a.max), tmp / f"again{k}", settings, **quiet)
                         for k in range(a.repeats - 1)]
        replay_jpeg = run_mapping(open_source(jpeg), tmp / "replay_jpeg", settings, **quiet)
        replay_png = run_mapping(open_source(png), tmp / "replay_png", settings, **quiet)
        recorded = open_source(jpeg).recorded_outputs()["/fusemap/pose/fused"]
        sizes = {"jpeg": jpeg.stat().st_size / 1e6, "png": png.stat().st_size / 1e6}
    spread = max(diff_m(x.trajectory, y.trajectory) for i, x in enumerate(runs) for y in runs[i + 1:])
    res = {
        "frames": live.summary["frames"],
        f"recording_mb_jpeg_q{a.jpeg_quality}": round(sizes["jpeg"], 2),
        "recording_mb_png": round(sizes["png"], 2),
        "live_seconds": round(ta, 1),
        f"run_to_run_max_m ({a.repeats} runs)": spread,
        "replay_png_vs_live_max_m": diff_m(live.trajectory, replay_png.trajectory),
        "replay_jpeg_vs_live_max_m": diff_m(live.trajectory, replay_jpeg.trajectory),
        "recorded_poses_vs_live_max_m": diff_m(live.trajectory, recorded),
        "ate_runs_m": ", ".join(f"{r.summary.get('ate_rmse_m', float('nan')):.4f}" for r in runs),
        "ate_replay_png_m": replay_png.summary.get("ate_rmse_m"),
        "ate_replay_jpeg_m": replay_jpeg.summary.get("ate_rmse_m"),
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cmd = "python bench/record_replay.py " + " ".join(sys.argv[1:])
    lines = [
        "# Record a run to MCAP, replay it",
        "",
        f"Command: `{cmd.strip()}` (data {Path(a.data).name}, first {a.max} frames).",
        "",
        "| figure | value |",
        "|---|---|",
        *[f"| {k} | {v:.6g} |" if isinstance(v, float) else f"| {k} | {v} |" for k, v in res.items()],
        "",
        "run_to_run: the largest position difference between any two runs over the folder (the first one",
        "recording); replay_*_vs_live: the recording run against the replay of its file, colour lossless (PNG)",
        "or JPEG as live sessions record it; recorded_poses_vs_live: the poses write_output stored against",
        "the live run's trajectory file.",
    ]
    (out / f"record_replay_q{a.jpeg_quality}.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
