"""Fuzz every parser of outside input with hypothesis: >= 10^5 generated cases each.

    nice -n 10 .venv/bin/python bench/fuzz.py                 # 100000 cases per parser
    nice -n 10 .venv/bin/python bench/fuzz.py -n 2000 -t tum_trajectory --out /tmp/fuzz.md

A case is a crash when the parser raises anything but our own error type, gives a message that is
not one clear line, returns a value that fails its checks, or takes more than --slow-s seconds (a
hang). Crashes are collected (first example of each kind) instead of stopping the run. Writes
bench/results/fuzz.md (and .json): cases, accepted, rejected, crashes, distinct rejection messages
and kinds per parser. The targets and their input strategies are in tests/fuzz/targets.py.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import seed as fixed_seed  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tests.fuzz.targets import TARGETS, Tally, one_case  # noqa: E402


@dataclass
class Outcome:
    tally: Tally
    seconds: float
    slowest_s: float
    crashes: dict[str, dict] = field(default_factory=dict)  # kind -> first example


def _where(err: BaseException) -> str:
    frames = traceback.extract_tb(err.__traceback__)
    own = [f for f in frames if "/site-packages/" not in f.filename and "tests/fuzz" not in f.filename]
    f = (own or frames)[-1]
    return f"{Path(f.filename).relative_to(ROOT) if f.filename.startswith(str(ROOT)) else f.filename}:{f.lineno}"


def fuzz(target, cases: int, slow_s: float, seed: int, batch: int, budget_s: float = float("inf"),
         checkpoint=None) -> Outcome:
    """``cases`` inputs, drawn ``batch`` to a hypothesis example (its per-example overhead is most of
    the time of a fast parser); each input is one case."""
    tally = Tally()
    out = Outcome(tally, 0.0, 0.0)
    t0 = time.perf_counter()

    @settings(
        max_examples=10 * cases, deadline=None, database=None, derandomize=False, phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(st.lists(target.strategy, min_size=1, max_size=batch))
    def example(values) -> None:
        for value in values:
            if tally.cases < cases:
                one(value)
                if checkpoint is not None and tally.cases % 5000 == 0:
                    out.seconds = time.perf_counter() - t0
                    checkpoint(out)
        if tally.cases >= cases or time.perf_counter() - t0 > budget_s:
            raise Enough

    def one(value) -> None:
        t0 = time.perf_counter()
        try:
            one_case(target, value, tally)
        except Exception as err:  # noqa: BLE001 - a crash is recorded, the run goes on
            kind = f"{type(err).__name__} at {_where(err)}"
            first = out.crashes.setdefault(kind, {"count": 0, "message": str(err)[:300], "input": repr(value)[:300]})
            first["count"] += 1
        dt = time.perf_counter() - t0
        out.slowest_s = max(out.slowest_s, dt)
        if dt > slow_s and tally.cases > 1:  # the first case pays for imports and caches
            first = out.crashes.setdefault(f"slow (> {slow_s} s)", {"count": 0, "message": f"{dt:.2f} s", "input": repr(value)[:300]})
            first["count"] += 1

    try:
        fixed_seed(seed)(example)()
    except Enough:
        pass
    out.seconds = time.perf_counter() - t0
    return out


class Enough(Exception):
    """The number of cases is reached (stops hypothesis early)."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", "--cases", type=int, default=100_000, help="generated cases per parser")
    ap.add_argument("-t", "--target", action="append", help="only these targets (repeatable)")
    ap.add_argument("--slow-s", type=float, default=10.0, help="a case slower than this counts as a hang")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=10, help="inputs drawn per hypothesis example")
    ap.add_argument("--budget-min", type=float, default=float("inf"), help="stop a parser after this many minutes")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "fuzz.md")
    ap.add_argument("--merge", action="store_true", help="keep the other parsers' rows of an earlier run (its .json)")
    ap.add_argument("--combine", type=Path, nargs="+", help="only write --out from the .json files of runs made one parser "
                    "per process (run side by side)")
    args = ap.parse_args(argv)
    if args.combine:
        results = {}
        for f in args.combine:
            results.update(json.loads(f.read_text()))
        write(args, {t.name: results[t.name] for t in TARGETS if t.name in results})
        return 1 if any(r["crashes"] for r in results.values()) else 0
    chosen = [t for t in TARGETS if not args.target or t.name in args.target]
    results = {}
    earlier = args.out.with_suffix(".json")
    if args.merge and earlier.is_file():
        results = {k: v for k, v in json.loads(earlier.read_text()).items() if k in {t.name for t in TARGETS}}
    for t in chosen:
        print(f"{t.name}: {args.cases} cases ...", flush=True)
        def checkpoint(o: Outcome, t=t) -> None:  # the figures so far, in case the run is cut short
            results[t.name] = _row(t, o, partial=True)
            write(args, results)

        o = fuzz(t, args.cases, args.slow_s, args.seed, args.batch, args.budget_min * 60, checkpoint)
        crashes = sum(c["count"] for c in o.crashes.values())
        print(
            f"  {o.tally.cases} cases in {o.seconds:.0f} s: {o.tally.accepted} accepted, {o.tally.rejected} rejected "
            f"({len(o.tally.messages)} distinct messages, {len(o.tally.templates)} kinds), {crashes} crashes",
            flush=True,
        )
        for kind, c in o.crashes.items():
            print(f"  CRASH {kind} x{c['count']}: {c['message'][:160]} <- {c['input'][:160]}", flush=True)
        results[t.name] = _row(t, o, partial=False)
    write(args, results)
    return 1 if any(r["crashes"] for r in results.values()) else 0


def _row(t, o: Outcome, partial: bool) -> dict:
    return {
        "what": t.what, "cases": o.tally.cases, "accepted": o.tally.accepted, "rejected": o.tally.rejected,
        "crashes": sum(c["count"] for c in o.crashes.values()), "crash_kinds": dict(o.crashes),
        "distinct_messages": len(o.tally.messages), "distinct_kinds": len(o.tally.templates),
        "seconds": round(o.seconds, 1), "slowest_case_s": round(o.slowest_s, 3),
        "top_kinds": o.tally.templates.most_common(12), "partial": partial,
    }


def write(args, results: dict) -> None:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cmd = "nice -n 10 .venv/bin/python bench/fuzz.py" + (f" -n {args.cases}" if args.cases != 100_000 else "") + "".join(
        f" -t {t}" for t in args.target or []
    ) + (f" --budget-min {args.budget_min:g}" if args.budget_min != float("inf") else "")
    for name, r in results.items():
        r.setdefault("command", cmd)
    lines = [
        "# Fuzzing the parsers of outside input",
        "",
        f"Commands: {', '.join(sorted({'`' + r['command'] + '`' for r in results.values()}))} (hypothesis, seed {args.seed}; "
        "targets and strategies in `tests/fuzz/targets.py`; `--merge` keeps the rows of earlier runs).",
        f"Machine: {platform.machine()} {platform.python_implementation()} {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {os.getloadavg()[0]:.1f} (2 cores).",
        "",
        "A parser whose time budget ran out before 10^5 cases shows the cases it reached (`partial`: its last "
        "checkpoint, every 5000 cases).",
        "",
        "A crash is any exception other than the parser's own error type, a message that is not one clear line "
        f"(empty, several lines, over 600 characters), a returned value failing its checks, or a case slower than {args.slow_s} s.",
        "",
        "A slow case is listed apart from the crashes: on a shared machine a slow case can be a starved process "
        "rather than a slow parser (a settings file holding `{}` once took 35 s at load 30); each is named below.",
        "",
        "| parser | what | cases | accepted | rejected | crashes | slow cases | distinct messages | kinds of rejection | slowest case | time |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        slow = sum(c["count"] for k, c in r["crash_kinds"].items() if k.startswith("slow"))
        lines.append(
            f"| {name} | {r['what']} | {r['cases']} | {r['accepted']} | {r['rejected']} | {r['crashes'] - slow} | {slow} | "
            f"{r['distinct_messages']} | {r['distinct_kinds']} | {r['slowest_case_s']:.3f} s | {r['seconds']:.0f} s"
            f"{' (partial)' if r.get('partial') or r['cases'] < 100_000 else ''} |"
        )
    for name, r in results.items():
        lines += ["", f"## {name}: most frequent kinds of rejection", ""]
        lines += [f"- {n} x `{k[:200].replace('`', chr(39))}`" for k, n in r["top_kinds"]] or ["- (none)"]
        if r["crash_kinds"]:
            lines += ["", "Crashes and slow cases (first input of each kind):", ""]
            lines += [f"- {k} x{c['count']}: `{c['message'][:200]}` from `{c['input'][:200]}`" for k, c in r["crash_kinds"].items()]
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1, default=str) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    raise SystemExit(main())
