"""Bags the tests write from a real TUM folder: ROS 2 MCAP (mcap-ros2-support), ROS 2 sqlite3 and
ROS 1 (rosbags), all holding the same messages: colour (rgb8), depth (16UC1 mm), CameraInfo,
nav_msgs/Odometry with covariance (the ground truth), sensor_msgs/Imu, tf_static (base_link ->
camera -> imu) and a PoseStamped topic."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

CAMERA = "camera_rgb_optical_frame"
IMU_FRAME = "imu_link"
# the camera looks forward from 0.3 m up the base (optical z = base x)
T_BASE_CAMERA = np.array([[0, 0, 1, 0.1], [-1, 0, 0, 0.0], [0, -1, 0, 0.3], [0, 0, 0, 1.0]])
R_CAMERA_IMU = Rotation.from_euler("z", 90, degrees=True).as_matrix()


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _pose(T: np.ndarray) -> dict[str, Any]:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"position": dict(zip("xyz", map(float, T[:3, 3]))), "orientation": {"x": x, "y": y, "z": z, "w": w}}


def _tf(parent: str, child: str, T: np.ndarray, ns: int) -> dict[str, Any]:
    p = _pose(T)
    return {"header": {"stamp": _time(ns), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": p["position"], "rotation": p["orientation"]}}


@dataclass
class BagContent:
    """(topic, msgtype, log_time_ns, message dict) in time order."""

    messages: list[tuple[str, str, int, dict[str, Any]]] = field(default_factory=list)


def content_from_tum(source: Any, odom_noise_m: float = 0.0, seed: int = 0, depth_encoding: str = "16UC1") -> BagContent:
    rng = np.random.default_rng(seed)
    gt = source.groundtruth()
    out = BagContent()
    frames = list(source)
    t0 = frames[0].stamp_ns
    out.messages.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 1, {"transforms": [
        _tf("base_link", CAMERA, T_BASE_CAMERA, t0),
        _tf(CAMERA, IMU_FRAME, np.block([[R_CAMERA_IMU, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]), t0),
    ]}))
    K = source.intrinsics
    for f in frames:
        h, w = f.depth.shape
        hdr = {"stamp": _time(f.stamp_ns), "frame_id": CAMERA}
        depth_mm = np.round(f.depth_m() * 1000).astype(np.uint16)
        out.messages.append(("/camera/rgb/camera_info", "sensor_msgs/msg/CameraInfo", f.stamp_ns, {
            "header": hdr, "height": h, "width": w, "distortion_model": "plumb_bob", "d": list(K.distortion),
            "k": [K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1], "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
            "p": [K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1, 0], "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))
        out.messages.append(("/camera/rgb/image_color", "sensor_msgs/msg/Image", f.stamp_ns, {
            "header": hdr, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0, "step": 3 * w,
            "data": np.ascontiguousarray(f.colour).tobytes()}))
        if depth_encoding == "32FC1":
            depth = {"encoding": "32FC1", "step": 4 * w, "data": (depth_mm.astype(np.float32) / 1000).astype("<f4").tobytes()}
        else:
            depth = {"encoding": "16UC1", "step": 2 * w, "data": depth_mm.astype("<u2").tobytes()}
        out.messages.append(("/camera/depth_registered/image_raw", "sensor_msgs/msg/Image", f.stamp_ns + 1_000_000, {
            "header": {"stamp": _time(f.stamp_ns + 1_000_000), "frame_id": CAMERA}, "height": h, "width": w,
            "is_bigendian": 0, **depth}))
    # odometry and an IMU at 30 Hz over the frames' span, from the ground truth
    span = np.arange(frames[0].stamp_ns, frames[-1].stamp_ns, 33_333_333)
    T_gt = gt.interpolate(span) if hasattr(gt, "interpolate") else None
    for k, ns in enumerate(span):
        j = int(np.argmin(np.abs(gt.stamps_ns - ns)))
        T = np.array(T_gt[k] if T_gt is not None else gt.poses[j])
        ns = int(gt.stamps_ns[j]) if T_gt is None else int(ns)
        T_noisy = T.copy()
        T_noisy[:3, 3] += rng.normal(0, odom_noise_m, 3) if odom_noise_m else 0
        cov = np.diag([1e-4, 2e-4, 3e-4, 1e-5, 2e-5, 3e-5]).ravel().tolist()
        twist = {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                 "covariance": [0.0] * 36}
        out.messages.append(("/odom", "nav_msgs/msg/Odometry", ns, {
            "header": {"stamp": _time(ns), "frame_id": "odom"}, "child_frame_id": CAMERA,
            "pose": {"pose": _pose(T_noisy), "covariance": cov}, "twist": twist}))
        out.messages.append(("/groundtruth/pose", "geometry_msgs/msg/PoseStamped", ns, {
            "header": {"stamp": _time(ns), "frame_id": "world"}, "pose": _pose(T)}))
        g_cam = T[:3, :3].T @ np.array([0, 0, 9.81])
        acc = R_CAMERA_IMU.T @ g_cam
        out.messages.append(("/imu/data", "sensor_msgs/msg/Imu", ns, {
            "header": {"stamp": _time(ns), "frame_id": IMU_FRAME},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}, "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": {"x": 0.01, "y": -0.02, "z": 0.03}, "angular_velocity_covariance": [0.0] * 9,
            "linear_acceleration": dict(zip("xyz", map(float, acc))), "linear_acceleration_covariance": [0.0] * 9}))
        out.messages.append(("/tf", "tf2_msgs/msg/TFMessage", ns, {"transforms": [_tf("world", CAMERA, T, ns)]}))
    out.messages.sort(key=lambda m: m[2])
    return out


def _ros2_store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _cdr_encoder(store: Any, msgtype: str) -> Any:
    from mcap_ros2._dynamic import serialize_dynamic

    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return serialize_dynamic(msgtype, text)[msgtype]


def write_mcap(content: BagContent, path: Path) -> Path:
    """A ROS 2 MCAP file through mcap-ros2-support."""
    from mcap_ros2.writer import Writer

    store = _ros2_store()
    with open(path, "wb") as fh:
        w = Writer(fh)
        schemas: dict[str, Any] = {}
        for topic, mt, ns, msg in content.messages:
            if mt not in schemas:
                schemas[mt] = w.register_msgdef(mt, store.generate_msgdef(mt, ros_version=2)[0])
            w.write_message(topic, schemas[mt], msg, log_time=ns, publish_time=ns)
        w.finish()
    return path


def write_sqlite3(content: BagContent, folder: Path) -> Path:
    """A ROS 2 bag folder (sqlite3 storage) through rosbags, CDR from mcap-ros2-support's encoder."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _ros2_store()
    enc: dict[str, Any] = {}
    with Writer(folder, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns: dict[str, Any] = {}
        for topic, mt, ns, msg in content.messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=store)
                enc.setdefault(mt, _cdr_encoder(store, mt))
            w.write(conns[topic], ns, enc[mt](msg))
    return folder


def _ros1_message(mt: str, msg: Any) -> Any:
    """A ROS 2 message dict in ROS 1's layout (header.seq; CameraInfo's D, K, R, P)."""
    if isinstance(msg, dict):
        out = {k: _ros1_message(mt, v) for k, v in msg.items()}
        if "stamp" in out and "frame_id" in out:
            out = {"seq": 0, **out}
        if mt == "sensor_msgs/msg/CameraInfo":
            for k in ("d", "k", "r", "p"):
                if k in out:
                    out[k.upper()] = out.pop(k)
        return out
    if isinstance(msg, list):
        return [_ros1_message(mt, v) for v in msg]
    return msg


def _build(store: Any, mt: str, d: Any) -> Any:
    """A rosbags message object of type ``mt`` from a dict."""
    from rosbags.typesys.store import Nodetype

    def value(kind: Any, detail: Any, v: Any) -> Any:
        if kind == Nodetype.NAME:
            return _build(store, detail, v)
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (sub_kind, sub_detail), _ = detail
            if sub_kind == Nodetype.BASE and sub_detail[0] != "string":
                if isinstance(v, (bytes, bytearray)):
                    return np.frombuffer(v, dtype=np.uint8).copy()
                return np.asarray(v, dtype=np.dtype(sub_detail[0].replace("float", "float").replace("char", "uint8")))
            return [value(sub_kind, sub_detail, x) for x in v]
        return v

    _, fields = store.fielddefs[mt]
    return store.types[mt](**{name: value(kind, detail, d[name]) for name, (kind, detail) in fields})


def write_ros1(content: BagContent, path: Path) -> Path:
    """A ROS 1 bag through rosbags (Noetic's types)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    with Writer(path) as w:
        conns: dict[str, Any] = {}
        for topic, mt, ns, msg in content.messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=store)
            w.write(conns[topic], ns, store.serialize_ros1(_build(store, mt, _ros1_message(mt, msg)), mt))
    return path
