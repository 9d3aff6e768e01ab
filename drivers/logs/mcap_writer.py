"""The MCAP recorder: what a live session receives and what it computes, in Foxglove's schemas.

Topics (Foxglove opens the file as it is):

| topic | schema | what |
|---|---|---|
| ``/camera/color/compressed`` | ``foxglove.CompressedImage`` (JPEG, or PNG when lossless) | colour |
| ``/camera/depth`` | ``foxglove.RawImage`` ``16UC1`` (or ``32FC1`` metres), lossless | depth, registered to colour |
| ``/camera/calibration`` | ``foxglove.CameraCalibration`` | intrinsics and distortion, with every frame |
| ``/wheel/ticks`` | JSON ``fusemap.WheelTicks`` | cumulative counts |
| ``/imu`` | JSON ``fusemap.Imu`` (``sensor_msgs/Imu``'s field names) | gyro and accelerometer |
| ``/pose/external`` (or the caller's topic) | ``foxglove.Odometry`` | external poses with covariance |
| ``/fusemap/pose/{fused,visual,wheel}`` | ``foxglove.PoseInFrame`` | the computed camera poses |
| ``/fusemap/tracking`` | JSON ``fusemap.TrackingState`` | tracking state per output |
| ``/tf`` | ``foxglove.FrameTransform`` | ``world`` -> ``camera`` (the fused pose) |

Chunks are zstd-compressed (1 MiB by default) and written whole: a recorder killed mid-write
leaves a file readable up to its last complete chunk (``fusemap log info``; ``fusemap log recover``
rewrites it with a summary). The metadata record ``fusemap`` holds the depth scale and the rig.

All ``write_*`` methods may be called from several threads (one lock).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np
import numpy.typing as npt
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from scipy.spatial.transform import Rotation

from slam.types import CameraIntrinsics, ImuSample, PoseStamped, RgbdFrame, WheelTicks

COLOUR_TOPIC = "/camera/color/compressed"
DEPTH_TOPIC = "/camera/depth"
CALIBRATION_TOPIC = "/camera/calibration"
WHEEL_TOPIC = "/wheel/ticks"
IMU_TOPIC = "/imu"
POSE_TOPIC = "/pose/external"
GROUND_TRUTH_TOPIC = "/groundtruth"
OUTPUT_TOPIC = "/fusemap/pose/{kind}"
TRACKING_TOPIC = "/fusemap/tracking"
TF_TOPIC = "/tf"
OUTPUT_KINDS = ("fused", "visual", "wheel")

_JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "fusemap.WheelTicks": {
        "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "left": {"type": "integer"}, "right": {"type": "integer"}, "seq": {"type": "integer"},
            "device_time_us": {"type": "integer"},
        },
    },
    "fusemap.Imu": {
        "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "frame_id": {"type": "string"},
            "angular_velocity": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "linear_acceleration": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
        },
    },
    "fusemap.TrackingState": {
        "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "kind": {"type": "string"}, "state": {"type": "string"},
        },
    },
}


def _ts(stamp_ns: int) -> Timestamp:
    return Timestamp(seconds=int(stamp_ns) // 1_000_000_000, nanos=int(stamp_ns) % 1_000_000_000)


def _json_ts(stamp_ns: int) -> dict[str, int]:
    return {"sec": int(stamp_ns) // 1_000_000_000, "nsec": int(stamp_ns) % 1_000_000_000}


def _pose(msg_pose: Any, T: npt.NDArray[np.float64]) -> None:
    x, y, z, w = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    msg_pose.position.x, msg_pose.position.y, msg_pose.position.z = (float(v) for v in np.asarray(T)[:3, 3])
    msg_pose.orientation.x, msg_pose.orientation.y, msg_pose.orientation.z, msg_pose.orientation.w = (
        float(x), float(y), float(z), float(w))


class McapRecorder:
    """Records a session to ``path``. ``intrinsics``/``depth_scale``: the camera's; ``rig_yaml``: the
    text of the rig's ``calibration.yaml`` (wheel section and mounts) so a replay builds the same
    run; ``colour_format``: ``jpeg`` (live sessions) or ``png`` (lossless, for conversions)."""

    def __init__(
        self,
        path: str | Path,
        intrinsics: CameraIntrinsics,
        depth_scale: float = 1000.0,
        rig_yaml: str | None = None,
        colour_format: str = "jpeg",
        jpeg_quality: int = 90,
        chunk_size: int = 1024 * 1024,
        compression: CompressionType = CompressionType.ZSTD,
        metadata: dict[str, str] | None = None,
    ) -> None:
        if colour_format not in ("jpeg", "png"):
            raise ValueError(f"colour_format must be jpeg or png, got {colour_format!r}")
        self.path = Path(path)
        self.intrinsics = intrinsics
        self.depth_scale = float(depth_scale)
        self.colour_format = colour_format
        self.jpeg_quality = int(jpeg_quality)
        self._lock = threading.Lock()
        self._fh: BinaryIO = open(self.path, "wb")
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=compression, enable_crcs=True)
        self._w.start(profile="", library="fusemap")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False
        meta = {"depth_scale": repr(self.depth_scale), "camera": json.dumps(intrinsics.__dict__, default=list)}
        if rig_yaml:
            meta["rig"] = rig_yaml
        meta.update(metadata or {})
        self._w.add_metadata("fusemap", meta)
        self._fh.flush()

    # -- channels -------------------------------------------------------------------------------
    def _proto_channel(self, topic: str, cls: Any) -> int:
        if topic not in self._channels:
            name = cls.DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = register_schema(self._w, cls)
            self._channels[topic] = self._w.register_channel(topic, "protobuf", self._schemas[name])
        return self._channels[topic]

    def _json_channel(self, topic: str, schema: str) -> int:
        if topic not in self._channels:
            if schema not in self._schemas:
                self._schemas[schema] = self._w.register_schema(
                    schema, "jsonschema", json.dumps(_JSON_SCHEMAS[schema]).encode())
            self._channels[topic] = self._w.register_channel(topic, "json", self._schemas[schema])
        return self._channels[topic]

    def _add(self, channel: int, topic: str, stamp_ns: int, data: bytes) -> None:
        if self._closed:
            raise ValueError(f"the recording {self.path} is closed")
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._w.add_message(channel, log_time=int(stamp_ns), data=data, publish_time=int(stamp_ns), sequence=seq)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # -- inputs ---------------------------------------------------------------------------------
    def write_frame(self, frame: RgbdFrame) -> None:
        """Colour (JPEG or PNG), depth (lossless RawImage) and the calibration, at the frame's stamp."""
        from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        bgr = cv2.cvtColor(np.asarray(frame.colour), cv2.COLOR_RGB2BGR)
        if self.colour_format == "jpeg":
            ok, enc = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        else:
            ok, enc = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise ValueError("the colour image could not be encoded")
        colour = CompressedImage(timestamp=_ts(frame.stamp_ns), frame_id="camera", data=enc.tobytes(), format=self.colour_format)
        d = np.ascontiguousarray(frame.depth)
        if d.dtype == np.float32:
            depth_m = d / np.float32(frame.depth_scale) if frame.depth_scale != 1.0 else d
            depth = RawImage(timestamp=_ts(frame.stamp_ns), frame_id="camera", width=d.shape[1], height=d.shape[0],
                             encoding="32FC1", step=4 * d.shape[1], data=np.ascontiguousarray(depth_m, "<f4").tobytes())
        else:
            depth = RawImage(timestamp=_ts(frame.stamp_ns), frame_id="camera", width=d.shape[1], height=d.shape[0],
                             encoding="16UC1", step=2 * d.shape[1], data=d.astype("<u2").tobytes())
        K = frame.intrinsics
        dist = list(K.distortion) + [0.0] * max(0, 5 - len(K.distortion))
        calib = CameraCalibration(
            timestamp=_ts(frame.stamp_ns), frame_id="camera", width=K.width, height=K.height,
            distortion_model="plumb_bob" if len(dist) <= 5 else "rational_polynomial", D=dist,
            K=[K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1], R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
            P=[K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1, 0],
        )
        with self._lock:
            self._add(self._proto_channel(CALIBRATION_TOPIC, CameraCalibration), CALIBRATION_TOPIC, frame.stamp_ns,
                      calib.SerializeToString())
            self._add(self._proto_channel(COLOUR_TOPIC, CompressedImage), COLOUR_TOPIC, frame.stamp_ns, colour.SerializeToString())
            self._add(self._proto_channel(DEPTH_TOPIC, RawImage), DEPTH_TOPIC, frame.stamp_ns, depth.SerializeToString())
            self._fh.flush()

    def write_wheel_ticks(self, ticks: WheelTicks) -> None:
        msg = {"timestamp": _json_ts(ticks.stamp_ns), "left": int(ticks.left), "right": int(ticks.right),
               "seq": int(ticks.seq), "device_time_us": int(ticks.device_time_us)}
        with self._lock:
            self._add(self._json_channel(WHEEL_TOPIC, "fusemap.WheelTicks"), WHEEL_TOPIC, ticks.stamp_ns, json.dumps(msg).encode())
            self._fh.flush()

    def write_imu(self, sample: ImuSample) -> None:
        msg: dict[str, Any] = {"timestamp": _json_ts(sample.stamp_ns), "frame_id": sample.frame_id}
        if sample.gyro is not None:
            msg["angular_velocity"] = dict(zip("xyz", map(float, sample.gyro)))
        if sample.accel is not None:
            msg["linear_acceleration"] = dict(zip("xyz", map(float, sample.accel)))
        with self._lock:
            self._add(self._json_channel(IMU_TOPIC, "fusemap.Imu"), IMU_TOPIC, sample.stamp_ns, json.dumps(msg).encode())
            self._fh.flush()

    def write_pose(self, pose: PoseStamped, topic: str = POSE_TOPIC) -> None:
        """An external pose (``foxglove.Odometry`` keeps its covariance)."""
        from foxglove_schemas_protobuf.Odometry_pb2 import Odometry

        msg = Odometry(timestamp=_ts(pose.stamp_ns), frame_id=pose.frame_id, body_frame_id=pose.child_frame_id,
                       pose_covariance=[float(v) for v in np.asarray(pose.covariance).ravel()])
        _pose(msg.pose, pose.T_frame_child)
        with self._lock:
            self._add(self._proto_channel(topic, Odometry), topic, pose.stamp_ns, msg.SerializeToString())
            self._fh.flush()

    # -- outputs --------------------------------------------------------------------------------
    def write_output(
        self, stamp_ns: int, T_world_camera: npt.NDArray[np.float64], tracking_state: str = "ok", kind: str = "fused"
    ) -> None:
        """A computed camera pose (``/fusemap/pose/<kind>``), its tracking state, and for the fused
        pose the ``world`` -> ``camera`` transform Foxglove's 3D panel follows."""
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

        if kind not in OUTPUT_KINDS:
            raise ValueError(f"output kind must be one of {', '.join(OUTPUT_KINDS)}, got {kind!r}")
        pose = PoseInFrame(timestamp=_ts(stamp_ns), frame_id="world")
        _pose(pose.pose, T_world_camera)
        state = {"timestamp": _json_ts(stamp_ns), "kind": kind, "state": str(tracking_state)}
        topic = OUTPUT_TOPIC.format(kind=kind)
        with self._lock:
            self._add(self._proto_channel(topic, PoseInFrame), topic, stamp_ns, pose.SerializeToString())
            self._add(self._json_channel(TRACKING_TOPIC, "fusemap.TrackingState"), TRACKING_TOPIC, stamp_ns,
                      json.dumps(state).encode())
            if kind == "fused":
                tf = FrameTransform(timestamp=_ts(stamp_ns), parent_frame_id="world", child_frame_id="camera")
                tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in np.asarray(T_world_camera)[:3, 3])
                x, y, z, w = Rotation.from_matrix(np.asarray(T_world_camera)[:3, :3]).as_quat()
                tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = float(x), float(y), float(z), float(w)
                self._add(self._proto_channel(TF_TOPIC, FrameTransform), TF_TOPIC, stamp_ns, tf.SerializeToString())
            self._fh.flush()

    def write_groundtruth(self, stamp_ns: int, T_world_camera: npt.NDArray[np.float64]) -> None:
        """A reference pose (a dataset's ground truth), kept for evaluation after a replay."""
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

        pose = PoseInFrame(timestamp=_ts(stamp_ns), frame_id="world")
        _pose(pose.pose, T_world_camera)
        with self._lock:
            self._add(self._proto_channel(GROUND_TRUTH_TOPIC, PoseInFrame), GROUND_TRUTH_TOPIC, stamp_ns, pose.SerializeToString())

    def flush(self) -> None:
        """Close the chunk in progress so everything so far survives a crash (costs compression)."""
        with self._lock:
            if not self._closed:
                self._w.flush()

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file; safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._w.finish()
            self._fh.close()

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
