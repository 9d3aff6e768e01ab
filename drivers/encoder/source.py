"""Encoder board as an odometry source: link + parser + clock mapping -> ``slam.types.WheelTicks``.

Counts are cumulative, so an outage loses no motion: the first sample after it carries it all.
Each outage is reported as a ``LinkGap`` (how long, which sequence numbers were missed).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from drivers import DriverError
from drivers.encoder.clock import ClockMapper
from drivers.encoder.parser import DecodedSample, StreamParser
from drivers.encoder.protocol import Command, Reply, encode_command
from drivers.encoder.transport import ReconnectingLink, open_transport
from slam.types import WheelTicks


@dataclass(frozen=True)
class LinkGap:
    """Samples that never arrived: seq first_missed .. first_missed + missed - 1."""

    first_missed: int
    missed: int
    duration_s: float  # device time between the samples either side of the gap
    left_change: int  # motion recovered across the gap from the cumulative counts
    right_change: int
    link_lost: bool  # the transport dropped during the gap (else: lines lost or corrupted)


class EncoderSource:
    def __init__(
        self,
        link: ReconnectingLink,
        parser: StreamParser | None = None,
        clock: ClockMapper | None = None,
        host_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.link = link
        self.parser = parser or StreamParser()
        self.clock = clock or ClockMapper()
        self._host_ns = host_ns
        self.gaps: list[LinkGap] = []
        self.replies: deque[Reply] = deque(maxlen=32)
        self._pending: deque[WheelTicks] = deque()
        self._last: DecodedSample | None = None
        self._epoch = 0
        self._events_seen = 0
        self._dropped = False  # the link was lost since the last sample

    @classmethod
    def from_url(cls, url: str, **kwargs) -> "EncoderSource":
        return cls(ReconnectingLink(open_transport(url)), **kwargs)

    def _link_dropped_since_last(self) -> bool:
        events = self.link.events[self._events_seen :]
        self._events_seen = len(self.link.events)
        return any(e.kind == "lost" for e in events)

    def _ticks(self, s: DecodedSample, arrival_ns: int, dropped: bool) -> WheelTicks:
        if s.epoch != self._epoch:
            self.clock.reset()
            self._epoch = s.epoch
        self.clock.add(s.time_us, arrival_ns)
        if s.missed_before and self._last is not None:
            self.gaps.append(
                LinkGap(
                    first_missed=self._last.seq + 1,
                    missed=s.missed_before,
                    duration_s=(s.time_us - self._last.time_us) / 1e6,
                    left_change=s.left - self._last.left,
                    right_change=s.right - self._last.right,
                    link_lost=dropped,
                )
            )
        self._last = s
        return WheelTicks(self.clock.to_host_ns(s.time_us), s.left, s.right, s.seq, s.time_us)

    def poll(self, timeout: float = 0.05) -> list[WheelTicks]:
        """Whatever ticks arrived within timeout (possibly none). Never raises on link trouble."""
        out = list(self._pending)
        self._pending.clear()
        data = self.link.read(timeout)
        if not data:
            return out
        arrival = self._host_ns()
        # an outage belongs to the next sample, which may come several reads after the reconnect
        self._dropped = self._link_dropped_since_last() or self._dropped
        for msg in self.parser.feed(data):
            if isinstance(msg, DecodedSample):
                out.append(self._ticks(msg, arrival, self._dropped))
                self._dropped = False
            elif isinstance(msg, Reply):
                self.replies.append(msg)
        return out

    def __iter__(self) -> Iterator[WheelTicks]:
        while True:
            yield from self.poll()

    def command(self, cmd: Command, timeout_s: float = 1.0) -> Reply:
        """Send a command and wait for its reply; ticks arriving meanwhile are kept for poll()."""
        self.replies.clear()
        deadline = time.monotonic() + timeout_s
        sent = False
        while time.monotonic() < deadline:
            if not sent:
                sent = self.link.write(encode_command(cmd))
            self._pending.extend(self.poll(0.02))
            for r in self.replies:
                if r.command in (cmd.name, "?"):
                    return r
        raise DriverError(
            f"no reply to {cmd.name} within {timeout_s} s over {self.link.transport.description}; "
            f"link {'up' if self.link.connected else 'down: ' + self.link.last_error}. Check that the board "
            "runs fusemap encoder firmware (protocol 1) and that the bridge passes host-to-board bytes"
        )

    def close(self) -> None:
        self.link.close()
