import numpy as np
import pytest

from slam.camera import CameraModel
from slam.types import CameraIntrinsics, InputError, RgbdFrame

FR1 = CameraIntrinsics(640, 480, 517.306408, 516.469215, 318.643040, 255.313989,
                       (0.262383, -0.953104, -0.005358, 0.002628, 1.163314))


def _frame(K: CameraIntrinsics, depth: np.ndarray, colour: np.ndarray | None = None, scale: float = 5000.0) -> RgbdFrame:
    colour = np.zeros((K.height, K.width, 3), np.uint8) if colour is None else colour
    return RgbdFrame(0, colour, depth, scale, K)


def test_undistortion_moves_pixels_as_opencv_predicts():
    import cv2

    cam = CameraModel(FR1, depth_max_m=10.0)
    depth = np.zeros((480, 640), np.uint16)
    # a single reading at a distorted pixel near the corner
    u, v = 60, 50
    depth[v - 1 : v + 2, u - 1 : u + 2] = 10000
    out = cam.prepare(_frame(FR1, depth))
    ys, xs = np.nonzero(out.depth)
    und = cv2.undistortPoints(np.array([[[u, v]]], np.float64), FR1.matrix, np.array(FR1.distortion), P=FR1.matrix)[0, 0]
    assert abs(xs.mean() - und[0]) < 1.5 and abs(ys.mean() - und[1]) < 1.5
    assert abs(und[0] - u) > 3  # fr1's distortion is large enough to matter here
    assert set(np.unique(out.depth)) <= {0, 10000}  # nearest neighbour: no invented depth
    assert not out.intrinsics.has_distortion


def test_depth_range_is_clipped_and_float_depth_is_accepted():
    K = CameraIntrinsics(8, 6, 5, 5, 4, 3)
    cam = CameraModel(K, undistort=False, depth_min_m=0.5, depth_max_m=2.0)
    depth = np.full((6, 8), 1.0, np.float32)
    depth[0, 0], depth[0, 1], depth[0, 2] = 0.2, 3.0, np.nan
    out = cam.prepare(_frame(K, depth, scale=1.0))
    m = out.depth.astype(np.float32) / out.depth_scale
    assert m[0, 0] == 0 and m[0, 1] == 0 and m[0, 2] == 0
    assert np.allclose(m[1:], 1.0)


def test_wrong_image_size_is_a_clear_error():
    K = CameraIntrinsics(8, 6, 5, 5, 4, 3)
    with pytest.raises(InputError, match="shape"):
        RgbdFrame(0, np.zeros((6, 8, 3), np.uint8), np.zeros((5, 8), np.uint16), 1000.0, K)
    cam = CameraModel(K, undistort=False)
    other = CameraIntrinsics(10, 6, 5, 5, 4, 3)
    with pytest.raises(InputError, match="one camera"):
        cam.prepare(RgbdFrame(0, np.zeros((6, 10, 3), np.uint8), np.zeros((6, 10), np.uint16), 1000.0, other))


def test_bilateral_keeps_holes_and_smooths_noise():
    K = CameraIntrinsics(64, 48, 50, 50, 32, 24)
    rng = np.random.default_rng(0)
    d = (1.0 + rng.normal(0, 0.005, (48, 64))).astype(np.float32)
    d[10, 10] = 0
    cam = CameraModel(K, undistort=False, bilateral=True)
    out = cam.prepare(_frame(K, d, scale=1.0))
    m = out.depth.astype(np.float32) / out.depth_scale
    assert m[10, 10] == 0
    assert m[m > 0].std() < d[d > 0].std()


def test_edge_filter_drops_flying_pixels_but_keeps_surfaces():
    K = CameraIntrinsics(40, 30, 30, 30, 20, 15)
    d = np.full((30, 40), 1.0, np.float32)
    d[:, 20:] = 2.0  # a depth step: the pixels next to it are unreliable
    cam = CameraModel(K, undistort=False, depth_max_m=5.0, edge_ratio=0.05, edge_window_px=3)
    out = cam.prepare(_frame(K, d, scale=1.0)).depth
    assert np.all(out[:, 19:21] == 0)
    assert np.all(out[:, :18] > 0) and np.all(out[:, 22:] > 0)
