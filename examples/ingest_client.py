#!/usr/bin/env python3
"""Stream a TUM RGB-D folder to a fusemap session over the ingest WebSocket (docs/INGEST.md).

    python examples/ingest_client.py FOLDER --url http://127.0.0.1:8000 --token TOKEN [--rate 30] [--ticks-hz 100]

Creates an ``ingest`` session (or uses ``--session ID``), announces the camera, then sends each
frame (16-bit PNG depth, JPEG colour) at ``--rate`` Hz, wheel ticks at ``--ticks-hz`` (synthetic
counts, to show the link never drops them) and the folder's accelerometer samples in between.
``--lockstep`` waits for the session to map each frame before sending the next (no frame dropped).
Prints one JSON line at the end: what was sent, what the service acknowledged, the session id.
Needs only numpy, opencv and websockets (and the standard library).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import struct
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import websockets

FR1 = {"width": 640, "height": 480, "fx": 517.306408, "fy": 516.469215, "cx": 318.643040, "cy": 255.313989,
       "distortion": [0.262383, -0.953104, -0.005358, 0.002628, 1.163314], "depth_scale": 5000.0}


def stamp_ns(text: str) -> int:
    s, _, frac = text.partition(".")
    return int(s) * 1_000_000_000 + int((frac + "000000000")[:9])


def read_list(path: Path) -> list[tuple[int, str]]:
    out = []
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            t, name = line.split()[:2]
            out.append((stamp_ns(t), name))
    return out


def pairs(folder: Path) -> list[tuple[int, str, str]]:
    """Each colour image with the nearest depth image within 20 ms (TUM's association)."""
    rgb, depth = read_list(folder / "rgb.txt"), read_list(folder / "depth.txt")
    dt = np.array([t for t, _ in depth])
    out, used = [], set()
    for t, name in rgb:
        j = int(np.argmin(np.abs(dt - t)))
        if abs(dt[j] - t) < 20_000_000 and j not in used and (folder / name).is_file() and (folder / depth[j][1]).is_file():
            used.add(j)
            out.append((t, name, depth[j][1]))
    return out


def frame_message(stamp: int, depth_png: bytes, colour_jpg: bytes, w: int, h: int) -> bytes:
    header = json.dumps({"stamp_ns": stamp,
                         "depth": {"encoding": "png", "width": w, "height": h, "size": len(depth_png)},
                         "colour": {"encoding": "jpeg", "width": w, "height": h, "size": len(colour_jpg)}}).encode()
    return b"FMF1" + struct.pack("<I", len(header)) + header + depth_png + colour_jpg


def api(url: str, token: str, method: str, path: str, body: dict | None = None) -> dict:
    req = urllib.request.Request(url + path, method=method, data=None if body is None else json.dumps(body).encode(),
                                 headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read() or b"{}")


async def stream(args: argparse.Namespace) -> dict:
    folder = Path(args.folder)
    frames = pairs(folder)[: args.max_frames or None]
    sid = args.session or api(args.url, args.token, "POST", "/api/v1/sessions", {"source": "ingest", "fusion": "auto"})["id"]
    ws_url = args.url.replace("http", "ws", 1) + f"/api/v1/sessions/{sid}/ingest?token={args.token}"
    sent = {"frames": 0, "ticks": 0, "imu": 0}
    acks: list[dict] = []
    accel = []
    if (folder / "accelerometer.txt").is_file():
        for line in (folder / "accelerometer.txt").read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                p = line.split()
                accel.append((stamp_ns(p[0]), [float(x) for x in p[1:4]]))
    async with websockets.connect(ws_url, max_size=2**24, ping_interval=20, ping_timeout=60) as ws:
        async def read_acks() -> None:
            async for m in ws:
                acks.append(json.loads(m))

        reader = asyncio.create_task(read_acks())
        await ws.send(json.dumps({"type": "camera", **FR1}))
        t0 = time.monotonic()
        tick_period = 1.0 / args.ticks_hz if args.ticks_hz > 0 else None
        next_tick, k_accel, left = 0.0, 0, 0
        first = frames[0][0] if frames else 0
        for k, (t, rgb_name, depth_name) in enumerate(frames):
            colour = cv2.imread(str(folder / rgb_name), cv2.IMREAD_COLOR)
            depth = cv2.imread(str(folder / depth_name), cv2.IMREAD_UNCHANGED)
            ok1, jpg = cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 95])
            ok2, png = cv2.imencode(".png", depth)
            due = k / args.rate
            while True:  # ticks (and IMU) up to this frame's time, at their own rate
                now = time.monotonic() - t0
                if tick_period is not None and next_tick <= min(now, due):
                    left += 3
                    await ws.send(json.dumps({"type": "ticks", "stamp_ns": first + int(next_tick * 1e9), "left": left,
                                              "right": left, "seq": sent["ticks"]}))
                    sent["ticks"] += 1
                    next_tick += tick_period
                    continue
                if now >= due:
                    break
                await asyncio.sleep(min(due - now, tick_period or 1.0))
            while k_accel < len(accel) and accel[k_accel][0] <= t:
                await ws.send(json.dumps({"type": "imu", "stamp_ns": accel[k_accel][0], "gyro": [0.0, 0.0, 0.0],
                                          "accel": accel[k_accel][1]}))
                sent["imu"] += 1
                k_accel += 1
            await ws.send(frame_message(t, png.tobytes(), jpg.tobytes(), colour.shape[1], colour.shape[0]))
            sent["frames"] += 1
            if args.lockstep:
                while api(args.url, args.token, "GET", f"/api/v1/sessions/{sid}")["frames"] < sent["frames"]:
                    await asyncio.sleep(0.02)
        await ws.send(json.dumps({"type": "end"}))
        try:
            await asyncio.wait_for(reader, 30)
        except (asyncio.TimeoutError, websockets.ConnectionClosed):
            pass
    final = next((a for a in reversed(acks) if a.get("type") == "ack"), {})
    errors = [a["message"] for a in acks if a.get("type") == "error"]
    return {"session": sid, "sent": sent, "acknowledged": final, "errors": errors, "seconds": round(time.monotonic() - t0, 2)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder")
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--token", required=True)
    p.add_argument("--session", help="an existing ingest session's id (default: create one)")
    p.add_argument("--rate", type=float, default=30.0, help="frames per second")
    p.add_argument("--ticks-hz", type=float, default=100.0, help="wheel ticks per second (0: none)")
    p.add_argument("--max-frames", type=int, default=0)
    p.add_argument("--lockstep", action="store_true", help="wait for each frame to be mapped before the next")
    args = p.parse_args()
    try:
        print(json.dumps(asyncio.run(stream(args))))
    except (OSError, websockets.WebSocketException) as e:
        print(f"ingest_client: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
