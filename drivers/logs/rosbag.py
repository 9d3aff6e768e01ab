"""ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 storage) through rosbags' ``AnyReader``.

Message types come from the definitions stored in the bag, else from ROS 2 Humble's standard
types; a connection whose type is unknown is listed with the reason instead of ending the read.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from drivers import DriverError
from drivers.logs.reader import ChannelInfo, LogMessage


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


class RosbagLog:
    """A ROS 1 bag or a ROS 2 bag folder."""

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader

        self.path = Path(path)
        self.kind = "rosbag1" if self.path.is_file() else "rosbag2"
        self.problems: list[str] = []
        self.metadata: dict[str, dict[str, str]] = {}
        try:
            self._reader = AnyReader([self.path], default_typestore=_typestore())
            self._reader.open()
        except Exception as e:  # rosbags raises its own error types for damaged or foreign files
            raise DriverError(f"{self.path} cannot be read as a ROS bag: {type(e).__name__}: {e}") from None
        self._infos: dict[str, ChannelInfo] = {}
        start, end = self._reader.start_time, self._reader.end_time
        for c in self._reader.connections:
            info = self._infos.get(c.topic)
            if info is None:
                enc = "ros1" if self.kind == "rosbag1" else getattr(c.ext, "serialization_format", "cdr")
                info = ChannelInfo(c.topic, c.msgtype, enc)
                if c.msgtype not in self._reader.typestore.fielddefs:
                    info.problem = f"message type {c.msgtype} is not defined in the bag nor among ROS 2's standard types"
                self._infos[c.topic] = info
            info.count += c.msgcount
            if c.msgcount:
                info.first_ns, info.last_ns = start, end

    def channels(self) -> list[ChannelInfo]:
        return list(self._infos.values())

    def attachments(self) -> dict[str, bytes]:
        return {}

    def check(self) -> list[str]:
        for _ in self.messages(None):
            pass
        return list(self.problems)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        wanted = set(self._infos) if topics is None else set(topics)
        conns = [c for c in self._reader.connections if c.topic in wanted and not self._infos[c.topic].problem]
        if not conns:
            return
        counts: dict[str, int] = {}
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            except Exception as e:
                self.problems.append(f"{self.path}: reading stopped: {type(e).__name__}: {e}")
                return
            info = self._infos[conn.topic]
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                self.problems.append(
                    f"{self.path}: a {conn.msgtype} message on {conn.topic} at {t} ns cannot be decoded "
                    f"({type(e).__name__}: {e}); skipped"
                )
                continue
            n = counts.get(conn.topic, 0)
            counts[conn.topic] = n + 1
            yield LogMessage(info, int(t), msg, n)

    def close(self) -> None:
        self._reader.close()
