#!/usr/bin/env python3
"""N copies of a short simulated lab mapped three ways, in one run: one after another in this process
(the anchor: what a robot PC does today), and as a `fusemap batch` on a local Ray with 1 and with 2
workers. Reports wall time, speed-up over the anchor, and what each job moves: the recording a worker
reads and the bytes its result sends back through the object store.

usage: nice -n 10 python bench/batch.py [--copies 4] [--seconds 4] [--fps 15] [--scale 0.25]
                                        [--workers 1 2] [--repeat 1] [--out bench/results/batch.md]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from app import batch  # noqa: E402
from app.mapping_job import run_mapping  # noqa: E402
from app.settings import load_settings  # noqa: E402
from drivers.registry import open_dataset  # noqa: E402
from drivers.sim.config import SimConfig  # noqa: E402
from drivers.sim.dataset import write_dataset  # noqa: E402


def _size(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def _load() -> str:
    try:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--copies", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=4.0, help="length of the simulated lab run")
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--scale", type=float, default=0.25, help="image scale of the simulated camera")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="local Ray sizes (CPUs = job slots)")
    ap.add_argument("--repeat", type=int, default=1, help="rounds of all three; the table gives medians")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "batch.md")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="fusemap-bench-batch-"))
    try:
        lab = work / "lab"
        cfg = SimConfig(world="lab", fps=args.fps, scale=args.scale, seed=1, max_duration_s=args.seconds)
        summary = write_dataset(cfg, lab)
        copies = []
        for i in range(args.copies):
            c = work / "in" / f"lab{i}"
            shutil.copytree(lab, c)
            copies.append(c)
        settings = load_settings()
        load_before = _load()
        rounds: list[list[dict]] = []
        reports = {}
        for _ in range(args.repeat):  # rounds interleave the three ways, so a change of load hits all of them
            rows = []
            # the anchor: one process, one recording after another, the same run_mapping
            t0 = time.perf_counter()
            for c in copies:
                run_mapping(open_dataset(c), work / "serial" / c.name, settings)
            serial_s = time.perf_counter() - t0
            rows.append({"how": "one process, one after another", "workers": 1, "start_s": 0.0, "jobs_s": serial_s,
                         "wall_s": serial_s, "load": _load()})
            for w in args.workers:
                t0 = time.perf_counter()
                cluster = batch.connect(num_cpus=w)
                start_s = time.perf_counter() - t0
                t1 = time.perf_counter()
                report = batch.run_batch([str(c) for c in copies], work / f"ray{w}", settings, cluster=cluster)
                jobs_s = time.perf_counter() - t1
                batch.shutdown()
                failed = [(r.name, r.error) for r in report.failed]
                if failed:
                    raise SystemExit(f"jobs failed on {w} worker(s): {failed}")
                reports[w] = report
                rows.append({"how": f"local Ray, {w} worker(s)", "workers": w, "start_s": start_s, "jobs_s": jobs_s,
                             "wall_s": start_s + jobs_s, "nodes": sorted({r.node for r in report.runs}),
                             "job_seconds": [r.seconds for r in report.runs], "load": _load()})
            rounds.append(rows)
        rows = [_median_row([rd[i] for rd in rounds]) for i in range(len(rounds[0]))]
        load_after = _load()

        last = reports[max(reports)]
        returned = [r.bytes_returned for r in last.runs]
        one = work / f"ray{max(reports)}" / last.runs[0].name
        per_file = {f.name: f.stat().st_size for f in sorted(one.iterdir())}
        input_bytes = _size(copies[0])
        frames = last.runs[0].frames
        result = {
            "command": "nice -n 10 .venv/bin/python bench/batch.py " + " ".join(sys.argv[1:]),
            "machine": {"cpus": batch.machine_cpus(), "platform": platform.platform(), "load_before": load_before,
                        "load_after": load_after, "ray": last.cluster.ray_version},
            "data": {"copies": args.copies, "frames": frames, "seconds": args.seconds, "fps": args.fps,
                     "scale": args.scale, "sim_frames": summary.n_frames},
            "rows": rows,
            "input_bytes_per_job": input_bytes,
            "returned_bytes_per_job": returned,
            "returned_files": per_file,
            "serial_output_bytes": [_size(work / "serial" / c.name) for c in copies],
            "rounds": rounds,
        }
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=2))
        args.out.write_text(_markdown(result))
        print(args.out.read_text())
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _median_row(same: list[dict]) -> dict:
    row = dict(same[-1])
    for k in ("start_s", "jobs_s", "wall_s"):
        row[k] = statistics.median(x[k] for x in same)
        row[k + "_all"] = [round(x[k], 1) for x in same]
    if "job_seconds" in row:
        row["job_seconds"] = [t for x in same for t in x["job_seconds"]]
    return row


def _markdown(r: dict) -> str:
    anchor = r["rows"][0]["wall_s"]
    d, m = r["data"], r["machine"]
    mb = 1e6
    lines = [
        "# Batch reconstruction on Ray: N recordings, one process vs a local Ray",
        "",
        f"Produced by `{r['command']}` (figures in `batch.json` beside this file).",
        "",
        f"{d['copies']} copies of the simulated lab ({d['seconds']:g} s at {d['fps']:g} Hz, image scale {d['scale']:g}: "
        f"{d['frames']} frames each), default settings, `--fusion auto` (fused: the lab has wheels). "
        f"Machine: {m['cpus']} CPUs, {m['platform']}, Ray {m['ray']}; load average {m['load_before']} before, "
        f"{m['load_after']} after (the CPUs are shared, so every figure carries that noise).",
        "",
        f"Medians of {len(r.get('rounds', [0]))} round(s), each running the three ways in turn; the last two columns "
        "give each round's wall time and the machine's load after it.",
        "",
        "| how | workers | Ray start (s) | jobs (s) | wall (s) | speed-up vs one process (wall) | (jobs only) | wall of each round (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    loads = {}
    for rd in r.get("rounds", []):
        for x in rd:
            loads.setdefault(x["how"], []).append(x["load"].split()[0])
    if loads:
        lines[-2] = lines[-2] + " 1-min load after each round |"
        lines[-1] = lines[-1] + "---|"
    busy = [float(v) for vs in loads.values() for v in vs if float(v) > m["cpus"]]
    for row in r["rows"]:
        lines.append(
            f"| {row['how']} | {row['workers']} | {row['start_s']:.1f} | {row['jobs_s']:.1f} | {row['wall_s']:.1f} "
            f"| {anchor / row['wall_s']:.2f}x | {anchor / row['jobs_s']:.2f}x | {', '.join(f'{x:g}' for x in row.get('wall_s_all', [round(row['wall_s'], 1)]))} |"
            + (f" {', '.join(loads[row['how']])} |" if loads else "")
        )
    ret = r["returned_bytes_per_job"]
    job_s = statistics.mean(r["rows"][-1]["job_seconds"])
    over = [row["how"] for row in r["rows"][1:] if r["rows"][0]["wall_s"] / row["jobs_s"] > row["workers"] * 1.05]
    lines += [
        "",
        *([f"The load average exceeded the {m['cpus']} CPUs in {len(busy)} of the {sum(map(len, loads.values()))} rows "
           "(other work on the machine): the workers then share the CPUs with it and a second worker cannot show "
           "its speed-up; what these rows do show is Ray's fixed cost (the start, each worker's first import).", ""]
          if busy else []),
        *([f"A speed-up above the worker count ({', '.join(over)}) cannot come from the workers: the machine's load "
           "changed between rows (see the load averages), so read these rows as the order of magnitude only.", ""]
          if over else []),
        "## What a job moves",
        "",
        f"- **In**: the worker reads the recording from its own disk or shared storage: "
        f"{r['input_bytes_per_job'] / mb:.1f} MB per copy here (nothing of it passes through the driver).",
        f"- **Out**: returned through Ray's object store to the driver: {min(ret) / mb:.1f}–{max(ret) / mb:.1f} MB per job, "
        "of which " + ", ".join(f"`{k}` {v / mb:.2f} MB" for k, v in sorted(r["returned_files"].items(), key=lambda kv: -kv[1])) + ".",
        "",
        "What scaling to more nodes needs: the TSDF (`map.npz`) is most of what comes back. On a 1 Gbit/s link the "
        f"driver takes about {max(ret) * 8 / 1e9:.2f} s to receive one job's result, and a job took {job_s:.0f} s on a "
        f"worker here, so beyond about {job_s / (max(ret) * 8 / 1e9):.0f} busy workers the driver's link, not the "
        "workers, sets the pace (fewer with faster workers or a GPU). Skipping `map.npz` (`fusemap batch --no-map`; "
        "the mesh and trajectories are a small share) or writing results to shared storage the user names "
        "(docs/BATCH.md) removes that; the inputs must already be readable on every node (shared storage or a copy).",
        "",
        "Notes: a Ray worker runs a job with `OMP_NUM_THREADS` set to its CPUs (1 here), while the single process "
        "lets Open3D use every core; the Ray rows include each worker's first import of Open3D and the engine "
        "(a few seconds per worker), and the local cluster's start is shown apart from the jobs.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
