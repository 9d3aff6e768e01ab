#!/usr/bin/env python3
"""Where a frame's time goes: `fusemap map`'s engine on one TUM folder, timed per stage.

usage: python bench/engine_profile.py [TUM_FOLDER] [--fast] [--max N] [--out bench/results]

Runs the pipeline exactly as `fusemap map` builds it (``app.runs.build_run``) and wraps the
stage functions with timers (the wrappers add microseconds per call): read (decode the PNGs),
prepare (undistort, clip), downsample (tracking resolution), ray cast (Open3D's), refine (the
Newton step onto the TSDF's zero), odometry (Open3D's multi-scale RGB-D odometry), information
(point-to-plane information matrix), features (ORB/flow extraction and PnP), integrate (block
allocation, free-space layer and Open3D's integration), and the rest (bookkeeping, prior, fusion
of the two estimates). Writes engine_profile_<data>[_fast].md and .json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import slam.pipeline as pipeline_mod  # noqa: E402
import slam.tracking as tracking_mod  # noqa: E402
from app.commands.map import _overrides  # noqa: E402
from app.runs import build_run  # noqa: E402
from app.settings import load_settings  # noqa: E402
from drivers.registry import open_dataset  # noqa: E402

DEFAULT_DATA = Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data")) / "tum_fr1_rpy_head"

TIMES: dict[str, float] = defaultdict(float)
CALLS: dict[str, int] = defaultdict(int)


def timed(name: str, fn):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            TIMES[name] += time.perf_counter() - t0
            CALLS[name] += 1

    return wrapper


def timed_iter(name: str, it):
    it = iter(it)
    while True:
        t0 = time.perf_counter()
        try:
            x = next(it)
        except StopIteration:
            return
        finally:
            TIMES[name] += time.perf_counter() - t0
        CALLS[name] += 1
        yield x


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=str(DEFAULT_DATA))
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--device", default="CPU:0")
    ap.add_argument("--max", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    a = ap.parse_args()
    settings = load_settings(None, _overrides(a.device, None, None, None, a.fast))
    src = open_dataset(Path(a.data), **({"max_frames": a.max} if a.max else {}))
    run = build_run(src, settings, "auto")
    p = run.pipeline
    # stage wrappers (instance attributes shadow the methods; nothing else changes)
    p.camera.prepare = timed("prepare", p.camera.prepare)
    pipeline_mod.downsample = timed("downsample", pipeline_mod.downsample)
    p._images = timed("to tensors", p._images)
    m = p.map.active.tsdf if hasattr(p.map, "active") else p.map  # with submaps: the active one (the head never leaves its first)
    m.grid.ray_cast  # noqa: B018  (bound per call below)
    raw_ray_cast = m.grid.ray_cast

    class GridProxy:
        def __init__(self, g):
            self._g = g

        def __getattr__(self, k):
            return getattr(self._g, k)

        def ray_cast(self, *args, **kwargs):
            return timed("ray cast", raw_ray_cast)(*args, **kwargs)

    m.grid = GridProxy(m.grid)
    m._refined_depth = timed("refine", m._refined_depth)
    m.integrate = timed("integrate", m.integrate)
    m._with_free_space = timed("integrate: free-space layer", m._with_free_space)
    tr = p.tracker
    o3d_odom = tracking_mod.o3d.t.pipelines.odometry.rgbd_odometry_multi_scale
    import open3d as o3d

    class OdomNS:
        pass

    tracking_mod.point_to_plane_information = timed("information", tracking_mod.point_to_plane_information)
    o3d.t.pipelines.odometry.rgbd_odometry_multi_scale = timed("odometry", o3d_odom)
    if tr.features is not None:
        tr.features.extract = timed("features: extract", tr.features.extract)
        tr.features.relative_pose = timed("features: match + PnP", tr.features.relative_pose)
    p.tracker.track = timed("track (all)", p.tracker.track)
    p.prior.predict = timed("prior", p.prior.predict)
    t0 = time.perf_counter()
    result = p.run(timed_iter("read", src), src.wheel_ticks(), src.imu(), ())
    total = time.perf_counter() - t0
    n = result.frames
    stages = ["read", "prepare", "downsample", "to tensors", "ray cast", "refine", "odometry", "information",
              "features: extract", "features: match + PnP", "integrate", "integrate: free-space layer", "prior"]
    inner_track = sum(TIMES[s] for s in ("ray cast", "refine", "odometry", "information", "features: match + PnP"))
    # features: extract runs inside track (current frame) and in set_reference (cached); count it once
    accounted = sum(TIMES[s] for s in stages if s != "integrate: free-space layer")
    rows = [{"stage": s, "ms_per_frame": round(1000 * TIMES[s] / n, 2), "share": round(TIMES[s] / total, 3),
             "calls": CALLS[s]} for s in stages]
    rows.append({"stage": "rest (bookkeeping, fusion of estimates, on_frame)",
                 "ms_per_frame": round(1000 * (total - accounted) / n, 2), "share": round((total - accounted) / total, 3),
                 "calls": n})
    rows.append({"stage": "total", "ms_per_frame": round(1000 * total / n, 2), "share": 1.0, "calls": n})
    from slam.evaluation import ate

    gt = src.groundtruth()
    from app.mapping_job import trajectory_of

    ate_m = ate(gt, trajectory_of(result)).rmse if gt is not None else None
    stem = f"engine_profile_{Path(a.data).name}" + ("_fast" if a.fast else "")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rec = {"data": Path(a.data).name, "fast": a.fast, "frames": n, "seconds": round(total, 3),
           "fps": round(n / total, 2), "ate_rmse_m": ate_m, "track_inner_ms": round(1000 * inner_track / n, 2),
           "cpu_count": os.cpu_count(), "rows": rows}
    (out / f"{stem}.json").write_text(json.dumps(rec, indent=2))
    cmd = f"python bench/engine_profile.py {a.data}" + (" --fast" if a.fast else "") + (f" --max {a.max}" if a.max else "")
    lines = [f"# Per-stage time of `fusemap map{' --fast' if a.fast else ''}` on {Path(a.data).name} "
             f"({n} frames, {n / total:.2f} fps, ATE {ate_m:.4f} m, {os.cpu_count()} cores shared)", "",
             "| stage | ms / frame | share | calls |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['stage']} | {r['ms_per_frame']:.1f} | {100 * r['share']:.0f} % | {r['calls']} |")
    lines += ["", "`integrate: free-space layer` is part of `integrate`. Timings on a shared machine move by 10-20 %;",
              "read the shares, not the absolute figures.", "", f"Produced by `{cmd}`."]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
