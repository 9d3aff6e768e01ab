"""Azure Kinect: recordings (``.mkv`` from k4arecorder) read without Microsoft's SDK, and the live
camera through Open3D where the SDK is installed.

A recording holds the tracks ``COLOR`` (MJPEG), ``DEPTH`` (16-bit millimetres), ``IR`` and ``IMU``
and the attachment ``calibration.json`` (the device's factory calibration). PyAV demuxes it; the
depth is registered to the colour camera with that calibration: each depth pixel is back-projected
through the depth camera's Brown-Conrady model, moved by the depth-to-colour extrinsics and
projected through the colour camera's model (OpenCV's rational model with the same coefficients),
nearest surface kept.

Calibration (``CalibrationInformation.Cameras``): intrinsics of the full sensors (depth 1024x1024,
colour 4096x3072) normalised by the sensor's width and height, in the SDK's order cx, cy, fx, fy,
k1..k6, codx, cody, p2, p1. A recording mode's intrinsics are a crop and a scale of those (NFOV
unbinned depth: the 640x576 centre crop; 16:9 colour: rows 384..2688 of the 4:3 sensor, scaled to
the mode's width), then shifted by half a pixel from the SDK's pixel-corner origin to OpenCV's
pixel-centre origin. The colour camera's ``Rt`` maps depth-camera coordinates into the colour
camera's (metres) with its rotation transposed (the convention that puts depth edges on colour
edges); the accelerometer's rotation maps depth-camera axes into its own.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from drivers import DriverError
from slam.rig import Rig
from slam.trajectory_io import Trajectory
from slam.types import CameraIntrinsics, ImuSample, RgbdFrame, WheelTicks

# depth modes: (width, height, binning) -> crop offsets of the 1024x1024 sensor after binning
DEPTH_MODES = {
    "NFOV_UNBINNED": (640, 576, 1), "NFOV_2X2BINNED": (320, 288, 2),
    "WFOV_UNBINNED": (1024, 1024, 1), "WFOV_2X2BINNED": (512, 512, 2), "PASSIVE_IR": (1024, 1024, 1),
}
COLOUR_HEIGHTS = {"720P": 720, "1080P": 1080, "1440P": 1440, "1536P": 1536, "2160P": 2160, "3072P": 3072}


@dataclass(frozen=True)
class K4aCamera:
    """One camera of the factory calibration in a recording mode: pinhole + OpenCV rational
    distortion (k1, k2, p1, p2, k3, k4, k5, k6), and R, t mapping depth-camera points into it."""

    intrinsics: CameraIntrinsics
    R: npt.NDArray[np.float64]
    t: npt.NDArray[np.float64]  # metres

    @property
    def K(self) -> npt.NDArray[np.float64]:
        return self.intrinsics.matrix

    @property
    def dist(self) -> npt.NDArray[np.float64]:
        return np.array(self.intrinsics.distortion, dtype=np.float64)


def _mode_camera(cam: dict[str, Any], width: int, height: int) -> K4aCamera:
    p = cam["Intrinsics"]["ModelParameters"]
    sw, sh = float(cam["SensorWidth"]), float(cam["SensorHeight"])
    cx, cy, fx, fy = p[0] * sw, p[1] * sh, p[2] * sw, p[3] * sh
    k1, k2, k3, k4, k5, k6 = p[4:10]
    p2, p1 = p[12], p[13]
    # crop the sensor to the mode's aspect ratio (centred), then scale to the mode's size
    if width / height > sw / sh:  # wider mode: crop rows
        crop_w, crop_h = sw, sw * height / width
    else:
        crop_w, crop_h = sh * width / height, sh
    ox, oy = (sw - crop_w) / 2, (sh - crop_h) / 2
    s = width / crop_w
    cx, cy, fx, fy = (cx - ox) * s - 0.5, (cy - oy) * s - 0.5, fx * s, fy * s
    K = CameraIntrinsics(width, height, fx, fy, cx, cy, (k1, k2, p1, p2, k3, k4, k5, k6))
    R = np.asarray(cam["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3)
    t = np.asarray(cam["Rt"]["Translation"], dtype=np.float64)
    return K4aCamera(K, R, t)


def _depth_mode_camera(cam: dict[str, Any], mode: str) -> K4aCamera:
    w, h, binning = DEPTH_MODES.get(mode, (0, 0, 0))
    if not w:
        raise DriverError(f"Azure Kinect depth mode {mode!r} is not known; expected one of {', '.join(DEPTH_MODES)}")
    p = cam["Intrinsics"]["ModelParameters"]
    sw, sh = float(cam["SensorWidth"]), float(cam["SensorHeight"])
    cx, cy, fx, fy = p[0] * sw, p[1] * sh, p[2] * sw, p[3] * sh
    ox, oy = (sw / binning - w) / 2 * binning, (sh / binning - h) / 2 * binning
    s = 1.0 / binning
    cx, cy, fx, fy = (cx - ox) * s - 0.5, (cy - oy) * s - 0.5, fx * s, fy * s
    K = CameraIntrinsics(w, h, fx, fy, cx, cy, (p[4], p[5], p[13], p[12], p[6], p[7], p[8], p[9]))
    return K4aCamera(K, np.asarray(cam["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3),
                     np.asarray(cam["Rt"]["Translation"], dtype=np.float64))


@dataclass(frozen=True)
class K4aCalibration:
    depth: K4aCamera
    colour: K4aCamera
    R_depth_accel: npt.NDArray[np.float64] | None = None

    @classmethod
    def from_json(cls, text: str | bytes, depth_mode: str, colour_size: tuple[int, int]) -> "K4aCalibration":
        try:
            info = json.loads(text)["CalibrationInformation"]
            cams = {c["Purpose"]: c for c in info["Cameras"]}
            depth = _depth_mode_camera(cams["CALIBRATION_CameraPurposeDepth"], depth_mode)
            colour = _mode_camera(cams["CALIBRATION_CameraPurposePhotoVideo"], *colour_size)
            # the colour camera's Rotation as stored, transposed, maps depth-camera points into it
            # (with the stored Translation): depth edges then land on colour edges, 3 px median on the
            # recording in the shared data against 57 px as stored
            colour = K4aCamera(colour.intrinsics, colour.R.T.copy(), colour.t)
        except (KeyError, ValueError, TypeError, IndexError) as e:
            raise DriverError(f"calibration.json is not an Azure Kinect calibration ({type(e).__name__}: {e})") from None
        R_accel = None
        for s in info.get("InertialSensors", []):
            if s.get("SensorType") == "CALIBRATION_InertialSensorType_Accelerometer":
                R_accel = np.asarray(s["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3).T  # accel -> depth
        return cls(depth, colour, R_accel)

    @property
    def R_colour_imu(self) -> npt.NDArray[np.float64] | None:
        """The accelerometer's axes in the colour camera's frame."""
        return None if self.R_depth_accel is None else self.colour.R @ self.R_depth_accel


def project_depth_to_colour(
    u: npt.NDArray[np.int64], v: npt.NDArray[np.int64], z_m: npt.NDArray[np.float64], cal: K4aCalibration
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Colour-image coordinates (N, 2) and colour-camera depths (N,) metres of depth pixels (u, v)
    at depths ``z_m``; points behind the colour camera get NaN."""
    pts = np.stack([u, v], axis=1).astype(np.float64).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pts, cal.depth.K, cal.depth.dist, None, None, None,
                             (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6)).reshape(-1, 2)
    P = np.column_stack([xy * z_m[:, None], z_m])
    Pc = P @ cal.colour.R.T + cal.colour.t
    uv, _ = cv2.projectPoints(Pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.colour.K, cal.colour.dist)
    uv = uv.reshape(-1, 2)
    behind = Pc[:, 2] <= 0.05
    uv[behind] = np.nan
    return uv, Pc[:, 2]


def register_depth_to_colour(
    depth_mm: npt.NDArray[np.uint16], cal: K4aCalibration
) -> npt.NDArray[np.uint16]:
    """(H_c, W_c) uint16 millimetres: the depth image seen from the colour camera (0 = no reading).

    Each depth pixel is splatted onto the 2x2 colour pixels around its projection, nearest kept
    (the colour image is sampled about 1.2 times more densely than the depth image)."""
    cK = cal.colour.intrinsics
    v, u = np.nonzero(depth_mm)
    if u.size == 0:
        return np.zeros((cK.height, cK.width), np.uint16)
    uv, zc = project_depth_to_colour(u, v, depth_mm[v, u].astype(np.float64) / 1000.0, cal)
    front = np.isfinite(uv).all(axis=1)
    uv, zc = uv[front], np.round(zc[front] * 1000.0)
    out = np.full((cK.height, cK.width), np.inf)
    base = np.floor(uv - 0.5).astype(np.int64)  # the 2x2 pixel centres around the projection
    for dx in (0, 1):
        for dy in (0, 1):
            x, y = base[:, 0] + dx, base[:, 1] + dy
            ok = (x >= 0) & (x < cK.width) & (y >= 0) & (y < cK.height)
            np.minimum.at(out, (y[ok], x[ok]), zc[ok])
    out[~np.isfinite(out)] = 0
    return np.clip(out, 0, 65535).astype(np.uint16)


@dataclass
class AzureKinectMkvSource:
    """An Azure Kinect recording: colour frames with depth registered to them (millimetres)."""

    root: Path
    calibration: K4aCalibration
    intrinsics: CameraIntrinsics
    depth_scale: float = 1000.0
    name: str = "azure-kinect"
    max_frames: int = 0
    stride: int = 1
    start_offset_ns: int = 0
    problems: list[str] = field(default_factory=list)
    _count: int = 0
    _imu: list[ImuSample] = field(default_factory=list)

    @classmethod
    def open(cls, path: str | Path, intrinsics: CameraIntrinsics | None = None, max_frames: int = 0,
             stride: int = 1) -> "AzureKinectMkvSource":
        import av

        p = Path(path)
        try:
            container = av.open(str(p))
        except Exception as e:  # PyAV raises its own error types
            raise DriverError(f"{p} cannot be opened as a Matroska file: {e}") from None
        with container:
            streams = {s.metadata.get("title", ""): s for s in container.streams}
            if "COLOR" not in streams or "DEPTH" not in streams:
                raise DriverError(
                    f"{p}: an Azure Kinect recording needs COLOR and DEPTH tracks; it has "
                    f"{', '.join(t or '(untitled)' for t in streams) or 'none'} (record with colour and depth on)"
                )
            att = next((s for s in container.streams if s.type == "attachment"
                        and s.metadata.get("filename") == "calibration.json"), None)
            if att is None:
                raise DriverError(f"{p}: no calibration.json attachment; was it written by k4arecorder?")
            colour = streams["COLOR"]
            depth_mode = streams["DEPTH"].metadata.get("K4A_DEPTH_MODE", "NFOV_UNBINNED")
            if colour.codec_context.name != "mjpeg":
                raise DriverError(f"{p}: colour format {colour.codec_context.name} is not supported; record with MJPG colour")
            cal = K4aCalibration.from_json(bytes(att.data), depth_mode, (colour.width, colour.height))
            offset = int(container.metadata.get("K4A_START_OFFSET_NS", "0") or 0)
            count = 0
            imu: list[ImuSample] = []
            for pkt in container.demux():
                if pkt.size == 0:
                    continue
                if pkt.stream.index == colour.index:
                    count += 1
                elif pkt.stream.metadata.get("title") == "IMU":
                    imu.extend(_imu_samples(bytes(pkt)))
        src = cls(p, cal, intrinsics or cal.colour.intrinsics, max_frames=max_frames, stride=max(1, stride),
                  start_offset_ns=offset)
        n = len(range(0, count, src.stride))
        src._count = min(n, max_frames) if max_frames > 0 else n
        src._imu = imu
        return src

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[RgbdFrame]:
        import av

        K = self.intrinsics
        with av.open(str(self.root)) as container:
            by_title = {s.metadata.get("title", ""): s.index for s in container.streams}
            ci, di = by_title["COLOR"], by_title["DEPTH"]
            colour: dict[int, npt.NDArray[np.uint8]] = {}
            depth: dict[int, npt.NDArray[np.uint16]] = {}
            k = emitted = 0
            for pkt in container.demux():
                if pkt.size == 0 or pkt.stream.index not in (ci, di) or pkt.pts is None:
                    continue
                try:
                    frames = pkt.decode()
                except Exception as e:
                    self.problems.append(f"{self.root}: a packet of track {pkt.stream.metadata.get('title')} at {pkt.pts} us "
                                         f"cannot be decoded ({e}); skipped")
                    continue
                for fr in frames:
                    if pkt.stream.index == ci:
                        colour[pkt.pts] = fr.to_ndarray(format="rgb24")
                    else:
                        depth[pkt.pts] = fr.to_ndarray().astype(np.uint16)  # gray16be: PyAV returns the values
                for pts in sorted(set(colour) & set(depth)):
                    c, d = colour.pop(pts), depth.pop(pts)
                    if k % self.stride == 0:
                        reg = register_depth_to_colour(d, self.calibration)
                        if c.shape[:2] != (K.height, K.width):
                            raise DriverError(f"{self.root}: colour is {c.shape[1]}x{c.shape[0]} but the camera is {K.width}x{K.height}")
                        yield RgbdFrame(pts * 1000 + self.start_offset_ns, c, reg, self.depth_scale, K, index=emitted)
                        emitted += 1
                        if self.max_frames and emitted >= self.max_frames:
                            return
                    k += 1

    def groundtruth(self) -> Trajectory | None:
        return None

    def imu(self) -> list[ImuSample]:
        return list(self._imu)

    def wheel_ticks(self) -> list[WheelTicks]:
        return []

    def rig(self) -> Rig:
        """A hand-held camera; the accelerometer's axes from the factory calibration."""
        return Rig(R_camera_imu=self.calibration.R_colour_imu)


def _imu_samples(data: bytes) -> list[ImuSample]:
    """k4arecord's IMU blocks: (acc_ts_ns u64, acc xyz f32, gyro_ts_ns u64, gyro xyz f32) each."""
    out = []
    rec = np.dtype([("acc_ts", "<u8"), ("acc", "<f4", 3), ("gyro_ts", "<u8"), ("gyro", "<f4", 3)])
    n = len(data) // rec.itemsize
    for s in np.frombuffer(data[: n * rec.itemsize], dtype=rec):
        try:
            out.append(ImuSample(int(s["acc_ts"]), gyro=s["gyro"].astype(np.float64), accel=s["acc"].astype(np.float64)))
        except ValueError:
            continue
    return out


class AzureKinectCamera:
    """The live camera through Open3D's ``io.AzureKinectSensor`` (needs Microsoft's libk4a): colour
    with depth aligned to it by the SDK. Open3D does not expose the device's calibration: pass the
    intrinsics of the colour mode (``calibration=camera.yaml``; ``fusemap calibrate intrinsics``)."""

    depth_scale = 1000.0

    def __init__(self, sensor: Any, index: int, intrinsics: CameraIntrinsics | None = None) -> None:
        self._sensor = sensor
        self.index = index
        self.name = f"azure://{index}"
        self._intrinsics = intrinsics

    @property
    def intrinsics(self) -> CameraIntrinsics:
        if self._intrinsics is None:
            raise DriverError(f"{self.name}: give the colour camera's intrinsics (calibration=camera.yaml)")
        return self._intrinsics

    def __iter__(self) -> Iterator[RgbdFrame]:
        import time

        K = self.intrinsics
        i = 0
        while True:
            im = self._sensor.capture_frame(True)  # depth aligned to colour
            if im is None:
                continue
            colour = np.asarray(im.color).astype(np.uint8)[:, :, :3]
            depth = np.asarray(im.depth).astype(np.uint16)
            yield RgbdFrame(time.time_ns(), colour, depth, self.depth_scale, K, index=i)
            i += 1

    def rig(self) -> Rig:
        return Rig()

    def close(self) -> None:
        self._sensor.disconnect() if hasattr(self._sensor, "disconnect") else None

    @classmethod
    def open(cls, index: int = 0, intrinsics: CameraIntrinsics | None = None) -> "AzureKinectCamera":
        import ctypes

        try:  # Open3D crashes the process when it cannot load the SDK: look for it first
            ctypes.CDLL("libk4a.so.1.4")
        except OSError:
            try:
                ctypes.CDLL("libk4a.so")
            except OSError:
                raise DriverError(
                    f"azure://{index}: Microsoft's Azure Kinect SDK (libk4a.so) is not installed; install it to use a "
                    "live camera (recordings, .mkv, open without it)"
                ) from None
        import open3d as o3d

        try:
            sensor = o3d.io.AzureKinectSensor(o3d.io.AzureKinectSensorConfig())
            ok = sensor.connect(index)
        except Exception as e:
            raise DriverError(f"azure://{index}: the Azure Kinect SDK (libk4a) is not usable here: {e}") from None
        if not ok:
            raise DriverError(
                f"azure://{index}: no Azure Kinect could be opened (is one plugged in, and is Microsoft's Azure Kinect "
                "SDK, libk4a.so and libdepthengine.so, installed?); recordings (.mkv) open without it"
            )
        return cls(sensor, index, intrinsics)
