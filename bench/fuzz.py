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


def fuzz(target, cases: int, slow_s: float, seed: int) -> Outcome:
    tally = Tally()
    out = Outcome(tally, 0.0, 0.0)

    @settings(
        max_examples=cases, deadline=None, database=None, derandomize=False, phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(target.strategy)
    def case(value) -> None:
        t0 = time.perf_counter()
        try:
            one_case(target, value, tally)
        except Exception as err:  # noqa: BLE001 - a crash is recorded, the run goes on
            kind = f"{type(err).__name__} at {_where(err)}"
            first = out.crashes.setdefault(kind, {"count": 0, "message": str(err)[:300], "input": repr(value)[:300]})
            first["count"] += 1
        dt = time.perf_counter() - t0
        out.slowest_s = max(out.slowest_s, dt)
        if dt > slow_s:
            first = out.crashes.setdefault(f"slow (> {slow_s} s)", {"count": 0, "message": f"{dt:.2f} s", "input": repr(value)[:300]})
            first["count"] += 1

    t0 = time.perf_counter()
    fixed_seed(seed)(case)()
    out.seconds = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", "--cases", type=int, default=100_000, help="generated cases per parser")
    ap.add_argument("-t", "--target", action="append", help="only these targets (repeatable)")
    ap.add_argument("--slow-s", type=float, default=2.0, help="a case slower than this counts as a hang")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "fuzz.md")
    args = ap.parse_args(argv)
    chosen = [t for t in TARGETS if not args.target or t.name in args.target]
    results = {}
    for t in chosen:
        print(f"{t.name}: {args.cases} cases ...", flush=True)
        o = fuzz(t, args.cases, args.slow_s, args.seed)
        crashes = sum(c["count"] for c in o.crashes.values())
        print(
            f"  {o.tally.cases} cases in {o.seconds:.0f} s: {o.tally.accepted} accepted, {o.tally.rejected} rejected "
            f"({len(o.tally.messages)} distinct messages, {len(o.tally.templates)} kinds), {crashes} crashes",
            flush=True,
        )
        for kind, c in o.crashes.items():
            print(f"  CRASH {kind} x{c['count']}: {c['message'][:160]} <- {c['input'][:160]}", flush=True)
        results[t.name] = {
            "what": t.what, "cases": o.tally.cases, "accepted": o.tally.accepted, "rejected": o.tally.rejected,
            "crashes": crashes, "crash_kinds": o.crashes, "distinct_messages": len(o.tally.messages),
            "distinct_kinds": len(o.tally.templates), "seconds": round(o.seconds, 1), "slowest_case_s": round(o.slowest_s, 3),
            "top_kinds": o.tally.templates.most_common(12),
        }
    write(args, results)
    return 1 if any(r["crashes"] for r in results.values()) else 0


def write(args, results: dict) -> None:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cmd = "nice -n 10 .venv/bin/python bench/fuzz.py" + (f" -n {args.cases}" if args.cases != 100_000 else "") + "".join(
        f" -t {t}" for t in args.target or []
    )
    lines = [
        "# Fuzzing the parsers of outside input",
        "",
        f"Command: `{cmd}` (hypothesis, seed {args.seed}; targets and strategies in `tests/fuzz/targets.py`).",
        f"Machine: {platform.machine()} {platform.python_implementation()} {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "A crash is any exception other than the parser's own error type, a message that is not one clear line "
        f"(empty, several lines, over 600 characters), a returned value failing its checks, or a case slower than {args.slow_s} s.",
        "",
        "| parser | what | cases | accepted | rejected | crashes | distinct messages | kinds of rejection | slowest case | time |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} | {r['what']} | {r['cases']} | {r['accepted']} | {r['rejected']} | {r['crashes']} | "
            f"{r['distinct_messages']} | {r['distinct_kinds']} | {r['slowest_case_s']:.3f} s | {r['seconds']:.0f} s |"
        )
    for name, r in results.items():
        lines += ["", f"## {name}: most frequent kinds of rejection", ""]
        lines += [f"- {n} x `{k[:200].replace('`', chr(39))}`" for k, n in r["top_kinds"]] or ["- (none)"]
        if r["crash_kinds"]:
            lines += ["", "Crashes:", ""]
            lines += [f"- {k} x{c['count']}: `{c['message'][:200]}` from `{c['input'][:200]}`" for k, c in r["crash_kinds"].items()]
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1, default=str) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    raise SystemExit(main())
