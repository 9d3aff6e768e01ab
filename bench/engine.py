#!/usr/bin/env python3
"""fusemap's engine side by side with Open3D's own dense SLAM loop, in one run.

usage: python bench/engine.py [TUM_FOLDER] [--device CPU:0] [--repeat 1] [--out bench/results]
       python bench/engine.py --suite [--seconds 3] ...

Each configuration runs in its own process (so peak RSS is its own), in turn on the same data,
the anchor first (interleaved: on a shared machine load moves, so ratios are read within a
repeat): Open3D's loop as its example runs it (anchor), Open3D's loop tuned (fr1 undistortion,
depth_max 2.2 m; a second anchor), `fusemap map` with default settings and `fusemap map --fast`.
Every sequence also gets the still-camera row: what a camera reported as never moving scores.

Figures: ATE RMSE (SE(3)-aligned, as `evo_ape tum GT EST -a`), RPE per frame (translation mm,
rotation deg, as `evo_rpe tum GT EST` with delta 1 frame), fps and its ratio to the anchor's in
the same repeat, peak RSS, lost frames.

``--suite``: the real tum_fr1_rpy_head plus the real motions (tum_fr1_rpy_head's ground truth and
trajectories/freiburg1_xyz-groundtruth.txt) replayed by the simulator's hand-held mode in the lab
and the corridor with Kinect v1 noise (``fusemap simulate WORLD --trajectory ... --camera kinect1``;
the first ``--seconds`` of each, rendered once into bench/results/tmp/suite).

``--suite --long``: the suite a change is judged by: the real head plus the whole fr1_rpy motion
(24 s, at the real colour and depth capture times of trajectories/freiburg1_rpy) and the whole
fr1_xyz motion (30 s, frames every 1/30 s) replayed in the lab and the corridor with the
simulator's Kinect v1 realism terms (``drivers.sim.realism``). ``--configs default`` runs fusemap's
defaults only; ``--set KEY=VALUE`` (a ``FUSEMAP_...`` variable) tries a change; ``--baseline
JSON`` judges it: kept only if no sequence's median ATE is worse than the baseline's by more than
the baseline's run-to-run spread (max - min over its ``--repeat`` runs, at least 0.1 mm).
``--only NAME,...`` runs some of the suite's sequences (a partial run; it renders only those).
"""

from __future__ import annotations

import argparse
import json
import re
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from slam.evaluation import ate, rpe, still_camera  # noqa: E402
from slam.trajectory_io import read_tum  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from doc_tables import write_between_markers  # noqa: E402

DATA = Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data"))
DEFAULT_DATA = DATA / "tum_fr1_rpy_head"
ANCHOR = "open3d loop (anchor)"


def _fusemap(data: Path, out: Path, device: str, extra: list[str]) -> dict:
    exe = Path(sys.executable).with_name("fusemap")
    cmd = [str(exe), "map", str(data), "--out", str(out), "--device", device, "--no-mesh", *extra]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **SETTINGS})
    s = json.loads((out / "summary.json").read_text())
    return {"fps": s["fps"], "peak_rss_mb": s["peak_rss_mb"], "traj": out / "trajectory.tum", "lost": s["lost_frames"]}


def _open3d(data: Path, out: Path, device: str, extra: list[str]) -> dict:
    traj = out / "trajectory.tum"
    out.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "open3d_loop.py"), str(data), str(traj), "--device", device, *extra],
        check=True, capture_output=True, text=True,
    )
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    return {"fps": rec["fps"], "peak_rss_mb": rec["peak_rss_mb"], "traj": traj, "lost": None}


SETTINGS: dict[str, str] = {}  # --set: FUSEMAP_... variables of the change being judged

CONFIGS = {
    ANCHOR: lambda d, o, dev: _open3d(d, o, dev, []),
    "open3d loop tuned (undistorted, depth_max 2.2)": lambda d, o, dev: _open3d(d, o, dev, ["--undistort", "--depth-max", "2.2"]),
    "fusemap default": lambda d, o, dev: _fusemap(d, o, dev, []),
    "fusemap --fast": lambda d, o, dev: _fusemap(d, o, dev, ["--fast"]),
}


def suite_sequences(seconds: float, long: bool = False, only: list[str] | None = None) -> list[Path]:
    """The real head and the replays (rendered once, kept under the ignored bench/results/tmp);
    ``only``: those of these names (none rendered that is not asked for)."""
    from drivers.sim.handheld import is_current_replay, write_handheld

    if only:
        known = ["tum_fr1_rpy_head"] + [f"{w}_{m}_{'whole' if long else f'{seconds:g}s'}" for w in ("lab", "corridor") for m in ("rpy", "xyz")]
        if unknown := [n for n in only if n not in known]:
            raise SystemExit(f"--only: no such sequence in the suite: {', '.join(unknown)} (the suite has {', '.join(known)})")
    wanted = (lambda name: name in only) if only else (lambda name: True)
    seqs = [DEFAULT_DATA] if wanted(DEFAULT_DATA.name) else []
    if long:
        rpy = DATA / "trajectories" / "freiburg1_rpy"
        motions_long = {"rpy": (rpy / "groundtruth.txt", [rpy / "rgb.txt", rpy / "depth.txt"]),
                        "xyz": (DATA / "trajectories" / "freiburg1_xyz-groundtruth.txt", None)}
        for world in ("lab", "corridor"):
            for name, (gt, stamps) in motions_long.items():
                out = ROOT / "bench" / "results" / "tmp" / "suite" / f"{world}_{name}_whole"
                if not wanted(out.name):
                    continue
                if not is_current_replay(out):
                    print(f"rendering {out.name}", flush=True)
                    write_handheld(world, gt, out, camera="kinect1", seed=1, stamps=stamps, overwrite=True)
                seqs.append(out)
        return seqs
    motions = {"rpy": DEFAULT_DATA / "groundtruth.txt", "xyz": DATA / "trajectories" / "freiburg1_xyz-groundtruth.txt"}
    for world in ("lab", "corridor"):
        for name, gt in motions.items():
            out = ROOT / "bench" / "results" / "tmp" / "suite" / f"{world}_{name}_{seconds:g}s"
            if not wanted(out.name):
                continue
            if not is_current_replay(out):
                print(f"rendering {out.name}", flush=True)
                write_handheld(world, gt, out, camera="kinect1", seed=1, duration_s=seconds, overwrite=True)
            seqs.append(out)
    return seqs


def measure(data: Path, device: str, repeat: int, tmp: Path) -> list[dict]:
    gt = read_tum(data / "groundtruth.txt")
    rows: dict[str, dict] = {n: {k: [] for k in ("ate", "rpe_m", "rpe_deg", "fps", "ratio", "rss", "lost", "failed")} for n in CONFIGS}
    stamps = None
    for rep in range(repeat):
        anchor_fps = None
        for name, run in CONFIGS.items():
            try:
                r = run(data, tmp / f"{data.name}_{rep}_{list(CONFIGS).index(name)}", device)
            except subprocess.CalledProcessError as e:  # a reference loop that gives up is a result too
                text = " ".join((e.stderr or "").split())
                m = re.search(r"\.(?:cpp|h):\d+: (.*?)(?:\x1b|$)", text)  # Open3D's "[Open3D Error] (fn) file.cpp:N: why"
                why = (m.group(1) if m else text[-120:]).strip()[:120]
                rows[name]["failed"].append(why or f"exit status {e.returncode}")
                print(f"{data.name} {name}: failed ({rows[name]['failed'][-1]})", flush=True)
                continue
            est = read_tum(r["traj"])
            stamps = est.stamps_ns
            rel = rpe(gt, est, 1, "frames")
            row = rows[name]
            row["ate"].append(ate(gt, est).rmse)
            row["rpe_m"].append(rel.rmse)
            row["rpe_deg"].append(rel.rotation.rmse)
            row["fps"].append(r["fps"])
            if name == ANCHOR:
                anchor_fps = r["fps"]
            if anchor_fps:
                row["ratio"].append(r["fps"] / anchor_fps)
            row["rss"].append(r["peak_rss_mb"])
            row["lost"].append(r["lost"])
            print(f"{data.name} {name}: ATE {row['ate'][-1]:.4f} m, RPE {1000 * rel.rmse:.2f} mm "
                  f"{rel.rotation.rmse:.3f} deg, {r['fps']:.2f} fps (x{row['ratio'][-1] if row['ratio'] else float('nan'):.2f})", flush=True)
    med = statistics.median
    table = [{"data": data.name, "config": f"{name} (failed: {r['failed'][0]})", "ate_rmse_m": None, "ate_rmse_max_m": None,
              "rpe_frame_mm": None, "rpe_frame_deg": None, "fps": None, "fps_ratio": None, "peak_rss_mb": None, "lost_frames": None}
             if not r["ate"] else {
        "data": data.name, "config": name, "ate_rmse_m": round(med(r["ate"]), 4), "ate_rmse_max_m": round(max(r["ate"]), 4), "ate_rmse_min_m": round(min(r["ate"]), 4),
        "rpe_frame_mm": round(1000 * med(r["rpe_m"]), 2), "rpe_frame_deg": round(med(r["rpe_deg"]), 3),
        "fps": round(med(r["fps"]), 2), "fps_ratio": round(med(r["ratio"]), 2) if r["ratio"] else None, "peak_rss_mb": round(max(r["rss"]), 0),
        "lost_frames": None if r["lost"][0] is None else max(r["lost"]),
    } for name, r in rows.items()]  # noqa: E501
    still = still_camera(gt, stamps)
    table.append({"data": data.name, "config": "still camera (does nothing)", "ate_rmse_m": round(still["ate_rmse_m"], 4),
                  "ate_rmse_max_m": None, "rpe_frame_mm": round(1000 * still["rpe_frame_m"], 2),
                  "rpe_frame_deg": round(still["rpe_frame_deg"], 3), "fps": None, "fps_ratio": None, "peak_rss_mb": None,
                  "lost_frames": None})
    return table


def _cell(v, fmt: str) -> str:
    return "" if v is None else format(v, fmt)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=str(DEFAULT_DATA))
    ap.add_argument("--device", default="CPU:0")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--suite", action="store_true", help="the real head and the replayed real motions in two worlds")
    ap.add_argument("--seconds", type=float, default=3.0, help="length of each replay in --suite")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--readme", action="store_true", help="also rewrite the README's engine table from this run")
    ap.add_argument("--long", action="store_true", help="with --suite: the whole fr1_rpy and fr1_xyz motions (the suite a change is judged by)")
    ap.add_argument("--configs", default="all", help="all, or 'default': fusemap's defaults only")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a FUSEMAP_... setting of the change to judge")
    ap.add_argument("--baseline", help="a previous run's JSON: judge this run against it (kept or not)")
    ap.add_argument("--docs", action="store_true", help="with --suite --long: also rewrite the suite table in docs/ACCURACY.md")
    ap.add_argument("--only", default="", metavar="NAME,...",
                    help="with --suite: these sequences only (e.g. tum_fr1_rpy_head,lab_rpy_whole); a partial suite judges nothing alone")
    a = ap.parse_args()
    for kv in a.set:
        k, _, v = kv.partition("=")
        SETTINGS[k if k.startswith("FUSEMAP_") else "FUSEMAP_" + k] = v
    if a.configs == "default":
        for name in list(CONFIGS):
            if name != "fusemap default":
                del CONFIGS[name]
    seqs = suite_sequences(a.seconds, a.long, [n for n in a.only.split(",") if n]) if a.suite else [Path(a.data)]
    table: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for data in seqs:
            table += measure(data, a.device, a.repeat, Path(tmp))
    meta = {"data": [s.name for s in seqs], "device": a.device, "repeat": a.repeat, "cpu_count": os.cpu_count(),
            "machine": platform.processor() or platform.machine(), "python": platform.python_version()}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = ("engine_suite_long" if a.suite and a.long else "engine_suite" if a.suite else f"engine_{seqs[0].name}") \
        + ("_" + "_".join(k.removeprefix("FUSEMAP_").lower() + "-" + v for k, v in SETTINGS.items()) if SETTINGS else "") \
        + ("_partial" if a.suite and a.only else "") + f"_{a.device.replace(':', '').lower()}"
    meta["settings"] = dict(SETTINGS)
    (out / f"{stem}.json").write_text(json.dumps({"meta": meta, "rows": table}, indent=2))
    title = "the suite (real head, real motions replayed in the lab and the corridor)" if a.suite else seqs[0].name
    lines = [
        f"# Engine vs Open3D's dense SLAM loop: {title}, {a.device}, {a.repeat} run(s), {os.cpu_count()} cores",
        "",
        "| sequence | config | ATE RMSE (m) | worst run | RPE/frame (mm) | RPE/frame (deg) | fps | fps / anchor | peak RSS (MB) | lost |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in table:
        lines.append(
            f"| {t['data']} | {t['config']} | {_cell(t['ate_rmse_m'], '.4f')} | {_cell(t['ate_rmse_max_m'], '.4f')} | "
            f"{_cell(t['rpe_frame_mm'], '.2f')} | {_cell(t['rpe_frame_deg'], '.3f')} | {_cell(t['fps'], '.2f')} | {_cell(t['fps_ratio'], '.2f')} | "
            f"{_cell(t['peak_rss_mb'], '.0f')} | {_cell(t['lost_frames'], 'd')} |"
        )
    cmd = "python bench/engine.py " + ("--suite --long" if a.suite and a.long else f"--suite --seconds {a.seconds:g}" if a.suite else a.data)
    cmd += f" --only {a.only}" if a.only else ""
    cmd += "".join(f" --set {k}={v}" for k, v in SETTINGS.items()) + (" --configs default" if a.configs == "default" else "")
    if a.baseline:
        lines += ["", *judge(table, json.loads(Path(a.baseline).read_text())["rows"])]
    lines += ["", "fps / anchor: the median over repeats of each run's ratio to the anchor run just before it. "
              "The still camera's row is the sequence's trivial baseline.",
              "", f"Produced by `{cmd} --device {a.device} --repeat {a.repeat}`."]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if a.readme:
        write_readme_table(table, f"{cmd} --device {a.device} --repeat {a.repeat} --readme", f"bench/results/{stem}.md")
    if a.docs:
        body = [ln for ln in lines[2:] if not ln.startswith("Produced by")]
        while body and not body[-1]:
            body.pop()
        write_between_markers(ROOT / "docs" / "ACCURACY.md", DOCS_BEGIN, DOCS_END,
                              [*body, "", f"Produced by `{cmd} --device {a.device} --repeat {a.repeat} --docs`."])


DOCS_BEGIN, DOCS_END = "<!-- suite table: written by bench/engine.py --suite --long --docs -->", "<!-- end of suite table -->"


def judge(table: list[dict], baseline: list[dict]) -> list[str]:
    """The rule for keeping a change: no sequence's median ATE worse than the baseline's by more
    than the baseline's run-to-run spread (max - min over its repeats, at least 0.1 mm)."""
    base = {(r["data"], r["config"]): r for r in baseline if r.get("ate_rmse_m") is not None}
    out, kept = ["| sequence | baseline ATE (m) | spread (m) | this run (m) | verdict |", "|---|---:|---:|---:|---|"], True
    for t in table:
        b = base.get((t["data"], t["config"]))
        if b is None or t["ate_rmse_m"] is None or t["config"].startswith("still"):
            continue
        spread = max(1e-4, (b.get("ate_rmse_max_m") or b["ate_rmse_m"]) - (b.get("ate_rmse_min_m") or b["ate_rmse_m"]))
        worse = t["ate_rmse_m"] > b["ate_rmse_m"] + spread
        kept &= not worse
        out.append(f"| {t['data']} | {b['ate_rmse_m']:.4f} | {spread:.4f} | {t['ate_rmse_m']:.4f} | {'worse' if worse else 'ok'} |")
    out += ["", f"**{'kept' if kept else 'not kept'}**: " + ("no sequence worse by more than its spread" if kept else "a sequence got worse by more than its spread")]
    return out


README_BEGIN, README_END = "<!-- engine table: written by bench/engine.py --readme -->", "<!-- end of engine table -->"


def write_readme_table(table: list[dict], cmd: str, source: str) -> None:
    """The README's engine table (between its two markers) from this run's rows."""
    anchored = any(t["fps_ratio"] is not None for t in table)  # without the anchor's runs, no fps column
    rows = ["| sequence | configuration | ATE RMSE (m) | worst run | RPE / frame (mm, deg) |" + (" fps / Open3D's loop |" if anchored else "") + " lost |",
            "|---|---|---:|---:|---:|" + ("---:|" if anchored else "") + "---:|"]
    for t in table:
        rpe_cell = "" if t["rpe_frame_mm"] is None else f"{t['rpe_frame_mm']:.2f}, {t['rpe_frame_deg']:.3f}"
        rows.append(f"| {t['data']} | {t['config']} | {_cell(t['ate_rmse_m'], '.4f')} | {_cell(t['ate_rmse_max_m'], '.4f')} | {rpe_cell} | "
                    + (f"{_cell(t['fps_ratio'], '.2f')} | " if anchored else "") + f"{_cell(t['lost_frames'], 'd')} |")
    rows += ["", f"From `{cmd}` ([{Path(source).name}]({source})); the still camera is each sequence's trivial baseline."]
    readme = ROOT / "README.md"
    write_between_markers(readme, README_BEGIN, README_END, rows)
    print(f"wrote the engine table into {readme}")


if __name__ == "__main__":
    main()
