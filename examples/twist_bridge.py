#!/usr/bin/env python3
"""Robot-side drive bridge: the operator page's velocity commands -> ROS 2 ``geometry_msgs/Twist``.

Runs on the robot (or next to its motor controller). It listens to one session's drive commands
on the service and publishes each as a Twist on ``/cmd_vel`` (``linear.x`` m/s, ``angular.z``
rad/s, REP-103: x forward, z up, positive = turn left). Without ROS 2 (``rclpy`` not importable)
it prints the commands instead, one line each, so the link can be checked from any shell.

    python examples/twist_bridge.py --url http://ROBOT-HOST:8000 --session ID --token TOKEN
    python examples/twist_bridge.py ... --poll          # GET the command every 100 ms instead

Where the commands come from:

* default: the WebSocket ``WS /api/v1/sessions/{id}/drive?token=...``; every JSON message with
  ``linear_m_s`` and ``angular_rad_s`` is a command (a message with ``"accepted": false`` is not);
* ``--poll``: ``GET /api/v1/sessions/{id}/drive`` every ``--period`` seconds, the command in force.

Safety, on the robot's side whatever the service does (the dead-man rule): the newest command
is republished every ``--period`` seconds while it is younger than ``--hold`` (0.5 s); after
that, and whenever the link drops, the bridge publishes zero and keeps publishing zero until a
new command arrives. Speeds are clamped to ``--max-linear`` / ``--max-angular``. Ctrl-C
publishes a last zero before exiting.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import sys
import time
from dataclasses import dataclass
from urllib.parse import quote, urlparse


@dataclass
class Command:
    linear_m_s: float = 0.0
    angular_rad_s: float = 0.0
    received_at: float = -math.inf  # time.monotonic()


def parse_command(text: str, max_linear: float, max_angular: float) -> Command | None:
    """A command from one message, clamped; None for anything that is not one."""
    try:
        d = json.loads(text)
        if not isinstance(d, dict) or d.get("accepted") is False:
            return None
        v, w = float(d["linear_m_s"]), float(d["angular_rad_s"])
    except (ValueError, KeyError, TypeError):
        return None
    if not (math.isfinite(v) and math.isfinite(w)):
        return None
    return Command(max(-max_linear, min(max_linear, v)), max(-max_angular, min(max_angular, w)), time.monotonic())


def command_in_force(cmd: Command, hold_s: float, now: float | None = None) -> tuple[float, float]:
    """The velocity to send now: the command while it is fresh, zero once it is older than ``hold_s``."""
    now = time.monotonic() if now is None else now
    if now - cmd.received_at > hold_s:
        return 0.0, 0.0
    return cmd.linear_m_s, cmd.angular_rad_s


class PrintPublisher:
    """Stands in for ROS 2: one line per published command (only when it changes, plus every second)."""

    def __init__(self) -> None:
        self._last: tuple[float, float] | None = None
        self._last_at = 0.0

    def publish(self, v: float, w: float) -> None:
        now = time.monotonic()
        if (v, w) != self._last or now - self._last_at >= 1.0:
            print(f"cmd_vel linear.x={v:+.3f} m/s angular.z={w:+.3f} rad/s", flush=True)
            self._last, self._last_at = (v, w), now

    def close(self) -> None:
        pass


class RosPublisher:
    """``geometry_msgs/Twist`` on a topic through rclpy."""

    def __init__(self, topic: str) -> None:
        import rclpy
        from geometry_msgs.msg import Twist

        rclpy.init()
        self._rclpy, self._Twist = rclpy, Twist
        self._node = rclpy.create_node("fusemap_twist_bridge")
        self._pub = self._node.create_publisher(Twist, topic, 10)

    def publish(self, v: float, w: float) -> None:
        msg = self._Twist()
        msg.linear.x, msg.angular.z = float(v), float(w)
        self._pub.publish(msg)

    def close(self) -> None:
        self._node.destroy_node()
        self._rclpy.shutdown()


def make_publisher(topic: str, force_print: bool):
    if not force_print:
        try:
            return RosPublisher(topic), f"publishing geometry_msgs/Twist on {topic}"
        except ImportError:
            pass
    return PrintPublisher(), "rclpy not importable: printing the commands instead of publishing them"


class Bridge:
    def __init__(self, args: argparse.Namespace, publisher) -> None:  # noqa: ANN001
        self.args, self.publisher = args, publisher
        self.cmd = Command()
        self.stop = asyncio.Event()

    def _take(self, text: str) -> None:
        c = parse_command(text, self.args.max_linear, self.args.max_angular)
        if c is not None:
            self.cmd = c
            self.publisher.publish(c.linear_m_s, c.angular_rad_s)  # at once, not at the next tick

    async def publish_loop(self) -> None:
        while not self.stop.is_set():
            self.publisher.publish(*command_in_force(self.cmd, self.args.hold))
            try:
                await asyncio.wait_for(self.stop.wait(), self.args.period)
            except asyncio.TimeoutError:
                pass
        self.publisher.publish(0.0, 0.0)

    def _api(self) -> str:
        return self.args.url.rstrip("/") + f"/api/v1/sessions/{quote(self.args.session)}/drive"

    async def websocket_loop(self) -> None:
        import websockets

        u = urlparse(self._api())
        ws_url = f"{'wss' if u.scheme == 'https' else 'ws'}://{u.netloc}{u.path}?token={quote(self.args.token)}"
        backoff = 0.5
        while not self.stop.is_set():
            try:
                async with websockets.connect(ws_url, open_timeout=5) as ws:
                    log(f"connected to {ws_url.split('?')[0]}")
                    backoff = 0.5
                    while not self.stop.is_set():
                        try:
                            text = await asyncio.wait_for(ws.recv(), 0.5)
                        except asyncio.TimeoutError:
                            continue
                        self._take(text if isinstance(text, str) else text.decode())
            except (OSError, asyncio.TimeoutError, websockets.WebSocketException) as e:
                reason = getattr(e, "reason", "") or str(e) or type(e).__name__
                log(f"drive link down ({reason}); robot held at zero; retrying in {backoff:.1f} s")
            self.cmd = Command()  # the link dropped: stop now
            try:
                await asyncio.wait_for(self.stop.wait(), backoff)
            except asyncio.TimeoutError:
                pass
            backoff = min(backoff * 2, 5.0)

    async def poll_loop(self) -> None:
        import httpx

        headers = {"Authorization": f"Bearer {self.args.token}"}
        async with httpx.AsyncClient(headers=headers, timeout=2.0) as client:
            failing = False
            while not self.stop.is_set():
                try:
                    r = await client.get(self._api())
                    if r.status_code == 401:
                        log("the service refused the token (401); pass the token that fusemap serve printed")
                        self.stop.set()
                        break
                    r.raise_for_status()
                    self._take(r.text)
                    failing = False
                except httpx.HTTPError as e:
                    if not failing:
                        log(f"cannot poll {self._api()}: {e}; robot held at zero")
                    failing = True
                    self.cmd = Command()
                try:
                    await asyncio.wait_for(self.stop.wait(), self.args.period)
                except asyncio.TimeoutError:
                    pass


def log(msg: str) -> None:
    print(f"twist_bridge: {msg}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the service (default %(default)s)")
    p.add_argument("--session", required=True, help="the session id the operator drives")
    p.add_argument("--token", required=True, help="the service's access token (FUSEMAP_TOKEN)")
    p.add_argument("--topic", default="/cmd_vel", help="ROS 2 topic (default %(default)s)")
    p.add_argument("--poll", action="store_true", help="poll GET .../drive instead of the WebSocket")
    p.add_argument("--period", type=float, default=0.1, help="publish (and poll) period, s (default %(default)s)")
    p.add_argument("--hold", type=float, default=0.5, help="a command holds this long, s (default %(default)s)")
    p.add_argument("--max-linear", type=float, default=0.6, help="clamp, m/s (default %(default)s)")
    p.add_argument("--max-angular", type=float, default=1.2, help="clamp, rad/s (default %(default)s)")
    p.add_argument("--print", dest="force_print", action="store_true", help="print even when rclpy is available")
    args = p.parse_args(argv)
    if not (args.period > 0 and args.hold > 0 and args.max_linear > 0 and args.max_angular > 0):
        p.error("--period, --hold, --max-linear and --max-angular must be positive")
    publisher, how = make_publisher(args.topic, args.force_print)
    log(how)

    async def run() -> None:
        bridge = Bridge(args, publisher)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, bridge.stop.set)
        source = bridge.poll_loop() if args.poll else bridge.websocket_loop()
        await asyncio.gather(bridge.publish_loop(), source)

    try:
        asyncio.run(run())
    finally:
        publisher.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
