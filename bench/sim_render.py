"""Rendering speed of the simulated rig on this machine.

For each camera at full and half scale: frames per second of
* ``render``: one noise-free ray-cast view (depth + colour), one thread calling,
* ``frame``: ``SimRun.render_frame`` (render + depth/colour noise + 16-bit conversion),
* ``write``: ``write_dataset`` throughput (frames + PNG files, 2 render threads),
on the corridor and the lab. Writes ``bench/results/sim_render.json`` and ``.md``.

    .venv/bin/python bench/sim_render.py [--frames 40] [--worlds corridor,lab]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.sim.config import SimConfig
from drivers.sim.dataset import write_dataset
from drivers.sim.run import SimRun

RESULTS = Path(__file__).parent / "results"


def _fps(fn, frames: list[int]) -> float:
    fn(frames[0])  # warm-up (scene build, first allocation)
    t = time.perf_counter()
    for k in frames:
        fn(k)
    return len(frames) / (time.perf_counter() - t)


def measure(world: str, camera: str, scale: float, n: int) -> dict:
    cfg = SimConfig(world=world, camera=camera, scale=scale, seed=1)
    run = SimRun.plan(cfg)
    frames = list(np.linspace(0, run.n_frames - 1, n).astype(int))
    r = run.renderer
    render_fps = _fps(lambda k: r.render(run.frame_T_world_camera[k]), frames)
    frame_fps = _fps(lambda k: run.render_frame(k), frames)
    tmp = Path(tempfile.mkdtemp(prefix="sim_bench_"))
    try:
        short = cfg.model_copy(update={"max_duration_s": n / cfg.fps})
        t = time.perf_counter()
        s = write_dataset(short, tmp / "ds", workers=2)
        write_fps = s.n_frames / (time.perf_counter() - t)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    k = run.camera.intrinsics
    return {
        "world": world, "camera": camera, "scale": scale, "width": k.width, "height": k.height,
        "render_fps": round(render_fps, 2), "frame_fps": round(frame_fps, 2), "write_fps": round(write_fps, 2),
        "frames_in_full_run": run.n_frames,
        "estimated_full_run_write_s": round(run.n_frames / write_fps, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--worlds", default="corridor,lab")
    ap.add_argument("--cameras", default="kinect2,kinect1,d435")
    ap.add_argument("--scales", default="1.0,0.5")
    args = ap.parse_args()
    rows = []
    for world in args.worlds.split(","):
        for camera in args.cameras.split(","):
            for scale in (float(s) for s in args.scales.split(",")):
                row = measure(world, camera, scale, args.frames)
                print(row, flush=True)
                rows.append(row)
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    meta = {
        "cpu_count": os.cpu_count(), "machine": platform.machine(), "processor": platform.processor(),
        "python": platform.python_version(), "loadavg_at_end": [round(x, 2) for x in load],
        "frames_per_measurement": args.frames,
        "note": "frames spread over the whole run; load average > cpu_count means other jobs shared the CPU",
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sim_render.json").write_text(json.dumps({"meta": meta, "results": rows}, indent=2))
    lines = [
        "# Simulator rendering speed", "",
        f"{meta['cpu_count']} CPUs ({meta['machine']}), Python {meta['python']}, load average at the end "
        f"{meta['loadavg_at_end']}. {args.frames} frames per measurement, spread over the run.",
        "render = ray cast + colour (noise-free); frame = + depth/colour noise; write = write_dataset with PNGs, 2 threads.", "",
        "| world | camera | scale | size | render fps | frame fps | write fps | full run frames | est. write time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['world']} | {r['camera']} | {r['scale']} | {r['width']}x{r['height']} | {r['render_fps']} | {r['frame_fps']} | "
            f"{r['write_fps']} | {r['frames_in_full_run']} | {r['estimated_full_run_write_s']} |"
        )
    (RESULTS / "sim_render.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
