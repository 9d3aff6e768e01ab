"""Pose endpoint latency, the mapping rate and events delivery while a session maps (a real ``fusemap serve``).

    python bench/service.py [--source sim://lab?seed=1] [--pollers 10] [--seconds 30] [--viewer] [--out bench/results/service.md]

Four phases in one run: the idle service's ``/healthz`` under 10 polling clients (the anchor: the
HTTP stack's own floor); the session mapping alone (its fps unpolled); ``/healthz`` polled while it
maps; ``GET /api/v1/sessions/{id}/pose`` polled while it maps, with 2 clients on the events stream.
Writes p50/p99 latencies, request rates, the session's fps in each phase and the events' rates.
``--viewer``: the service runs its live 3D view (in its own process) as ``fusemap serve`` does by
default, nobody watching it; without it, ``--no-viewer``. ``--watch``: the view on, and Debian's
headless chromium (software WebGL) watching it through ``/viewer/`` in every phase the session maps,
so the engine sends its map updates and the view draws them.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "app" / "service"))
sys.path.insert(0, str(ROOT / "tests"))  # shared_data, which the test server reads
from service_server import TOKEN, Server  # noqa: E402


def poll(url: str, path: str, stop: threading.Event, out: list[float], errors: list[int], hz: float = 0.0) -> None:
    """Requests ``path`` until ``stop``: as fast as answers come (``hz`` 0: a closed loop, which on
    one machine also takes the CPU the engine would have), or ``hz`` times a second."""
    period = 1.0 / hz if hz > 0 else 0.0
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10) as c:
        due = time.perf_counter()
        while not stop.is_set():
            if period:
                due += period
                stop.wait(max(0.0, due - time.perf_counter()))
                if stop.is_set():
                    return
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


def frames_of(url: str, sid: str) -> int:
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30) as c:
        return int(c.get(f"/api/v1/sessions/{sid}").json()["frames"])


def phase(url: str, path: str | None, pollers: int, seconds: float, sid: str | None = None,
          listeners: int = 0, hz: float = 0.0) -> dict:
    """``pollers`` clients on ``path`` (none: the session alone) for ``seconds``; the session's
    frames mapped meanwhile, the latencies, and the events each stream received."""
    stop = threading.Event()
    lat: list[float] = []
    errs: list[int] = []
    counts: list[dict[str, int]] = [{} for _ in range(listeners)]
    threads = [threading.Thread(target=poll, args=(url, path, stop, lat, errs, hz), daemon=True) for _ in range(pollers if path else 0)]
    threads += [threading.Thread(target=listen, args=(url, sid, stop, counts[i]), daemon=True) for i in range(listeners)]
    f0 = frames_of(url, sid) if sid else 0
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    dt = time.perf_counter() - t0
    f1 = frames_of(url, sid) if sid else 0
    for t in threads:
        t.join(5)
    per_stream = [{k: v / dt for k, v in c.items()} for c in counts]
    return {"requests": len(lat), "errors": len(errs), "p50_ms": pct(lat, 0.5), "p99_ms": pct(lat, 0.99),
            "rate": len(lat) / dt, "fps": (f1 - f0) / dt, "events_hz": per_stream, "seconds": dt}


class Watcher:
    """Debian's headless chromium with the live view open (software WebGL), until ``close()``."""

    def __init__(self, url: str) -> None:
        sys.path.insert(0, str(ROOT / "tests" / "web"))
        from browser_kit import CHROMIUM, FLAGS
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        self._browser = self._pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        self.page = self._browser.new_page(viewport={"width": 1000, "height": 700})
        self.page.goto(url)
        self.page.wait_for_selector("canvas", timeout=60000)

    def close(self) -> None:
        self._browser.close()
        self._pw.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", default="sim://lab?seed=1")
    ap.add_argument("--pollers", type=int, default=10)
    ap.add_argument("--listeners", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=20.0, help="each of the six phases lasts this long")
    ap.add_argument("--poll-hz", type=float, default=10.0, help="each client's rate in the paced phases (a page polls a few Hz)")
    ap.add_argument("--viewer", action="store_true", help="with the live 3D view (serve's default), not --no-viewer")
    ap.add_argument("--watch", action="store_true", help="the view on and a headless chromium watching it while the session maps")
    ap.add_argument("--out", type=Path, default=None,
                    help="default bench/results/service.md (service_viewer.md with --viewer, service_watched.md with --watch)")
    args = ap.parse_args()
    args.viewer = args.viewer or args.watch
    if args.out is None:
        name = "service_watched.md" if args.watch else "service_viewer.md" if args.viewer else "service.md"
        args.out = ROOT / "bench" / "results" / name
    tmp = ROOT / "bench" / "results" / "tmp" / "service"
    tmp.mkdir(parents=True, exist_ok=True)
    import json
    import shutil

    shutil.rmtree(tmp / "data", ignore_errors=True)
    load0 = os.getloadavg()
    server = Server(tmp / "data", viewer=args.viewer).start()
    watcher = None
    try:
        idle = phase(server.url, "/healthz", args.pollers, args.seconds)
        with server.client() as c:
            sid = c.post("/api/v1/sessions", json={"source": args.source}).json()["id"]
            while c.get(f"/api/v1/sessions/{sid}").json()["frames"] < 5:
                time.sleep(0.2)
        if args.watch:
            watcher = Watcher(f"{server.url}/viewer/?token={TOKEN}")
        alone = phase(server.url, None, 0, args.seconds, sid)
        health = phase(server.url, "/healthz", args.pollers, args.seconds, sid)
        pose = phase(server.url, f"/api/v1/sessions/{sid}/pose", args.pollers, args.seconds, sid, args.listeners)
        health_hz = phase(server.url, "/healthz", args.pollers, args.seconds, sid, hz=args.poll_hz)
        pose_hz = phase(server.url, f"/api/v1/sessions/{sid}/pose", args.pollers, args.seconds, sid, args.listeners, hz=args.poll_hz)
        with server.client() as c:
            s = c.get(f"/api/v1/sessions/{sid}").json()
            c.post(f"/api/v1/sessions/{sid}/stop")
    finally:
        if watcher is not None:
            watcher.close()
        server.stop()
    load1 = os.getloadavg()
    ev = [min(st.get("state", 0.0), st.get("pose", 0.0)) for st in pose_hz["events_hz"] + pose["events_hz"]]
    checks = {
        "pose p99 < 20 ms (closed loop)": pose["p99_ms"] < 20.0,
        "pose p99 < 20 ms (paced)": pose_hz["p99_ms"] < 20.0,
        "/healthz p99 while mapping <= 1.5x idle (closed loop)": health["p99_ms"] <= 1.5 * idle["p99_ms"],
        "fps polled >= 0.8x unpolled (closed loop)": min(health["fps"], pose["fps"]) >= 0.8 * alone["fps"],
        "fps polled >= 0.8x unpolled (paced)": min(health_hz["fps"], pose_hz["fps"]) >= 0.8 * alone["fps"],
        "state and pose events >= 4.5 Hz per stream": bool(ev) and min(ev) >= 4.5,
    }
    lines = [
        "# Service: latency, mapping rate and events while a session maps in its engine process"
        + (", a browser watching the live view" if args.watch else ", the live view on, unwatched" if args.viewer
           else ", without the live view"),
        "",
        f"Command: `python bench/service.py --source '{args.source}' --pollers {args.pollers} --seconds {args.seconds:g} --poll-hz {args.poll_hz:g}"
        + (" --watch`" if args.watch else " --viewer`" if args.viewer else "`"),
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; "
        f"load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end (1 min).",
        f"The session mapped {s['frames']} frames in all (dropped {s['dropped_frames']}: the simulated camera runs at its own "
        "rate and the engine takes the newest frame when it is free).",
        "",
        f"| phase ({args.seconds:g} s each) | requests | errors | p50 [ms] | p99 [ms] | requests/s ({args.pollers} clients) | session fps |",
        "|---|---|---|---|---|---|---|",
        f"| idle service, /healthz | {idle['requests']} | {idle['errors']} | {idle['p50_ms']:.1f} | {idle['p99_ms']:.1f} | {idle['rate']:.0f} | - |",
        f"| session mapping, not polled | - | - | - | - | - | {alone['fps']:.2f} |",
        f"| session mapping, /healthz | {health['requests']} | {health['errors']} | {health['p50_ms']:.1f} | {health['p99_ms']:.1f} | {health['rate']:.0f} | {health['fps']:.2f} |",
        f"| session mapping, pose | {pose['requests']} | {pose['errors']} | {pose['p50_ms']:.1f} | {pose['p99_ms']:.1f} | {pose['rate']:.0f} | {pose['fps']:.2f} |",
        f"| session mapping, /healthz at {args.poll_hz:g} Hz a client | {health_hz['requests']} | {health_hz['errors']} | {health_hz['p50_ms']:.1f} | {health_hz['p99_ms']:.1f} | {health_hz['rate']:.0f} | {health_hz['fps']:.2f} |",
        f"| session mapping, pose at {args.poll_hz:g} Hz a client | {pose_hz['requests']} | {pose_hz['errors']} | {pose_hz['p50_ms']:.1f} | {pose_hz['p99_ms']:.1f} | {pose_hz['rate']:.0f} | {pose_hz['fps']:.2f} |",
        "",
        "Closed loop: each client sends its next request when the answer comes, so the clients, which run on the "
        "same 2 cores here, take what CPU the service leaves and the engine gets what is left over; on a robot the "
        "clients are elsewhere. Paced: each client asks a fixed number of times a second."
        + (" The watching chromium draws the view with software WebGL on the same 2 cores (on a robot the browser is "
           "on the operator's machine): its CPU is part of what the session and the service lose here." if args.watch else ""),
        "",
        f"Events per stream ({args.listeners} streams, during the pose phases, closed loop then paced): "
        + "; ".join(", ".join(f"{k} {v:.1f} Hz" for k, v in sorted(st.items())) for st in pose["events_hz"] + pose_hz["events_hz"]),
        "",
        "| target | met |",
        "|---|---|",
        *[f"| {k} | {'yes' if v else 'no'} |" for k, v in checks.items()],
    ]
    args.out.write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(
        {"source": args.source, "viewer": args.viewer, "watched": args.watch, "pollers": args.pollers, "seconds": args.seconds, "load": [load0, load1],
         "idle": idle, "alone": alone, "healthz": health, "pose": pose, "healthz_paced": health_hz, "pose_paced": pose_hz,
         "poll_hz": args.poll_hz, "checks": checks}, indent=2))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
