"""ROS (1 and 2) and Foxglove messages as slam types: images, camera calibration, poses with
covariance, IMU samples, transforms, wheel ticks.

The decoded objects come from rosbags, mcap-ros2-support or protobuf; all are read by attribute
(ROS 1's ``K``/``D`` and ROS 2's ``k``/``d`` both work). Errors are ``DriverError`` naming the
topic and what was wrong.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from drivers import DriverError
from slam.types import CameraIntrinsics, ImuSample, PoseStamped, WheelTicks

RAW_IMAGE = {"sensor_msgs/msg/Image", "foxglove.RawImage"}
COMPRESSED_IMAGE = {"sensor_msgs/msg/CompressedImage", "foxglove.CompressedImage"}
IMAGE = RAW_IMAGE | COMPRESSED_IMAGE
CAMERA_INFO = {"sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration"}
ODOMETRY = {"nav_msgs/msg/Odometry", "foxglove.Odometry"}
POSE = {
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "foxglove.PoseInFrame",
}
TRAJECTORY = ODOMETRY | POSE
IMU = {"sensor_msgs/msg/Imu", "fusemap.Imu"}
TF = {"tf2_msgs/msg/TFMessage", "foxglove.FrameTransform", "foxglove.FrameTransforms"}
WHEEL = {"fusemap.WheelTicks"}

DEPTH_ENCODINGS = {"16UC1", "mono16", "32FC1", "16uc1", "32fc1"}
COLOUR_ENCODINGS = {"rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC3", "8UC1"}
DEFAULT_COVARIANCE = np.eye(6) * 1e-4


def _get(msg: Any, *names: str, default: Any = None) -> Any:
    for n in names:
        if isinstance(msg, dict):
            if n in msg:
                return msg[n]
        elif hasattr(msg, n):
            return getattr(msg, n)
    return default


def stamp_ns(msg: Any) -> int | None:
    """The message's own time stamp (ROS header or Foxglove ``timestamp``), None when it has none."""
    header = _get(msg, "header")
    t = _get(header, "stamp") if header is not None else _get(msg, "timestamp")
    if t is None:
        return None
    sec = _get(t, "sec", "seconds")
    nsec = _get(t, "nanosec", "nsec", "nanos")
    if sec is None:
        return None
    return int(sec) * 1_000_000_000 + int(nsec or 0)


def frame_id(msg: Any) -> str:
    header = _get(msg, "header")
    return str(_get(header if header is not None else msg, "frame_id", default="") or "")


def _bytes(data: Any) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    return np.asarray(data, dtype=np.uint8).tobytes()


def _raw_array(msg: Any, topic: str) -> tuple[npt.NDArray[Any], str]:
    """(H, W[, C]) array of a sensor_msgs/Image or foxglove.RawImage, and its encoding."""
    h, w = int(_get(msg, "height", default=0)), int(_get(msg, "width", default=0))
    enc = str(_get(msg, "encoding", default=""))
    data = _bytes(_get(msg, "data", default=b""))
    kinds = {
        "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "8UC3": (np.uint8, 3), "rgba8": (np.uint8, 4),
        "bgra8": (np.uint8, 4), "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "16UC1": (np.uint16, 1),
        "mono16": (np.uint16, 1), "32FC1": (np.float32, 1),
    }
    key = enc if enc in kinds else enc.upper() if enc.upper() in kinds else None
    if key is None:
        raise DriverError(
            f"{topic}: image encoding {enc!r} is not supported; colour must be rgb8, bgr8, rgba8, bgra8 or mono8 "
            "and depth 16UC1 (mm) or 32FC1 (m)"
        )
    dtype, ch = kinds[key]
    item = np.dtype(dtype).itemsize * ch
    step = int(_get(msg, "step", default=0)) or w * item
    if h <= 0 or w <= 0 or step < w * item or len(data) < step * (h - 1) + w * item:
        raise DriverError(
            f"{topic}: a {w}x{h} {enc} image needs {step * h} bytes (step {step}) but the message has {len(data)}"
        )
    buf = np.frombuffer(data[: step * h].ljust(step * h, b"\0"), dtype=np.uint8).reshape(h, step)[:, : w * item]
    arr = np.ascontiguousarray(buf).view(dtype).reshape(h, w, ch) if ch > 1 else np.ascontiguousarray(buf).view(dtype).reshape(h, w)
    if int(_get(msg, "is_bigendian", default=0) or 0) and np.dtype(dtype).itemsize > 1:
        arr = arr.byteswap()
    return arr, key


def decode_colour(msg: Any, msgtype: str, topic: str) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB."""
    if msgtype in COMPRESSED_IMAGE:
        buf = np.frombuffer(_bytes(_get(msg, "data", default=b"")), dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if img is None:
            raise DriverError(f"{topic}: compressed image (format {_get(msg, 'format')!r}) cannot be decoded")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    arr, enc = _raw_array(msg, topic)
    if enc in ("16UC1", "mono16", "32FC1"):
        raise DriverError(f"{topic}: a {enc} image is depth, not colour; choose a colour topic with --colour-topic")
    if enc in ("mono8", "8UC1"):
        return np.repeat(arr[:, :, None], 3, axis=2)
    if enc in ("bgr8", "8UC3"):
        return np.ascontiguousarray(arr[:, :, ::-1])
    if enc == "rgba8":
        return np.ascontiguousarray(arr[:, :, :3])
    if enc == "bgra8":
        return np.ascontiguousarray(arr[:, :, 2::-1])
    return arr


def decode_depth(msg: Any, msgtype: str, topic: str) -> npt.NDArray[np.uint16] | npt.NDArray[np.float32]:
    """(H, W) uint16 raw units or float32 metres (NaN/inf read as 0, no reading)."""
    if msgtype in COMPRESSED_IMAGE:
        fmt = str(_get(msg, "format", default=""))
        data = _bytes(_get(msg, "data", default=b""))
        quant: tuple[float, float] | None = None
        if "compressedDepth" in fmt:
            if len(data) < 12:
                raise DriverError(f"{topic}: compressedDepth message shorter than its 12-byte header")
            _, qa, qb = struct.unpack_from("<iff", data, 0)
            data = data[12:]
            if fmt.strip().startswith("32FC1"):
                quant = (qa, qb)
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if data else None
        if img is None or img.ndim != 2 or img.dtype != np.uint16:
            raise DriverError(f"{topic}: compressed depth (format {fmt!r}) is not a 16-bit single-channel PNG")
        if quant is not None:  # image_transport's inverse-depth quantisation of 32FC1
            v = img.astype(np.float32)
            with np.errstate(divide="ignore"):
                d = np.where(v > 0, quant[0] / (v - quant[1]), 0.0).astype(np.float32)
            return np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
        return img
    arr, enc = _raw_array(msg, topic)
    if enc in ("16UC1", "mono16"):
        return arr
    if enc == "32FC1":
        return np.where(np.isfinite(arr) & (arr > 0), arr, 0).astype(np.float32)
    raise DriverError(f"{topic}: a {enc} image is not depth; depth must be 16UC1 (mm) or 32FC1 (m)")


def camera_info(msg: Any, topic: str) -> CameraIntrinsics:
    """Intrinsics of a sensor_msgs/CameraInfo or foxglove.CameraCalibration (plumb_bob /
    rational_polynomial distortion in OpenCV order)."""
    K = _get(msg, "k", "K")
    D = _get(msg, "d", "D")
    D = () if D is None else D
    w, h = int(_get(msg, "width", default=0)), int(_get(msg, "height", default=0))
    if K is None or len(K) != 9:
        raise DriverError(f"{topic}: camera info has no 3x3 K matrix")
    try:
        return CameraIntrinsics(w, h, float(K[0]), float(K[4]), float(K[2]), float(K[5]), tuple(float(d) for d in D))
    except ValueError as e:
        raise DriverError(f"{topic}: camera info is not a valid camera: {e}") from None


def _transform(t: Any, q: Any) -> npt.NDArray[np.float64]:
    xyzw = np.array([float(_get(q, "x")), float(_get(q, "y")), float(_get(q, "z")), float(_get(q, "w"))])
    if not np.all(np.isfinite(xyzw)) or np.linalg.norm(xyzw) < 1e-9:
        raise ValueError(f"quaternion {xyzw.tolist()} is not a rotation")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(xyzw / np.linalg.norm(xyzw)).as_matrix()
    T[:3, 3] = [float(_get(t, "x")), float(_get(t, "y")), float(_get(t, "z"))]
    if not np.all(np.isfinite(T)):
        raise ValueError("position is not finite")
    return T


def _covariance(c: Any) -> npt.NDArray[np.float64] | None:
    if c is None or len(c) != 36:
        return None
    C = np.asarray(c, dtype=np.float64).reshape(6, 6)
    if not np.all(np.isfinite(C)) or not C.any():
        return None
    C = (C + C.T) / 2
    if np.linalg.eigvalsh(C).min() < -1e-12:
        return None  # "unknown" (ROS drivers write -1) or not a covariance
    return C


def pose_of(msg: Any, msgtype: str, topic: str) -> PoseStamped:
    """A pose message as ``PoseStamped`` (Odometry's covariance kept; ROS and ours share the order
    x, y, z, rx, ry, rz)."""
    stamp = stamp_ns(msg)
    if stamp is None:
        raise DriverError(f"{topic}: {msgtype} message has no time stamp")
    cov = None
    child = "base_link"
    try:
        if msgtype in ("nav_msgs/msg/Odometry",):
            pwc = _get(msg, "pose")
            p = _get(pwc, "pose")
            T = _transform(_get(p, "position"), _get(p, "orientation"))
            cov = _covariance(_get(pwc, "covariance"))
            child = str(_get(msg, "child_frame_id", default="") or child)
        elif msgtype == "foxglove.Odometry":
            p = _get(msg, "pose")
            T = _transform(_get(p, "position"), _get(p, "orientation"))
            cov = _covariance(list(_get(msg, "pose_covariance", default=[])))
            child = str(_get(msg, "body_frame_id", default="") or child)
        elif msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
            pwc = _get(msg, "pose")
            p = _get(pwc, "pose")
            T = _transform(_get(p, "position"), _get(p, "orientation"))
            cov = _covariance(_get(pwc, "covariance"))
        elif msgtype == "geometry_msgs/msg/TransformStamped":
            tr = _get(msg, "transform")
            T = _transform(_get(tr, "translation"), _get(tr, "rotation"))
            child = str(_get(msg, "child_frame_id", default="") or child)
        elif msgtype in ("geometry_msgs/msg/PoseStamped", "foxglove.PoseInFrame"):
            p = _get(msg, "pose")
            T = _transform(_get(p, "position"), _get(p, "orientation"))
        else:
            raise DriverError(f"{topic}: {msgtype} is not a pose; use PoseStamped, PoseWithCovarianceStamped or Odometry")
    except (ValueError, TypeError) as e:
        raise DriverError(f"{topic}: {msgtype} at {stamp} ns has an invalid pose: {e}") from None
    return PoseStamped(stamp, T, cov if cov is not None else DEFAULT_COVARIANCE, frame_id(msg) or "map", child)


def imu_of(msg: Any, topic: str) -> ImuSample:
    stamp = stamp_ns(msg)
    if stamp is None:
        raise DriverError(f"{topic}: IMU message has no time stamp")
    w, a = _get(msg, "angular_velocity"), _get(msg, "linear_acceleration")
    vec = lambda v: None if v is None else np.array([float(_get(v, "x")), float(_get(v, "y")), float(_get(v, "z"))])  # noqa: E731
    try:
        return ImuSample(stamp, gyro=vec(w), accel=vec(a), frame_id=frame_id(msg) or "imu")
    except ValueError as e:
        raise DriverError(f"{topic}: IMU message at {stamp} ns: {e}") from None


def transforms_of(msg: Any, msgtype: str) -> Iterator[tuple[int, str, str, npt.NDArray[np.float64]]]:
    """(stamp_ns, parent, child, T_parent_child) of a tf message or Foxglove FrameTransform(s)."""
    if msgtype == "tf2_msgs/msg/TFMessage":
        for t in _get(msg, "transforms", default=[]) or []:
            tr = _get(t, "transform")
            try:
                T = _transform(_get(tr, "translation"), _get(tr, "rotation"))
            except (ValueError, TypeError):
                continue
            yield int(stamp_ns(t) or 0), frame_id(t).lstrip("/"), str(_get(t, "child_frame_id")).lstrip("/"), T
        return
    items = _get(msg, "transforms", default=None) if msgtype == "foxglove.FrameTransforms" else [msg]
    for t in items or []:
        try:
            T = _transform(_get(t, "translation"), _get(t, "rotation"))
        except (ValueError, TypeError):
            continue
        yield int(stamp_ns(t) or 0), str(_get(t, "parent_frame_id")), str(_get(t, "child_frame_id")), T


def wheel_ticks_of(msg: Any, topic: str) -> WheelTicks:
    """fusemap's JSON wheel message: {timestamp: {sec, nsec}, left, right, seq, device_time_us}."""
    stamp = stamp_ns(msg)
    try:
        return WheelTicks(int(stamp or 0), int(msg["left"]), int(msg["right"]), int(msg.get("seq", -1)),
                          int(msg.get("device_time_us", -1)))
    except (KeyError, TypeError, ValueError) as e:
        raise DriverError(f"{topic}: wheel message lacks {e}") from None
