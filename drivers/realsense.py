"""Intel RealSense: recordings (``.bag`` written by the RealSense Viewer / librealsense, a ROS 1
bag with topics under ``/device_0/``) and live cameras, both through Open3D's librealsense
bindings (``t.io.RSBagReader``, ``t.io.RealSenseSensor``): depth aligned to colour, the device's
intrinsics and depth scale.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers import DriverError
from slam.rig import Rig
from slam.trajectory_io import Trajectory
from slam.types import CameraIntrinsics, ImuSample, RgbdFrame, WheelTicks


def is_realsense_bag(path: Path) -> bool:
    """A ROS 1 bag whose topics are librealsense's ``/device_0/...`` layout."""
    try:
        from rosbags.rosbag1 import Reader

        with Reader(path) as r:
            return any(c.topic.startswith("/device_0/") for c in r.connections)
    except Exception:
        return False


def _intrinsics(meta: Any) -> tuple[CameraIntrinsics, float]:
    """Open3D's RGBD video metadata (its JSON form) as intrinsics and depth scale."""
    d = json.loads(meta.to_json()) if hasattr(meta, "to_json") else {}
    w, h = int(d.get("width", 0)), int(d.get("height", 0))
    K = np.asarray(d.get("intrinsic_matrix", [0] * 9), dtype=np.float64).reshape(3, 3, order="F")
    scale = float(d.get("depth_scale", 1000.0))
    if not (w and h and K[0, 0] > 0):
        raise DriverError("the RealSense recording does not state its colour intrinsics")
    return CameraIntrinsics(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]), scale


@dataclass
class RealSenseBagSource:
    root: Path
    intrinsics: CameraIntrinsics
    depth_scale: float
    max_frames: int = 0
    stride: int = 1
    name: str = "realsense-bag"
    problems: list[str] = field(default_factory=list)
    _count: int = 0

    @classmethod
    def open(cls, path: str | Path, intrinsics: CameraIntrinsics | None = None, max_frames: int = 0,
             stride: int = 1) -> "RealSenseBagSource":
        import open3d as o3d

        p = Path(path)
        reader = o3d.t.io.RSBagReader()
        if not reader.open(str(p)):
            raise DriverError(f"{p}: Open3D's RealSense reader cannot open this bag (is it a librealsense recording?)")
        try:
            K, scale = _intrinsics(reader.metadata)
            count = 0
            while not reader.is_eof():
                reader.next_frame()
                count += 1
        finally:
            reader.close()
        src = cls(p, intrinsics or K, scale, max_frames, max(1, stride))
        n = len(range(0, count, src.stride))
        src._count = min(n, max_frames) if max_frames > 0 else n
        return src

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[RgbdFrame]:
        import open3d as o3d

        reader = o3d.t.io.RSBagReader()
        reader.open(str(self.root))
        try:
            k = emitted = 0
            while not reader.is_eof() and (not self.max_frames or emitted < self.max_frames):
                im = reader.next_frame()
                stamp = int(reader.get_timestamp()) * 1000  # microseconds
                if k % self.stride == 0:
                    colour = np.asarray(im.color.to_legacy()).astype(np.uint8)
                    depth = np.asarray(im.depth.to_legacy()).astype(np.uint16)
                    if colour.ndim == 3 and colour.shape[:2] == depth.shape:
                        yield RgbdFrame(stamp, colour[:, :, :3], depth, self.depth_scale, self.intrinsics, index=emitted)
                        emitted += 1
                    else:
                        self.problems.append(f"{self.root}: frame {k} has colour {colour.shape} and depth {depth.shape}; skipped")
                k += 1
        finally:
            reader.close()

    def groundtruth(self) -> Trajectory | None:
        return None

    def imu(self) -> list[ImuSample]:
        return []

    def wheel_ticks(self) -> list[WheelTicks]:
        return []

    def rig(self) -> Rig:
        return Rig()


class RealSenseCamera:
    """A live RealSense through Open3D's ``t.io.RealSenseSensor`` (depth aligned to colour)."""

    def __init__(self, sensor: Any, intrinsics: CameraIntrinsics, depth_scale: float, serial: str) -> None:
        self._sensor = sensor
        self.intrinsics = intrinsics
        self.depth_scale = depth_scale
        self.name = f"realsense://{serial}"

    @classmethod
    def open(cls, serial: str | None = None, width: int = 640, height: int = 480, fps: int = 30) -> "RealSenseCamera":
        import open3d as o3d

        try:
            devices = o3d.t.io.RealSenseSensor.enumerate_devices()
        except Exception as e:
            raise DriverError(f"realsense://{serial or ''}: librealsense is not usable here: {e}") from None
        if not devices:
            raise DriverError(f"realsense://{serial or ''}: no RealSense camera is connected (check the USB 3 cable and udev rules)")
        serials = [str(d.serial) for d in devices]
        if serial and serial not in serials:
            raise DriverError(f"realsense://{serial}: no camera with that serial; connected: {', '.join(serials)}")
        cfg = o3d.t.io.RealSenseSensorConfig({
            "serial": serial or "", "color_format": "RS2_FORMAT_RGB8", "color_resolution": f"{width},{height}",
            "depth_format": "RS2_FORMAT_Z16", "depth_resolution": f"{width},{height}", "fps": str(fps),
        })
        sensor = o3d.t.io.RealSenseSensor()
        sensor.init_sensor(cfg, 0)
        K, scale = _intrinsics(sensor.get_metadata())
        return cls(sensor, K, scale, serial or serials[0])

    def __iter__(self) -> Iterator[RgbdFrame]:
        self._sensor.start_capture(False)
        i = 0
        try:
            while True:
                im = self._sensor.capture_frame(True, True)  # wait, align depth to colour
                stamp = int(self._sensor.get_timestamp()) * 1000
                colour = np.asarray(im.color.to_legacy()).astype(np.uint8)[:, :, :3]
                depth = np.asarray(im.depth.to_legacy()).astype(np.uint16)
                yield RgbdFrame(stamp, colour, depth, self.depth_scale, self.intrinsics, index=i)
                i += 1
        finally:
            self._sensor.stop_capture()

    def rig(self) -> Rig:
        return Rig()

    def close(self) -> None:
        try:
            self._sensor.stop_capture()
        except Exception:
            pass
