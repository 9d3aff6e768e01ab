"""A source that records what it delivers: every frame, IMU sample, wheel tick and external pose
goes to an ``McapRecorder`` as it passes, so a run over a live camera leaves a replayable log."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from drivers.logs.mcap_writer import McapRecorder
from slam.types import RgbdFrame


class RecordingSource:
    """``source`` with everything it yields written to ``recorder`` (the other sensors, and a
    recording's ground truth, once when iteration starts). Attributes and methods not named here are the source's."""

    def __init__(self, source: Any, recorder: McapRecorder) -> None:
        self.source = source
        self.recorder = recorder

    def __getattr__(self, name: str) -> Any:
        return getattr(self.source, name)

    def __len__(self) -> int:
        return len(self.source)

    def __iter__(self) -> Iterator[RgbdFrame]:
        for t in self.source.wheel_ticks():
            self.recorder.write_wheel_ticks(t)
        for s in self.source.imu():
            self.recorder.write_imu(s)
        for p in (self.source.poses() if hasattr(self.source, "poses") else []):
            self.recorder.write_pose(p)
        gt = self.source.groundtruth() if hasattr(self.source, "groundtruth") else None
        for stamp, T in zip(gt.stamps_ns.tolist(), gt.poses) if gt is not None else ():
            self.recorder.write_groundtruth(stamp, T)
        for frame in self.source:
            self.recorder.write_frame(frame)
            yield frame
