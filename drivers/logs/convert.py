"""Any source to an MCAP file: fusemap's Foxglove recording (default) or a ROS 2 bag (``ros2``);
and ``recover``: a damaged or unfinished MCAP rewritten whole, with a summary."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers import DriverError
from slam.rig import Rig


@dataclass
class ConvertReport:
    out: Path
    frames: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


def rig_yaml(source: Any) -> tuple[str | None, Rig]:
    """The rig as ``calibration.yaml`` text (the folder's own file when it has one)."""
    rig: Rig = source.rig()
    root = getattr(source, "root", None)
    if root is not None and Path(root).is_dir() and (Path(root) / "calibration.yaml").is_file():
        return (Path(root) / "calibration.yaml").read_text(), rig
    if getattr(source, "_rig_yaml", None):
        return source._rig_yaml, rig
    doc: dict[str, Any] = {"T_base_camera": np.asarray(rig.T_base_camera).tolist(), "T_base_imu": np.asarray(rig.T_base_imu).tolist()}
    return yaml.safe_dump(doc), rig


def _events(source: Any) -> list[tuple[int, int, Any]]:
    gt = source.groundtruth()
    streams: list[list[Any]] = [
        list(source.wheel_ticks()), list(source.imu()),
        list(source.poses()) if hasattr(source, "poses") else [],
        list(zip(gt.stamps_ns.tolist(), gt.poses)) if gt is not None else [],
    ]
    out = []
    for k, s in enumerate(streams):
        for e in s:
            out.append((int(e[0]) if isinstance(e, tuple) else int(e.stamp_ns), k, e))
    out.sort(key=lambda e: (e[0], e[1]))
    return out


def convert(source: Any, out: str | Path, ros2: bool = False, colour_format: str = "png") -> ConvertReport:
    """Write ``source`` (any registry source) to ``out``; frames in order with every other sample
    stamped before each frame written ahead of it."""
    from drivers.logs.mcap_writer import McapRecorder
    from drivers.logs.ros2_writer import Ros2McapWriter

    out = Path(out)
    text, rig = rig_yaml(source)
    events = _events(source)
    report = ConvertReport(out)
    if ros2:
        w: Any = Ros2McapWriter(out, source.intrinsics, source.depth_scale)
    else:
        meta = {"source": str(getattr(source, "root", source.name))}
        if rig.R_camera_imu is not None:
            meta["R_camera_imu"] = json.dumps(np.asarray(rig.R_camera_imu).tolist())
        w = McapRecorder(out, source.intrinsics, source.depth_scale, rig_yaml=text, colour_format=colour_format, metadata=meta)
    first = True
    k = 0

    def write_event(e: tuple[int, int, Any]) -> None:
        stamp, kind, item = e
        if kind == 0:
            if ros2:
                report.problems.append("wheel ticks have no ROS 2 message type; not written") if not report.problems else None
            else:
                w.write_wheel_ticks(item)
        elif kind == 1:
            w.write_imu(item)
        elif kind == 2:
            (w.write_odometry if ros2 else w.write_pose)(item)
        else:
            (w.write_pose if ros2 else w.write_groundtruth)(stamp, item[1])

    try:
        for frame in source:
            if first and ros2:
                w.write_camera_mount(rig.T_base_camera, frame.stamp_ns)
            first = False
            while k < len(events) and events[k][0] <= frame.stamp_ns:
                write_event(events[k])
                k += 1
            w.write_frame(frame)
            report.frames += 1
        for e in events[k:]:
            write_event(e)
    finally:
        w.close()
    report.counts = dict(w.counts)
    report.problems += list(getattr(source, "problems", []))
    return report


def recover(src: str | Path, out: str | Path) -> ConvertReport:
    """Copy every readable schema, channel, message, metadata record and attachment of ``src``
    (damaged, truncated or never finished) into ``out``, a whole MCAP with a summary."""
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    from drivers.logs.mcap_reader import McapLog

    src, out = Path(src), Path(out)
    if src.resolve() == out.resolve():
        raise DriverError(f"{out}: write the recovered file next to the damaged one, not over it")
    log = McapLog([src])
    report = ConvertReport(out)
    problems: list[str] = []
    with open(out, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        header_profile = ""
        try:
            from mcap.reader import make_reader

            with open(src, "rb") as f:
                header_profile = make_reader(f).get_header().profile
        except Exception:
            pass
        w.start(profile=header_profile, library="fusemap recover")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        pending: dict[int, Channel] = {}
        for _, r in log._inner(src, problems):
            if isinstance(r, Schema) and r.id not in schemas:
                schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel) and r.id not in channels:
                if r.schema_id != 0 and r.schema_id not in schemas:
                    pending[r.id] = r
                    continue
                channels[r.id] = w.register_channel(r.topic, r.message_encoding, schemas.get(r.schema_id, 0), dict(r.metadata))
            elif isinstance(r, Message):
                if r.channel_id not in channels and r.channel_id in pending and pending[r.channel_id].schema_id in schemas:
                    c = pending.pop(r.channel_id)
                    channels[c.id] = w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], dict(c.metadata))
                if r.channel_id not in channels:
                    continue
                w.add_message(channels[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
                report.counts[str(r.channel_id)] = report.counts.get(str(r.channel_id), 0) + 1
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Attachment):
                w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
        w.finish()
    report.problems = problems
    report.frames = sum(report.counts.values())
    return report
