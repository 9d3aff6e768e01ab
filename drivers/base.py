"""The protocols every source implements, so a replayed log and a live sensor take one path."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

from slam.rig import Rig
from slam.trajectory_io import Trajectory
from slam.types import CameraIntrinsics, ImuSample, RgbdFrame, WheelTicks


@runtime_checkable
class FrameSource(Protocol):
    """A sequence of RGB-D frames from one camera."""

    name: str
    intrinsics: CameraIntrinsics
    depth_scale: float

    def __iter__(self) -> Iterator[RgbdFrame]: ...

    def __len__(self) -> int: ...


class DatasetSource(FrameSource, Protocol):
    """A recorded folder: frames plus, where it has them, ground truth and other sensors."""

    root: Path

    def groundtruth(self) -> Trajectory | None:
        """Ground-truth T_world_camera, if the recording has it."""

    def imu(self) -> list[ImuSample]: ...

    def wheel_ticks(self) -> list[WheelTicks]: ...

    def rig(self) -> Rig:
        """The sensors around the camera: wheel calibration and mounts (a hand-held camera: no wheels)."""
