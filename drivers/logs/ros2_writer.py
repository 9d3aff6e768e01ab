"""ROS 2 out: an MCAP file with the ``ros2`` profile (CDR messages, ``ros2msg`` schemas) that
``ros2 bag play`` reads: sensor_msgs/Image and CameraInfo, sensor_msgs/Imu, nav_msgs/Odometry,
geometry_msgs/PoseStamped (ground truth) and tf_static (base_link -> camera).

Message definitions come from rosbags' ROS 2 Humble type store; messages are encoded by
mcap-ros2-support.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from slam.types import CameraIntrinsics, ImuSample, PoseStamped, RgbdFrame

COLOUR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/depth/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
IMU_TOPIC = "/imu"
ODOM_TOPIC = "/odom"
GT_TOPIC = "/groundtruth"
TF_STATIC_TOPIC = "/tf_static"
TF_TOPIC = "/tf"


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": int(stamp_ns) // 1_000_000_000, "nanosec": int(stamp_ns) % 1_000_000_000}


def _header(stamp_ns: int, frame: str) -> dict[str, Any]:
    return {"stamp": _time(stamp_ns), "frame_id": frame}


def _pose(T: npt.NDArray[np.float64]) -> dict[str, Any]:
    x, y, z, w = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    p = np.asarray(T)[:3, 3]
    return {"position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}}


def _transform(T: npt.NDArray[np.float64]) -> dict[str, Any]:
    p = _pose(T)
    return {"translation": p["position"], "rotation": p["orientation"]}


class Ros2McapWriter:
    """Writes slam types as ROS 2 messages. Depth in millimetres (16UC1) when the source's depth
    scale is 1000, else 32FC1 metres (lossless for any scale)."""

    def __init__(self, path: str | Path, intrinsics: CameraIntrinsics, depth_scale: float,
                 camera_frame: str = "camera_color_optical_frame") -> None:
        from mcap_ros2.writer import Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.intrinsics = intrinsics
        self.depth_scale = float(depth_scale)
        self.camera_frame = camera_frame
        self._fh = open(self.path, "wb")
        self._w = Writer(self._fh)
        self._ts = get_typestore(Stores.ROS2_HUMBLE)
        self._schemas: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}

    def _write(self, topic: str, msgtype: str, msg: dict[str, Any], stamp_ns: int) -> None:
        if msgtype not in self._schemas:
            text, _ = self._ts.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._w.register_msgdef(msgtype, text)
        self._w.write_message(topic, self._schemas[msgtype], msg, log_time=int(stamp_ns), publish_time=int(stamp_ns))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_camera_mount(self, T_base_camera: npt.NDArray[np.float64], stamp_ns: int, base: str = "base_link") -> None:
        tf = {"header": _header(stamp_ns, base), "child_frame_id": self.camera_frame, "transform": _transform(T_base_camera)}
        with self._lock:
            self._write(TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", {"transforms": [tf]}, stamp_ns)

    def write_frame(self, frame: RgbdFrame) -> None:
        K = frame.intrinsics
        h, w = frame.depth.shape
        colour = {"header": _header(frame.stamp_ns, self.camera_frame), "height": h, "width": w, "encoding": "rgb8",
                  "is_bigendian": 0, "step": 3 * w, "data": np.ascontiguousarray(frame.colour).tobytes()}
        if frame.depth.dtype == np.uint16 and frame.depth_scale == 1000.0:
            data, enc, step = frame.depth.astype("<u2").tobytes(), "16UC1", 2 * w
        else:
            data, enc, step = frame.depth_m().astype("<f4").tobytes(), "32FC1", 4 * w
        depth = {"header": _header(frame.stamp_ns, self.camera_frame), "height": h, "width": w, "encoding": enc,
                 "is_bigendian": 0, "step": step, "data": data}
        d = list(K.distortion) + [0.0] * max(0, 5 - len(K.distortion))
        info = {
            "header": _header(frame.stamp_ns, self.camera_frame), "height": K.height, "width": K.width,
            "distortion_model": "plumb_bob" if len(d) <= 5 else "rational_polynomial", "d": d,
            "k": [K.fx, 0.0, K.cx, 0.0, K.fy, K.cy, 0.0, 0.0, 1.0], "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            "p": [K.fx, 0.0, K.cx, 0.0, 0.0, K.fy, K.cy, 0.0, 0.0, 0.0, 1.0, 0.0], "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }
        with self._lock:
            self._write(INFO_TOPIC, "sensor_msgs/msg/CameraInfo", info, frame.stamp_ns)
            self._write(COLOUR_TOPIC, "sensor_msgs/msg/Image", colour, frame.stamp_ns)
            self._write(DEPTH_TOPIC, "sensor_msgs/msg/Image", depth, frame.stamp_ns)

    def write_imu(self, s: ImuSample) -> None:
        z3 = {"x": 0.0, "y": 0.0, "z": 0.0}
        vec = lambda v: dict(zip("xyz", map(float, v))) if v is not None else z3  # noqa: E731
        msg = {"header": _header(s.stamp_ns, s.frame_id), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
               "orientation_covariance": [-1.0] + [0.0] * 8, "angular_velocity": vec(s.gyro),
               "angular_velocity_covariance": [0.0] * 9, "linear_acceleration": vec(s.accel),
               "linear_acceleration_covariance": [0.0] * 9}
        with self._lock:
            self._write(IMU_TOPIC, "sensor_msgs/msg/Imu", msg, s.stamp_ns)

    def write_odometry(self, p: PoseStamped, topic: str = ODOM_TOPIC) -> None:
        twist = {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                 "covariance": [0.0] * 36}
        msg = {"header": _header(p.stamp_ns, p.frame_id), "child_frame_id": p.child_frame_id,
               "pose": {"pose": _pose(p.T_frame_child), "covariance": [float(v) for v in np.asarray(p.covariance).ravel()]},
               "twist": twist}
        with self._lock:
            self._write(topic, "nav_msgs/msg/Odometry", msg, p.stamp_ns)

    def write_pose(self, stamp_ns: int, T: npt.NDArray[np.float64], topic: str = GT_TOPIC, frame: str = "world") -> None:
        with self._lock:
            self._write(topic, "geometry_msgs/msg/PoseStamped", {"header": _header(stamp_ns, frame), "pose": _pose(T)}, stamp_ns)

    def close(self) -> None:
        with self._lock:
            self._w.finish()
            self._fh.close()
