"""Incremental parser of the encoder byte stream: bytes in, messages out.

It never raises on bad input. Garbage, cut-off lines and corrupted lines are
counted in ``ParserStats`` (with the last error's text) and skipped; a valid
line that starts after a ``\\n`` (or at a ``$``) is decoded whatever came before.

The 32-bit wire fields are extended to unbounded integers: ``seq`` and the
counts stay continuous across wrap-around, across link gaps (the counts are
cumulative, so the motion during a gap is recovered) and across a board reboot
or ``RST`` (the counts continue from the last value seen; only the motion
between that sample and the reset is unknown, and it is counted in
``count_rebases``).
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field

from drivers.encoder.protocol import (
    MAX_LINE,
    STATUS_BOOT,
    STATUS_COUNTS_RESET,
    Command,
    ErrorKind,
    ProtocolError,
    Reply,
    Sample,
    decode_line,
)

_U32 = 1 << 32


def _signed_delta(new: int, old: int) -> int:
    """new - old for two 32-bit wire values, as a signed 32-bit difference."""
    d = (new - old) % _U32
    return d - _U32 if d >= _U32 // 2 else d


@dataclass(frozen=True)
class DecodedSample:
    """A sample with its 32-bit fields extended.

    seq, left, right: continuous host-side values. time_us: device microseconds
    since the board's last boot (restarts when ``epoch`` changes).
    missed_before: sequence numbers missing just before this sample.
    """

    seq: int
    time_us: int
    left: int
    right: int
    status: int
    epoch: int
    missed_before: int
    wire: Sample


@dataclass
class ParserStats:
    bytes_in: int = 0
    lines_ok: int = 0
    samples: int = 0
    bad_lines: int = 0
    garbage_bytes: int = 0
    errors: Counter[str] = field(default_factory=Counter)
    seq_gaps: int = 0
    missed_samples: int = 0
    duplicates: int = 0
    boots: int = 0
    count_rebases: int = 0
    last_error: str = ""

    def summary(self) -> str:
        errs = ", ".join(f"{k} {v}" for k, v in sorted(self.errors.items())) or "none"
        return (
            f"{self.samples} samples, {self.bad_lines} bad lines ({errs}), {self.garbage_bytes} garbage bytes, "
            f"{self.seq_gaps} gaps / {self.missed_samples} missed samples"
        )


ParsedMessage = DecodedSample | Reply | Command

_OUT, _IN, _DISCARD = 0, 1, 2


class StreamParser:
    """Feed bytes with ``feed``; it returns the messages completed by them."""

    def __init__(self, recent_errors: int = 32) -> None:
        self.stats = ParserStats()
        self.recent_errors: deque[ProtocolError] = deque(maxlen=recent_errors)
        self._state = _OUT
        self._buf = bytearray()
        self._garbage_run = 0
        self._last: Sample | None = None
        self._seq = 0
        self._time_us = 0
        self._left = 0
        self._right = 0
        self._epoch = 0

    # -- errors -----------------------------------------------------------------------------------
    def _error(self, err: ProtocolError) -> None:
        self.stats.bad_lines += 1
        self.stats.errors[err.kind.value] += 1
        self.stats.last_error = str(err)
        self.recent_errors.append(err)

    def _end_garbage(self) -> None:
        if self._garbage_run:
            self._error(ProtocolError(ErrorKind.NO_START, b"", f"{self._garbage_run} bytes outside a line"))
            self._garbage_run = 0

    # -- byte stream ------------------------------------------------------------------------------
    def feed(self, data: bytes) -> list[ParsedMessage]:
        out: list[ParsedMessage] = []
        self.stats.bytes_in += len(data)
        buf = self._buf
        for byte in data:
            if byte == 0x24:  # '$'
                if self._state == _IN:
                    self._error(ProtocolError(ErrorKind.TRUNCATED, bytes(buf), "a new '$' arrived before the line's end"))
                self._end_garbage()
                buf.clear()
                buf.append(byte)
                self._state = _IN
            elif byte == 0x0A:  # '\n'
                if self._state == _IN:
                    self._line(bytes(buf), out)
                    buf.clear()
                self._end_garbage()
                self._state = _OUT
            elif self._state == _IN:
                buf.append(byte)
                if len(buf) >= MAX_LINE:
                    self._error(ProtocolError(ErrorKind.TOO_LONG, bytes(buf), f"no newline within {MAX_LINE} bytes"))
                    self.stats.garbage_bytes += len(buf)
                    buf.clear()
                    self._state = _DISCARD
            else:
                self.stats.garbage_bytes += 1
                if self._state == _OUT and byte != 0x0D:
                    self._garbage_run += 1
        return out

    def _line(self, line: bytes, out: list[ParsedMessage]) -> None:
        try:
            msg = decode_line(line)
        except ProtocolError as err:
            self._error(err)
            return
        self.stats.lines_ok += 1
        if isinstance(msg, Sample):
            decoded = self._extend(msg)
            if decoded is not None:
                out.append(decoded)
        else:
            out.append(msg)

    # -- wrap-around extension --------------------------------------------------------------------
    def _extend(self, s: Sample) -> DecodedSample | None:
        last = self._last
        missed = 0
        if last is None:
            self._seq, self._time_us = s.seq, s.time_us
            self._left, self._right = s.left, s.right
            if s.status & STATUS_BOOT:
                self.stats.boots += 1
        elif s.status & STATUS_BOOT:
            # The board restarted: seq and time restart, counts continue from the last value seen.
            self.stats.boots += 1
            self.stats.count_rebases += 1
            self._epoch += 1
            self._seq += 1
            self._time_us = s.time_us
            self._left += s.left
            self._right += s.right
        else:
            dseq = (s.seq - last.seq) % _U32
            if dseq == 0:
                self.stats.duplicates += 1
                return None
            if dseq >= _U32 // 2:
                # seq went backwards without a BOOT flag: not a sample of this stream order.
                self._error(
                    ProtocolError(ErrorKind.OUT_OF_ORDER, b"", f"seq {s.seq} is {_U32 - dseq} behind {last.seq} (out of order)")
                )
                return None
            missed = dseq - 1
            if missed:
                self.stats.seq_gaps += 1
                self.stats.missed_samples += missed
            self._seq += dseq
            self._time_us += (s.time_us - last.time_us) % _U32
            if s.status & STATUS_COUNTS_RESET:
                self.stats.count_rebases += 1
                self._left += s.left
                self._right += s.right
            else:
                self._left += _signed_delta(s.left, last.left)
                self._right += _signed_delta(s.right, last.right)
        self._last = s
        self.stats.samples += 1
        return DecodedSample(self._seq, self._time_us, self._left, self._right, s.status, self._epoch, missed, s)
