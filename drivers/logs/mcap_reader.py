"""MCAP files read record by record, so a damaged or truncated file still gives what precedes the
damage, and each problem names the file, the byte offset and what was wrong.

Channels, counts and the time span come from the summary section when the file has one (fast);
a file without one (a recorder killed mid-write) is scanned. Messages are decoded with
mcap-ros2-support (``cdr`` + ``ros2msg``), mcap-protobuf-support (Foxglove's protobuf schemas)
or ``json``; a channel whose schema or encoding cannot be decoded is listed with the reason.
"""

from __future__ import annotations

import contextlib
import io
import json
import mmap
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from drivers import DriverError
from drivers.logs.reader import ChannelInfo, LogMessage

MAGIC = b"\x89MCAP0\r\n"
_OPNAMES = {int(o): o.name.lower() for o in Opcode}


@dataclass
class _Record:
    offset: int
    opcode: int
    body: bytes


@dataclass
class _FileScan:
    """What one pass over a file found."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    first: dict[int, int] = field(default_factory=dict)
    last: dict[int, int] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = False  # reached the footer
    good_until: int = 0  # end offset of the last record read whole


def _decoder_for(channel: Channel, schema: Schema | None) -> Callable[[bytes], Any]:
    """A function decoding this channel's messages; ``ValueError`` says why there is none."""
    enc = channel.message_encoding
    if enc == "cdr":
        if schema is None or schema.encoding != "ros2msg":
            raise ValueError(f"cdr messages need a ros2msg schema, got {schema.encoding if schema else 'none'!r}")
        from mcap_ros2._dynamic import generate_dynamic

        try:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                types = generate_dynamic(schema.name, schema.data.decode())  # type: ignore[no-untyped-call]
        except Exception as e:  # the vendored parser raises its own error types
            raise ValueError(f"schema {schema.name} cannot be parsed: {type(e).__name__} {e}".strip()) from None
        if schema.name not in types:
            raise ValueError(f"schema {schema.name} cannot be parsed")
        return types[schema.name]
    if enc == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise ValueError("protobuf messages need a protobuf schema")
        from mcap_protobuf.decoder import DecoderFactory

        try:
            dec = DecoderFactory().decoder_for(enc, schema)
        except Exception as e:
            raise ValueError(f"protobuf schema {schema.name} cannot be loaded: {e}") from None
        if dec is None:
            raise ValueError(f"protobuf schema {schema.name} cannot be loaded")
        return dec
    if enc == "json":
        return lambda data: json.loads(data)
    raise ValueError(f"unknown message encoding {enc!r} (fusemap decodes cdr, protobuf and json)")


class McapLog:
    """One MCAP file, or the files of a split ROS 2 bag read as one log."""

    kind = "mcap"

    def __init__(self, files: list[Path], root: Path | None = None) -> None:
        if not files:
            raise DriverError(f"{root}: no .mcap files in this bag folder")
        self.files = [Path(f) for f in files]
        self.path = root or self.files[0]
        self.problems: list[str] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self._channels: dict[str, ChannelInfo] | None = None
        self._from_summary = False
        self._decoders: dict[tuple[int, int], Callable[[bytes], Any] | None] = {}
        self._scans: list[_FileScan | None] = [None] * len(self.files)
        self._attachments: dict[str, bytes] | None = None
        for f in self.files:
            with open(f, "rb") as fh:
                head = fh.read(8)
            if head != MAGIC:
                raise DriverError(f"{f} is not an MCAP file (it does not start with the MCAP magic bytes)")

    # -- channels -------------------------------------------------------------------------------
    def channels(self) -> list[ChannelInfo]:
        if self._channels is None:
            self._channels = {}
            self._from_summary = True
            for i, f in enumerate(self.files):
                if not self._channels_from_summary(f):
                    self._from_summary = False
                    self._merge(self._scan(i))
        return list(self._channels.values())

    @property
    def from_summary(self) -> bool:
        """True when every file's channels and counts came from its summary section."""
        self.channels()
        return self._from_summary

    def _channels_from_summary(self, f: Path) -> bool:
        from mcap.reader import SeekingReader

        try:
            with open(f, "rb") as fh:
                reader = SeekingReader(fh, validate_crcs=False)
                summary = reader.get_summary()
                meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()} if summary and summary.metadata_indexes else {}
        except Exception:
            return False
        if summary is None or summary.statistics is None:
            return False
        stats = summary.statistics
        scan = _FileScan(dict(summary.schemas), dict(summary.channels), complete=True)
        for cid in scan.channels:
            scan.counts[cid] = int(stats.channel_message_counts.get(cid, 0))
            if scan.counts[cid]:
                scan.first[cid], scan.last[cid] = stats.message_start_time, stats.message_end_time
        scan.metadata = meta
        self._merge(scan)
        return True

    def _merge(self, scan: _FileScan) -> None:
        assert self._channels is not None
        self.metadata.update(scan.metadata)
        for cid, ch in scan.channels.items():
            schema = scan.schemas.get(ch.schema_id)
            info = self._channels.get(ch.topic)
            if info is None:
                info = ChannelInfo(ch.topic, schema.name if schema else "", ch.message_encoding)
                try:
                    _decoder_for(ch, schema)
                except ValueError as e:
                    info.problem = str(e)
                self._channels[ch.topic] = info
            n = scan.counts.get(cid, 0)
            info.count += n
            if n:
                a, b = scan.first[cid], scan.last[cid]
                info.first_ns = a if info.first_ns is None else min(info.first_ns, a)
                info.last_ns = b if info.last_ns is None else max(info.last_ns, b)

    # -- records --------------------------------------------------------------------------------
    def _records(self, f: Path, problems: list[str]) -> Iterator[_Record]:
        """The top-level records of a file, up to the footer or the first damage that breaks framing."""
        with open(f, "rb") as fh:
            size = fh.seek(0, io.SEEK_END)
            if size <= len(MAGIC):
                problems.append(f"{f}: the file is empty after the MCAP magic bytes")
                return
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                pos = len(MAGIC)
                while pos < size:
                    if pos + 9 > size:
                        problems.append(f"{f}: truncated at offset {size}: the file ends inside a record header at offset {pos}")
                        return
                    op = mm[pos]
                    length = int.from_bytes(mm[pos + 1 : pos + 9], "little")
                    if not (0x01 <= op <= 0x0F or op >= 0x80):
                        problems.append(
                            f"{f}: damaged at offset {pos}: byte 0x{op:02x} is not an MCAP record opcode; "
                            "the rest of the file is not read"
                        )
                        return
                    if pos + 9 + length > size:
                        problems.append(
                            f"{f}: truncated at offset {size}: the {_OPNAMES.get(op, 'unknown')} record at offset {pos} "
                            f"needs {length} bytes but only {size - pos - 9} remain"
                        )
                        return
                    yield _Record(pos, op, mm[pos + 9 : pos + 9 + length])
                    pos += 9 + length
                    if op in (Opcode.FOOTER, Opcode.DATA_END):
                        return

    def _inner(self, f: Path, problems: list[str]) -> Iterator[tuple[int, Schema | Channel | Message | Metadata | Attachment]]:
        """Schemas, channels, messages, metadata and attachments in file order (chunks opened),
        with the offset of the top-level record each came from."""
        for rec in self._records(f, problems):
            try:
                stream = ReadDataStream(io.BytesIO(rec.body))
                if rec.opcode == Opcode.CHUNK:
                    chunk = Chunk.read(stream)
                    try:
                        inner = breakup_chunk(chunk, validate_crc=True)
                    except Exception as e:
                        problems.append(
                            f"{f}: the chunk at offset {rec.offset} is damaged ({type(e).__name__}: {e}); "
                            f"its messages from {chunk.message_start_time} to {chunk.message_end_time} ns are skipped"
                        )
                        continue
                    for r in inner:
                        if isinstance(r, (Schema, Channel, Message)):
                            yield rec.offset, r
                elif rec.opcode == Opcode.SCHEMA:
                    yield rec.offset, Schema.read(stream)
                elif rec.opcode == Opcode.CHANNEL:
                    yield rec.offset, Channel.read(stream)
                elif rec.opcode == Opcode.MESSAGE:
                    yield rec.offset, Message.read(stream, len(rec.body))
                elif rec.opcode == Opcode.METADATA:
                    yield rec.offset, Metadata.read(stream)
                elif rec.opcode == Opcode.ATTACHMENT:
                    yield rec.offset, Attachment.read(stream)
            except Exception as e:
                problems.append(
                    f"{f}: the {_OPNAMES.get(rec.opcode, 'unknown')} record at offset {rec.offset} cannot be parsed "
                    f"({type(e).__name__}: {e}); skipped"
                )

    def _scan(self, i: int) -> _FileScan:
        if self._scans[i] is not None:
            return self._scans[i]  # type: ignore[return-value]
        f = self.files[i]
        scan = _FileScan()
        problems: list[str] = []
        for _, r in self._inner(f, problems):
            if isinstance(r, Schema):
                scan.schemas[r.id] = r
            elif isinstance(r, Channel):
                scan.channels[r.id] = r
            elif isinstance(r, Message):
                scan.counts[r.channel_id] = scan.counts.get(r.channel_id, 0) + 1
                scan.first[r.channel_id] = min(scan.first.get(r.channel_id, r.log_time), r.log_time)
                scan.last[r.channel_id] = max(scan.last.get(r.channel_id, r.log_time), r.log_time)
            elif isinstance(r, Metadata):
                scan.metadata[r.name] = dict(r.metadata)
            elif isinstance(r, Attachment):
                scan.attachments[r.name] = bytes(r.data)
        self._note(problems)
        self._scans[i] = scan
        return scan

    def _note(self, problems: list[str]) -> None:
        for p in problems:
            if p not in self.problems:
                self.problems.append(p)

    def check(self) -> list[str]:
        """Read every record of every file (CRCs checked); the problems found (empty: the log is whole)."""
        for i in range(len(self.files)):
            self._scans[i] = None
            self._scan(i)
        return list(self.problems)

    def attachments(self) -> dict[str, bytes]:
        if self._attachments is None:
            self._attachments = {}
            for i in range(len(self.files)):
                self._attachments.update(self._scan(i).attachments)
        return self._attachments

    # -- messages -------------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Decoded messages of ``topics`` (all when None) in file order; a message that cannot be
        decoded is noted in ``problems`` and skipped."""
        infos = {c.topic: c for c in self.channels()}
        wanted = set(infos) if topics is None else set(topics)
        counts: dict[str, int] = {}
        for i, f in enumerate(self.files):
            schemas: dict[int, Schema] = {}
            chans: dict[int, Channel] = {}
            problems: list[str] = []
            for offset, r in self._inner(f, problems):
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    chans[r.id] = r
                elif isinstance(r, Message):
                    ch = chans.get(r.channel_id)
                    if ch is None or ch.topic not in wanted:
                        continue
                    info = infos.get(ch.topic)
                    if info is None or info.problem:
                        continue
                    key = (i, ch.id)
                    if key not in self._decoders:
                        try:
                            self._decoders[key] = _decoder_for(ch, schemas.get(ch.schema_id))
                        except ValueError as e:
                            self._decoders[key] = None
                            info.problem = str(e)
                    dec = self._decoders[key]
                    if dec is None:
                        continue
                    try:
                        msg = dec(r.data)
                    except Exception as e:
                        problems.append(
                            f"{f}: a {info.msgtype} message on {ch.topic} (record at offset {offset}) cannot be decoded "
                            f"({type(e).__name__}: {e}); skipped"
                        )
                        continue
                    n = counts.get(ch.topic, 0)
                    counts[ch.topic] = n + 1
                    yield LogMessage(info, r.log_time, msg, n)
            self._note(problems)
