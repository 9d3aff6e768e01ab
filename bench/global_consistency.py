"""Global consistency on the simulated loop: loop closure against none, drift at the return, doubled
walls, the pose-graph optimisers side by side, relocalization after a gap, memory over laps.

    .venv/bin/fusemap simulate loop --seed 3 --scale 0.5 --fps 15 --out bench/results/tmp/loop_s3
    nice -n 10 .venv/bin/python bench/global_consistency.py loop bench/results/tmp/loop_s3
    .venv/bin/fusemap simulate loop --seed 3 --scale 0.5 --fps 15 --speed 1.5 --out bench/results/tmp/loop_fast  # 777 frames a lap
    nice -n 10 .venv/bin/python bench/global_consistency.py laps bench/results/tmp/loop_fast --laps 3 --budgets 300 0
    nice -n 10 .venv/bin/python bench/global_consistency.py gap bench/results/tmp/lab_s1 --gap 30
    .venv/bin/python bench/global_consistency.py report

Each part writes ``bench/results/global_<part>.json``; ``report`` writes ``bench/results/global.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.runs import build_run  # noqa: E402
from app.settings import load_settings  # noqa: E402
from drivers.registry import open_source  # noqa: E402
from slam.evaluation import associate, ate  # noqa: E402
from slam.pose_graph import PoseGraph  # noqa: E402
from slam.trajectory_io import Trajectory  # noqa: E402

RESULTS = ROOT / "bench" / "results"


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


class Repeated:
    """A recording played ``laps`` times in a row (a loop ends where it starts), stamps continued."""

    def __init__(self, source, laps: int, drop: tuple[int, int] | None = None) -> None:
        self.source, self.laps, self.drop = source, laps, drop
        self.intrinsics = source.intrinsics
        self.name = getattr(source, "name", "source")
        gt = source.groundtruth()
        self._span = int(gt.stamps_ns[-1] - gt.stamps_ns[0]) + int(1e9 / 15) if gt is not None else 0

    def rig(self):
        return self.source.rig()

    def __len__(self) -> int:
        n = len(self.source) * self.laps
        return n - (self.drop[1] - self.drop[0] if self.drop else 0)

    def __iter__(self):
        k = 0
        for lap in range(self.laps):
            for f in self.source:  # read again each lap (nothing of the recording is kept)
                if self.drop and self.drop[0] <= k < self.drop[1]:
                    k += 1
                    continue
                yield replace(f, index=k, stamp_ns=f.stamp_ns + lap * self._span)
                k += 1

    def groundtruth(self) -> Trajectory | None:
        gt = self.source.groundtruth()
        if gt is None or self.laps == 1:
            return gt
        st = np.concatenate([gt.stamps_ns + lap * self._span for lap in range(self.laps)])
        return Trajectory(st, np.concatenate([gt.poses] * self.laps))


def map_once(src_dir: Path, loop: bool, laps: int = 1, budget_mb: float = 0.0, backend: str = "open3d",
             drop: tuple[int, int] | None = None) -> dict:
    source = Repeated(open_source(str(src_dir)), laps, drop)
    lc = {"enabled": loop, "memory_budget_mb": budget_mb, "backend": backend}
    settings = load_settings(None, {"loop_closure": lc})
    run = build_run(source, settings, "visual")
    pipeline = run.pipeline
    n_lap = len(source.source)
    per_frame: list[tuple[int, float, float]] = []
    t_last = [time.perf_counter()]

    def on_frame(o) -> None:
        t = time.perf_counter()
        per_frame.append((o.index, t - t_last[0], rss_mb()))
        t_last[0] = t

    t0 = time.perf_counter()
    result = pipeline.run(source, (), (), (), on_frame)
    seconds = time.perf_counter() - t0
    gt = source.groundtruth()
    est = Trajectory(result.stamps_ns(), result.poses())
    out: dict = {"loop_closure": loop, "laps": laps, "budget_mb": budget_mb, "backend": backend, "frames": result.frames,
                 "seconds": round(seconds, 1), "fps": round(result.frames / seconds, 3), "lost_frames": result.lost_frames,
                 "ate_rmse_m": round(ate(gt, est).rmse, 5)}
    g, e = associate(gt, est, max_diff_s=0.02)
    out["end_to_start_drift_m"] = round(_drift(g.poses[0], g.poses[-1], e.poses[0], e.poses[-1]), 5)
    per_lap = []
    for lap in range(laps):
        rows = [r for r in per_frame if lap * n_lap <= r[0] < (lap + 1) * n_lap]
        if rows:
            per_lap.append({"lap": lap + 1, "ms_per_frame": round(1000 * float(np.mean([r[1] for r in rows])), 1),
                            "rss_mb_end": round(rows[-1][2], 1), "rss_mb_max": round(max(r[2] for r in rows), 1)})
    out["per_lap"] = per_lap
    out["peak_rss_mb"] = round(max(r[2] for r in per_frame), 1)
    if drop:
        # lost frames have no pose of their own (the prior's guess): the figures are of tracked frames
        tracked = [o for o in result.outcomes if o.tracking.status != "lost"]
        et = Trajectory(np.array([o.stamp_ns for o in tracked]), np.array([o.T_world_camera for o in tracked]))
        out["ate_tracked_m"] = round(ate(gt, et).rmse, 5)
        after = [o for o in tracked if o.index >= drop[1]]
        resumed = next((o.index for o in after if o.tracking.status != "lost"), None)
        out["gap"] = list(drop)
        out["resumed_at"] = resumed
        out["frames_to_resume"] = None if resumed is None else resumed - drop[1]
        ea = Trajectory(np.array([o.stamp_ns for o in after]), np.array([o.T_world_camera for o in after]))
        ga, eb = associate(gt, ea, max_diff_s=0.02)
        # the poses after the gap, in the frame the whole run was aligned in
        A = ate(gt, et).as_dict().get("T_ref_est")
        A = np.eye(4) if A is None else np.asarray(A)
        err = [np.linalg.norm(p[:3, 3] - (A @ q)[:3, 3]) for p, q in zip(ga.poses, eb.poses)]
        out["ate_after_gap_m"] = round(float(np.sqrt(np.mean(np.square(err)))), 5)
    if pipeline.loop is not None:
        s = pipeline.loop.summary()
        out["loop_closures"] = {k: v for k, v in s.items() if k != "closures"}
        out["closures"] = s["closures"]
        out["walls"] = doubled_walls(pipeline)
        out["optimisers"] = compare_optimisers(pipeline, gt)
        pipeline.close()
    return out


def _drift(g0, g1, e0, e1) -> float:
    """Translation error of the estimate's start-to-end motion against the truth's."""
    E = np.linalg.inv(np.linalg.inv(g0) @ g1) @ (np.linalg.inv(e0) @ e1)
    return float(np.linalg.norm(E[:3, 3]))


def doubled_walls(pipeline) -> dict:
    """Distance between the first pass and the last pass over the start, in the meshes of the first
    and last submaps: as placed by the pose graph, and where odometry alone put them."""
    from scipy.spatial import cKDTree

    sm = pipeline.map
    first, last = sm.submaps[0], sm.submaps[-1]
    voxel = sm.voxel_size_m
    out = {"voxel_m": voxel}
    for name, placed in (("corrected", True), ("odometry", False)):
        keep = {s.id: s.T_world_odom.copy() for s in (first, last)}
        if not placed:
            first.T_world_odom, last.T_world_odom = np.eye(4), np.eye(4)
        try:
            a = sm.submap_mesh(first).vertex.positions.numpy()
            b = sm.submap_mesh(last).vertex.positions.numpy()
        finally:
            first.T_world_odom, last.T_world_odom = keep[first.id], keep[last.id]
        if len(a) == 0 or len(b) == 0:
            continue
        out[name] = wall_distance(a, b, voxel)
    return out


def wall_distance(a: np.ndarray, b: np.ndarray, voxel: float, near_m: float = 0.3) -> dict:
    """Distances from the last pass's mesh vertices ``b`` to the first pass's ``a``, where the first
    pass has a surface within ``near_m`` (the same wall seen twice; farther is another surface)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(a).query(b, distance_upper_bound=near_m)
    d = d[np.isfinite(d)]
    if not len(d):
        return {}
    return {"median_m": round(float(np.median(d)), 4), "p75_m": round(float(np.percentile(d, 75)), 4),
            "median_voxels": round(float(np.median(d)) / voxel, 2), "vertices": int(len(d))}


def walls_of_saved_map(out_dir: Path, voxel: float = 0.01) -> dict:
    """``doubled_walls`` for the submaps a ``fusemap map --loop-closure`` run saved (map_submaps/)."""
    from slam.mapping import TsdfMap

    folder = out_dir / "map_submaps"
    index = json.loads((folder / "submaps.json").read_text())["submaps"]

    def mesh(s: dict, T) -> np.ndarray:
        P = TsdfMap.load(folder / s["file"]).mesh(3.0).vertex.positions.numpy().astype(np.float64)
        T = np.asarray(T)
        return P @ T[:3, :3].T + T[:3, 3]

    first, last = index[0], index[-1]
    return {"voxel_m": voxel, "submaps": len(index),
            "corrected": wall_distance(mesh(first, first["T_world_odom"]), mesh(last, last["T_world_odom"]), voxel),
            "odometry": wall_distance(mesh(first, np.eye(4)), mesh(last, np.eye(4)), voxel)}


def compare_optimisers(pipeline, gt: Trajectory) -> dict:
    """The run's final graph optimised again by each backend from the odometry poses; keyframe ATE."""
    g0 = pipeline.loop.graph
    kfs = pipeline.loop.keyframes
    stamps = np.array([k.stamp_ns for k in kfs])
    odo = [k.T_odom_camera for k in kfs]
    out = {}
    for backend in ("open3d", "gtsam"):
        g = PoseGraph.from_arrays(g0.to_arrays(), backend)
        g.poses = [T.copy() for T in odo]
        try:
            g.optimize()  # once untimed: the first call imports the library
        except ImportError as e:
            out[backend] = {"error": str(e)}
            continue
        t = time.perf_counter()
        poses = g.optimize()
        dt = time.perf_counter() - t
        out[backend] = {"seconds": round(dt, 3), "keyframe_ate_m": round(ate(gt, Trajectory(stamps, np.array(poses))).rmse, 5)}
    out["odometry"] = {"keyframe_ate_m": round(ate(gt, Trajectory(stamps, np.array(odo))).rmse, 5)}
    out["nodes"], out["edges"] = len(g0), len(g0.edges)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=["loop", "laps", "gap", "walls", "drift", "report"])
    ap.add_argument("--maps", nargs="+", default=[], help="drift: `fusemap map` output folders of the recording SOURCE")
    ap.add_argument("source", nargs="?")
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--budgets", type=float, nargs="+", default=[0.0, 400.0], help="memory budgets to run (0 = none)")
    ap.add_argument("--gap", type=int, default=30)
    ap.add_argument("--reuse-baseline", action="store_true", help="gap: keep the run without the gap from the last results")
    a = ap.parse_args()
    cmd = "nice -n 10 .venv/bin/python bench/global_consistency.py " + " ".join(sys.argv[1:])
    if a.part == "report":
        return report()
    src = Path(a.source)
    path = RESULTS / f"global_{a.part}.json"
    if a.part == "drift":  # end-to-start drift of finished `fusemap map` runs of the recording
        from slam.trajectory_io import read_tum

        gt = read_tum(src / "groundtruth.txt")
        res = {"command": cmd, "drift": {}}
        for m in a.maps:
            g, e = associate(gt, read_tum(Path(m) / "trajectory.tum"), max_diff_s=0.02)
            summary = json.loads((Path(m) / "summary.json").read_text())
            res["drift"][m] = {"end_to_start_drift_m": round(_drift(g.poses[0], g.poses[-1], e.poses[0], e.poses[-1]), 4),
                               "ate_rmse_m": summary.get("ate_rmse_m"), "loop_closures": summary.get("loop_closures", {}).get("accepted")}
    elif a.part == "walls":  # a `fusemap map --loop-closure` output folder
        summary = json.loads((src / "summary.json").read_text())
        res = {"command": cmd, "map": str(src), "ate_rmse_m": summary.get("ate_rmse_m"), "walls": walls_of_saved_map(src)}
    else:
        if a.part == "loop":
            todo = [dict(loop=False), dict(loop=True)]
        elif a.part == "laps":
            todo = [dict(loop=True, laps=a.laps, budget_mb=b) for b in a.budgets]
        else:
            n = len(open_source(str(src)))
            todo = [dict(loop=True), dict(loop=True, drop=(n // 2, n // 2 + a.gap))]
            if a.reuse_baseline and path.is_file():  # the run without the gap from the last time
                res = {"command": cmd, "runs": [json.loads(path.read_text())["runs"][0]]}
                todo = todo[1:]
        res = res if a.part == "gap" and a.reuse_baseline and path.is_file() else {"command": cmd, "runs": []}
        for kw in todo:  # each run written as soon as it is done
            res["runs"].append(map_once(src, **kw))
            path.write_text(json.dumps(res, indent=2))
    path.write_text(json.dumps(res, indent=2))
    print(f"wrote {path}")


def report() -> None:
    lines = ["# Global consistency (loop closure, relocalization, bounded memory)", ""]
    dr = RESULTS / "global_drift.json"
    if dr.is_file():
        d = json.loads(dr.read_text())
        lines += ["## end-to-start drift after the lap", "", f"Command: `{d['command']}` (on the outputs of "
                  "`fusemap map bench/results/tmp/loop_s3 --out DIR --fusion visual --no-loop-closure` and `--loop-closure`)", "",
                  "| run | end-to-start drift m | ATE m | loops accepted |", "|---|---|---|---|"]
        for k, v in d["drift"].items():
            lines.append(f"| {k} | {v['end_to_start_drift_m']} | {v['ate_rmse_m']:.4f} | {v['loop_closures']} |")
        lines.append("")
    w = RESULTS / "global_walls.json"
    if w.is_file():
        d = json.loads(w.read_text())
        lines += ["## walls at the return", "", f"Command: `{d['command']}` (on the output of `fusemap map ... --loop-closure`)", "",
                  "Distance from the last pass's mesh (last submap) to the first pass's (first submap), where the first pass has "
                  "a surface within 0.3 m:", "", "| placement | median m | median voxels | p75 m | vertices |", "|---|---|---|---|---|"]
        for k in ("corrected", "odometry"):
            v = d["walls"].get(k, {})
            lines.append(f"| {k} | {v.get('median_m')} | {v.get('median_voxels')} | {v.get('p75_m')} | {v.get('vertices')} |")
        lines.append("")
    for part in ("loop", "gap", "laps"):
        p = RESULTS / f"global_{part}.json"
        if not p.is_file():
            continue
        d = json.loads(p.read_text())
        lines += [f"## {part}", "", f"Command: `{d['command']}`", "", "| loop closure | laps | budget MB | frames | fps | lost | ATE m | end-to-start drift m | peak RSS MB | accepted | rejected |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in d["runs"]:
            lc = r.get("loop_closures", {})
            lines.append(f"| {'on' if r['loop_closure'] else 'off'} | {r['laps']} | {r['budget_mb']:g} | {r['frames']} | {r['fps']} | {r['lost_frames']} | "
                         f"{r['ate_rmse_m']} | {r['end_to_start_drift_m']} | {r['peak_rss_mb']} | {lc.get('accepted', '-')} | {lc.get('rejected', '-')} |")
        lines.append("")
        if d.get("note"):
            lines.append(f"Note: {d['note']}.")
            lines.append("")
        for r in d["runs"]:
            if "walls" in r:
                lines.append(f"- walls at the return (laps {r['laps']}, budget {r['budget_mb']:g}): {json.dumps(r['walls'])}")
            if "optimisers" in r:
                lines.append(f"- optimisers on the final graph (laps {r['laps']}): {json.dumps(r['optimisers'])}")
            if "gap" in r:
                lines.append(f"- gap {r['gap']}: resumed at frame {r['resumed_at']} ({r['frames_to_resume']} frames after it), ATE after the gap {r['ate_after_gap_m']} m")
            if len(r.get("per_lap", [])) > 1:
                lines.append(f"- per lap (budget {r['budget_mb']:g} MB): " + "; ".join(
                    f"lap {x['lap']}: {x['ms_per_frame']} ms/frame, RSS {x['rss_mb_end']} MB" for x in r["per_lap"]))
        lines.append("")
    out = RESULTS / "global.md"
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
