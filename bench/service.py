"""Pose endpoint latency and events delivery while a session maps (a real ``fusemap serve``).

    python bench/service.py [--source sim://lab?seed=1] [--pollers 10] [--seconds 30] [--out bench/results/service.md]

10 clients poll ``GET /api/v1/sessions/{id}/pose`` as fast as they can while the session maps, and
2 clients read the events stream; the anchor is ``GET /healthz`` polled the same way in the same
run (the HTTP stack's own floor). Writes p50/p99 latencies, request rates and the events' rate.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "app" / "service"))
from service_server import TOKEN, Server  # noqa: E402


def poll(url: str, path: str, stop: threading.Event, out: list[float], errors: list[int]) -> None:
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10) as c:
        while not stop.is_set():
            t = time.perf_counter()
            try:
                r = c.get(path)
                if r.status_code == 200:
                    out.append(time.perf_counter() - t)
                else:
                    errors.append(r.status_code)
            except httpx.HTTPError:
                errors.append(-1)


def listen(url: str, sid: str, stop: threading.Event, counts: dict[str, int]) -> None:
    with httpx.stream("GET", f"{url}/api/v1/sessions/{sid}/events", params={"token": TOKEN}, timeout=30) as r:
        for line in r.iter_lines():
            if stop.is_set():
                return
            if line.startswith("event:"):
                name = line.split(":", 1)[1].strip()
                counts[name] = counts.get(name, 0) + 1


def pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))] * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", default="sim://lab?seed=1")
    ap.add_argument("--pollers", type=int, default=10)
    ap.add_argument("--listeners", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "service.md")
    args = ap.parse_args()
    tmp = ROOT / "bench" / "results" / "tmp" / "service"
    tmp.mkdir(parents=True, exist_ok=True)
    import shutil

    shutil.rmtree(tmp / "data", ignore_errors=True)
    server = Server(tmp / "data").start()
    rows = []
    try:
        with server.client() as c:
            sid = c.post("/api/v1/sessions", json={"source": args.source}).json()["id"]
            while c.get(f"/api/v1/sessions/{sid}/pose").status_code != 200:
                time.sleep(0.2)
        results = {}
        for label, path in (("healthz (anchor)", "/healthz"), ("pose", f"/api/v1/sessions/{sid}/pose")):
            stop = threading.Event()
            lat: list[float] = []
            errs: list[int] = []
            counts: dict[str, int] = {}
            threads = [threading.Thread(target=poll, args=(server.url, path, stop, lat, errs), daemon=True) for _ in range(args.pollers)]
            if label == "pose":
                threads += [threading.Thread(target=listen, args=(server.url, sid, stop, counts), daemon=True) for _ in range(args.listeners)]
            t0 = time.perf_counter()
            for t in threads:
                t.start()
            time.sleep(args.seconds / 2)
            stop.set()
            dt = time.perf_counter() - t0
            for t in threads:
                t.join(5)
            results[label] = (lat, errs, counts, dt)
        with server.client() as c:
            s = c.get(f"/api/v1/sessions/{sid}").json()
            c.post(f"/api/v1/sessions/{sid}/stop")
        for label, (lat, errs, counts, dt) in results.items():
            ev = sum(counts.values()) / dt / max(1, args.listeners) if counts else None
            rows.append((label, len(lat), len(errs), pct(lat, 0.5), pct(lat, 0.99), len(lat) / dt, ev, counts))
    finally:
        server.stop()
    lines = [
        "# Service: pose latency and events while a session maps",
        "",
        f"Command: `python bench/service.py --source '{args.source}' --pollers {args.pollers} --seconds {args.seconds:g}`",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs (shared), Python {platform.python_version()}.",
        f"The session mapped {s['frames']} frames at {s['fps']:.2f} fps (dropped {s['dropped_frames']}) while it was polled.",
        "",
        f"| endpoint | requests | errors | p50 [ms] | p99 [ms] | requests/s ({args.pollers} clients) | events/s per stream ({args.listeners} streams) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, n, ne, p50, p99, rate, ev, counts in rows:
        lines.append(f"| {label} | {n} | {ne} | {p50:.1f} | {p99:.1f} | {rate:.0f} | {'-' if ev is None else f'{ev:.1f} ' + str(counts)} |")
    lines += ["", "Target: pose p99 < 20 ms. The anchor row is the same load on /healthz, which touches no session."]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
