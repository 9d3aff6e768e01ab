"""The real Azure Kinect recording read without Microsoft's SDK: intrinsics of the recording's
modes from calibration.json, depth registered to colour (its edges on the colour image's edges),
the IMU's axes."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from drivers import DriverError
from drivers.azure_kinect import AzureKinectMkvSource, K4aCalibration, K4aCamera, register_depth_to_colour
from drivers.registry import detect, open_source
from tests.conftest import dataset


@pytest.fixture(scope="module")
def mkv():
    return dataset("azure_kinect") / "recording.mkv"


@pytest.fixture(scope="module")
def source(mkv):
    return open_source(mkv)


@pytest.fixture(scope="module")
def frame(source):
    return next(iter(source))


def test_intrinsics_are_calibration_json_colour_camera_in_the_720p_mode(source, mkv):
    info = json.loads((mkv.parent / "calibration.json").read_text())["CalibrationInformation"]
    cam = next(c for c in info["Cameras"] if c["Purpose"] == "CALIBRATION_CameraPurposePhotoVideo")
    p = cam["Intrinsics"]["ModelParameters"]
    # 4096x3072 sensor, 16:9 rows 384..2688, scaled by 1280/4096, pixel-centre origin
    s = 1280 / 4096
    K = source.intrinsics
    assert (K.width, K.height) == (1280, 720)
    assert K.fx == pytest.approx(p[2] * 4096 * s) and K.fy == pytest.approx(p[3] * 3072 * s)
    assert K.cx == pytest.approx(p[0] * 4096 * s - 0.5) and K.cy == pytest.approx((p[1] * 3072 - 384) * s - 0.5)
    assert K.distortion == pytest.approx([p[4], p[5], p[13], p[12], p[6], p[7], p[8], p[9]])
    assert 595 < K.fx < 625  # a 720p Azure Kinect colour camera
    d = source.calibration.depth.intrinsics
    assert (d.width, d.height) == (640, 576) and 500 < d.fx < 510  # NFOV unbinned, about 504


def _colour_edge_distance(colour: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(np.asarray(colour), cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(cv2.GaussianBlur(grey, (5, 5), 0), 40, 100)
    return cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 3)


def _near_edges(depth: np.ndarray, axis: int) -> np.ndarray:
    """The near side of depth discontinuities (> 15 cm jumps within 3 px along ``axis``)."""
    D = np.asarray(depth).astype(np.float32)
    near = np.zeros(D.shape, bool)
    for k in (1, 2, 3):
        for sh in (k, -k):
            nb = np.roll(D, sh, axis=axis)
            near |= (D > 0) & (nb > 0) & (nb - D > 150)
    near[:4] = near[-4:] = False
    near[:, :4] = near[:, -4:] = False
    return near


def _projected_edge_distance(depth_mm: np.ndarray, cal: K4aCalibration, dist: np.ndarray, axis: int) -> float:
    from drivers.azure_kinect import project_depth_to_colour

    v, u = np.nonzero(_near_edges(depth_mm, axis))
    assert u.size > 50
    uv, _ = project_depth_to_colour(u, v, depth_mm[v, u] / 1000.0, cal)
    uv = uv[np.isfinite(uv).all(axis=1)]
    x, y = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    inside = (x >= 0) & (x < dist.shape[1]) & (y >= 0) & (y < dist.shape[0])
    return float(np.median(dist[y[inside], x[inside]]))


def test_depth_edges_fall_on_colour_edges(frame, source, mkv):
    import av

    assert frame.depth.shape == (720, 1280) and frame.depth_scale == 1000.0
    assert 0.4 < (np.asarray(frame.depth) > 0).mean() < 0.8
    dist = _colour_edge_distance(frame.colour)
    # in the registered frame: the near side of every depth edge within a few pixels of a colour edge
    for axis in (0, 1):
        near = _near_edges(frame.depth, axis)
        assert near.sum() > 500 and np.median(dist[near]) < 10
    # each depth edge pixel projected with the calibration: within 5 px (median) of a colour edge,
    # against tens of pixels with the colour rotation as calibration.json stores it
    with av.open(str(mkv)) as c:
        pkt = next(p for p in c.demux() if p.stream.metadata.get("title") == "DEPTH" and p.size)
        depth_mm = pkt.decode()[0].to_ndarray().astype(np.uint16)
    cal = source.calibration
    stored = K4aCalibration(cal.depth, K4aCamera(cal.colour.intrinsics, cal.colour.R.T, cal.colour.t))
    for axis in (0, 1):
        ours = _projected_edge_distance(depth_mm, cal, dist, axis)
        assert ours < 5
        assert _projected_edge_distance(depth_mm, stored, dist, axis) > 2.5 * ours


def test_imu_gravity_points_up_in_the_camera_frame(source):
    imu = source.imu()
    assert len(imu) >= 1
    g = source.rig().R_camera_imu @ imu[0].accel
    assert np.linalg.norm(g) == pytest.approx(9.81, abs=0.3)
    assert g[1] < -9.0  # optical y points down; a resting accelerometer reads up


def test_registration_keeps_the_nearest_surface():
    from slam.types import CameraIntrinsics

    K = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
    cam = K4aCamera(K, np.eye(3), np.array([0.02, 0.0, 0.0]))
    cal = K4aCalibration(cam, cam)
    depth = np.full((48, 64), 2000, np.uint16)
    depth[20:28, 30:34] = 800  # a near box, shifted more than the wall by the baseline
    reg = register_depth_to_colour(depth, cal)
    assert reg.max() == 2000 and (reg == 800).sum() >= 32
    # the box moves by f * b / z = 50 * 0.02 / 0.8 = 1.25 px, the wall by 0.5 px
    cols = np.nonzero((reg == 800).any(axis=0))[0]
    assert cols.min() in (30, 31) and cols.max() in (34, 35)


def test_frames_map_through_the_registry(mkv, frame, source):
    assert detect(mkv) == "azure-mkv" and len(source) == 1
    assert frame.intrinsics == source.intrinsics and frame.stamp_ns > 0


def test_a_matroska_file_without_kinect_tracks_is_refused(tmp_path):
    import av

    p = tmp_path / "plain.mkv"
    with av.open(str(p), "w") as c:
        s = c.add_stream("mjpeg", rate=1)
        s.width, s.height, s.pix_fmt = 32, 32, "yuvj420p"
        f = av.VideoFrame.from_ndarray(np.zeros((32, 32, 3), np.uint8), format="rgb24").reformat(format="yuvj420p")
        for pkt in s.encode(f):
            c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    with pytest.raises(DriverError, match="COLOR and DEPTH tracks"):
        AzureKinectMkvSource.open(p)
    bad = tmp_path / "bad.mkv"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(DriverError, match="cannot be opened"):
        open_source(bad)
