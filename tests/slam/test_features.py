import cv2
import numpy as np
import pytest

from drivers.tum import TumFolderSource
from slam.camera import CameraModel
from slam.config import CameraConfig, EngineConfig, TrackingConfig
from slam.features import FeatureOdometry, fuse_poses, reprojection_information
from slam.geometry import se3_exp, se3_log
from slam.pipeline import MappingPipeline
from slam.tracking import FrameToModelTracker
from slam.types import CameraIntrinsics, InputError

K = CameraIntrinsics(640, 480, 520.0, 520.0, 319.5, 239.5)


def _project(T_world_camera: np.ndarray, X_world: np.ndarray) -> np.ndarray:
    T_cw = np.linalg.inv(T_world_camera)
    p = X_world @ T_cw[:3, :3].T + T_cw[:3, 3]
    return np.stack([K.fx * p[:, 0] / p[:, 2] + K.cx, K.fy * p[:, 1] / p[:, 2] + K.cy], axis=1)


def test_reprojection_information_is_the_gauss_newton_matrix_of_a_right_perturbation():
    rng = np.random.default_rng(1)
    X = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-0.8, 0.8, 50), rng.uniform(1, 3, 50)])
    T = se3_exp(np.array([0.02, -0.01, 0.03, 0.01, -0.02, 0.005]))
    X_cam = X @ np.linalg.inv(T)[:3, :3].T + np.linalg.inv(T)[:3, 3]
    J = np.zeros((100, 6))
    eps = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        J[:, k] = ((_project(T @ se3_exp(d), X) - _project(T @ se3_exp(-d), X)) / (2 * eps)).ravel()
    H = reprojection_information(X_cam, K, sigma_px=2.0)
    assert np.allclose(H, J.T @ J / 4.0, rtol=1e-4, atol=1e-3 * np.abs(H).max())


def test_fusion_weights_each_estimate_by_its_information():
    T_a = se3_exp(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]))
    T_b = se3_exp(np.array([0.2, 0.05, 0.0, 0.0, 0.0, 0.0]))
    I = np.eye(6)
    # equal information: halfway
    assert np.allclose(se3_log(fuse_poses(T_a, I, T_b, I))[:2], [0.15, 0.025])
    # no information on one side: the other estimate
    assert np.allclose(fuse_poses(T_a, I, T_b, np.zeros((6, 6))), T_a)
    # a direction only b constrains (y) comes from b, the rest from a
    H_a = np.diag([1e6, 0, 1e6, 1e6, 1e6, 1e6])
    fused = se3_log(fuse_poses(T_a, H_a, T_b, np.eye(6)))
    assert np.allclose(fused[:2], [0.1, 0.05], atol=1e-5)


def _frames(root, n):
    src = TumFolderSource.open(root, max_frames=n)
    cam = CameraModel.from_config(src.intrinsics, CameraConfig())
    return [cam.prepare(f) for f in src]


def test_pnp_recovers_a_known_rotation_of_a_real_image(fr1_desk9):
    f = _frames(fr1_desk9, 1)[0]
    Kf = f.intrinsics
    depth_m = np.asarray(f.depth, np.float32) / np.float32(f.depth_scale)
    # the camera turns 2 degrees about its vertical axis: the image moves by the homography K R^T K^-1
    T_ref_cur = se3_exp(np.array([0.0, 0.0, 0.0, 0.0, np.radians(2.0), 0.0]))
    H = Kf.matrix @ T_ref_cur[:3, :3].T @ np.linalg.inv(Kf.matrix)
    turned = cv2.warpPerspective(np.asarray(f.colour), H, (Kf.width, Kf.height), flags=cv2.INTER_LINEAR)
    odo = FeatureOdometry(1000)
    ref = odo.extract(f.colour, depth_m, Kf)
    cur = odo.extract(turned, np.zeros_like(depth_m), Kf)
    est = odo.relative_pose(ref, cur, Kf)
    assert est is not None and est.inliers > 100
    err = se3_log(np.linalg.inv(T_ref_cur) @ est.T_ref_cur)
    assert np.degrees(np.linalg.norm(err[3:])) < 0.1
    assert np.linalg.norm(err[:3]) < 0.005
    assert np.all(np.linalg.eigvalsh(est.information) > 0)


def test_flow_matching_agrees_with_descriptor_matching(fr1_desk9):
    a, b = _frames(fr1_desk9, 2)
    poses = []
    for matcher in ("orb", "flow"):
        odo = FeatureOdometry(800, matcher=matcher)
        fa = odo.extract(a.colour, np.asarray(a.depth, np.float32) / a.depth_scale, a.intrinsics)
        fb = odo.extract(b.colour, np.asarray(b.depth, np.float32) / b.depth_scale, b.intrinsics)
        est = odo.relative_pose(fa, fb, a.intrinsics, np.eye(4))
        assert est is not None and est.inliers >= 50
        poses.append(est.T_ref_cur)
    d = se3_log(np.linalg.inv(poses[0]) @ poses[1])
    assert np.linalg.norm(d[:3]) < 0.01 and np.degrees(np.linalg.norm(d[3:])) < 0.5


def test_too_few_features_give_no_estimate_not_a_wild_pose():
    odo = FeatureOdometry(500)
    blank = np.full((K.height, K.width, 3), 128, np.uint8)
    f = odo.extract(blank, np.full((K.height, K.width), 1.5, np.float32), K)
    assert odo.relative_pose(f, f, K) is None


def test_feature_odometry_explains_bad_settings():
    with pytest.raises(InputError, match="orb or flow"):
        FeatureOdometry(matcher="sift")
    with pytest.raises(InputError, match="camera's size"):
        FeatureOdometry().extract(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10), np.float32), K)


def test_information_stride_is_in_full_resolution_pixels():
    assert FrameToModelTracker.from_config(TrackingConfig(scale=0.5)).information_stride == 4
    assert FrameToModelTracker.from_config(TrackingConfig(scale=1.0)).information_stride == 8


def test_the_tracker_fuses_features_only_with_a_reference_frame(fr1_desk9):
    src = TumFolderSource.open(fr1_desk9, max_frames=3)
    p = MappingPipeline.from_config(src.intrinsics, EngineConfig())
    p.run(src)
    assert p.tracker.last_feature_estimate is not None and p.tracker.last_feature_estimate.inliers > 50
    off = MappingPipeline.from_config(src.intrinsics, EngineConfig(tracking=TrackingConfig(features=False)))
    r = off.run(src)
    assert off.tracker.features is None and off.tracker.last_feature_estimate is None and r.lost_frames == 0


def test_keypoints_of_colour_exposed_apart_from_depth_are_lifted_along_their_colour_rays():
    """Colour exposed from another pose than depth (a Kinect v1's capture offset while turning):
    the keypoints' 3D points in the depth frame follow their colour rays into the depth image; the
    depth read at the colour pixel puts edge points on the wrong surface and all of them off."""
    from slam.features import FeatureFrame

    K = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
    v, u = np.mgrid[0:480, 0:640]
    depth = np.where(u < 320, 1.0, 2.0).astype(np.float32)  # two walls, a depth edge down the middle
    A = se3_exp([0.002, 0.0, 0.0, 0.0, np.radians(0.8), 0.0])  # T_depth_colour: 0.8 deg and 2 mm
    rng = np.random.default_rng(0)
    px_d = np.stack([rng.uniform(20, 620, 400), rng.uniform(20, 460, 400)], 1)
    z = np.where(px_d[:, 0] < 320, 1.0, 2.0)
    X_d = np.stack([(px_d[:, 0] - K.cx) / K.fx * z, (px_d[:, 1] - K.cy) / K.fy * z, z], 1)  # true points, depth frame
    X_c = (X_d - A[:3, 3]) @ A[:3, :3]  # the same points in the colour camera
    px_c = np.stack([K.fx * X_c[:, 0] / X_c[:, 2] + K.cx, K.fy * X_c[:, 1] / X_c[:, 2] + K.cy], 1)
    odo = FeatureOdometry(100)
    zc = depth[np.clip(np.rint(px_c[:, 1]).astype(int), 0, 479), np.clip(np.rint(px_c[:, 0]).astype(int), 0, 639)]
    naive = np.stack([(px_c[:, 0] - K.cx) / K.fx * zc, (px_c[:, 1] - K.cy) / K.fy * zc, zc], 1)
    f = FeatureFrame(px_c, np.zeros((400, 32), np.uint8), naive)
    lifted = odo.lift_in_depth_frame(f, depth, K, A).points
    ok = np.isfinite(lifted[:, 0])
    assert ok.mean() > 0.95
    err = np.linalg.norm(lifted[ok] - X_d[ok], axis=1)
    err_naive = np.linalg.norm(naive - X_d, axis=1)
    assert np.median(err) < 0.002 and np.median(err_naive) > 0.01  # 0.8 deg at 1-2 m is 14-28 mm
    assert (err > 0.1).sum() <= 2 < (err_naive > 0.1).sum()  # edge points stay on their own wall
    assert odo.lift_in_depth_frame(f, depth, K, np.eye(4)) is f


def test_the_tracker_takes_the_stamps_as_capture_times_only_when_the_dense_term_agrees():
    """Of the feature poses without and with the colour-depth offset, the tracker keeps the one the
    dense pose agrees with, after 3 frames stamped apart; frames stamped together cast no vote."""
    from slam.features import FeatureEstimate, FeatureFrame

    def est(rot_deg: float) -> FeatureEstimate:
        return FeatureEstimate(se3_exp([0, 0, 0, 0, np.radians(rot_deg), 0]), np.eye(6), 100, 100, 0.5)

    for right, trusted in ((1, True), (0, False)):
        tr = FrameToModelTracker(features=FeatureOdometry(100))
        tr._reference = (FeatureFrame(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3))), np.eye(4))
        dense = se3_exp([0, 0, 0, 0, np.radians(1.0 if right else 0.0), 0])  # agrees with e1 (1 deg) or e0 (0 deg)
        assert tr._choose(est(0.0), est(1.0), dense, 0.0005) is not None and tr._offset_frames == 0  # 0.5 ms: no vote
        for k in range(3):
            chosen = tr._choose(est(0.0), est(1.0), dense, -0.011)
        assert tr.offset_trusted is trusted and tr._offset_frames == 3
        assert np.allclose(chosen.T_ref_cur, est(1.0 if trusted else 0.0).T_ref_cur)


def test_colour_is_placed_by_the_frame_own_motion_not_the_previous_interval():
    """A hand turning faster and faster: the previous interval's velocity misplaces the colour
    camera over the capture offset; taken from the reference to this frame's fused pose, the
    depth camera's pose comes out more than twice as close to the truth (0.42 -> 0.18 deg here:
    what is left is the acceleration within the interval itself)."""
    w0, alpha = 1.2, 15.0  # rad/s about the camera's y axis, rad/s^2 (a hand-held turn speeding up)

    def pose(t: float) -> np.ndarray:
        return se3_exp([0, 0, 0, 0, w0 * t + 0.5 * alpha * t * t, 0])

    dt, offset = 0.033, -0.011  # depth 33 ms after the reference's, colour 11 ms before its depth
    D_true, C_true = pose(dt), pose(dt + offset)
    v_prev = se3_log(np.linalg.inv(pose(-dt)) @ pose(0.0)) / dt  # what the last interval gives
    A_prev = se3_exp(v_prev * offset)
    info_dense = np.diag([1e6, 1e6, 1e6, 1e-2, 1e-2, 1e-2])  # the dense term: firm in translation only
    info_feat = np.diag([1e2, 1e2, 1e2, 1e6, 1e6, 1e6])  # the feature term: firm in rotation
    tr = FrameToModelTracker(features=FeatureOdometry(100))
    tr._interval_s, tr._offset_s = dt, offset
    T_before = fuse_poses(D_true, info_dense, C_true @ np.linalg.inv(A_prev), info_feat)
    T_after, T_feature = tr._on_own_motion(D_true, info_dense, np.eye(4), C_true, info_feat, T_before, [])

    def err_deg(T: np.ndarray) -> float:
        return float(np.degrees(np.linalg.norm(se3_log(np.linalg.inv(D_true) @ T)[3:])))

    assert err_deg(T_before) > 0.01
    assert err_deg(T_after) < 0.5 * err_deg(T_before)
    assert err_deg(T_feature) < 0.5 * err_deg(T_before)


def test_the_motion_prior_holds_the_direction_two_estimates_both_leave_free():
    """Two estimates firm in nearly the same two directions (a rotation and the translation that
    mimics it, at two depths), a few tenths of a millimetre apart there: their information-weighted
    mean slides centimetres along the direction both leave free. With the constant-velocity guess's
    translation as a third term it stays within millimetres of the truth; with estimates that agree,
    the guess changes little."""
    # direction 0: translation x, direction 4: rotation about y; an estimate sees their sum at its depth
    def firm(z: float) -> np.ndarray:
        v = np.zeros(6)
        v[0], v[4] = 1.0, z  # t_x + z * w_y: what points at depth z tell
        H = 1e6 * np.outer(v, v)  # about the dense term's information with 0.01 m residuals on a few thousand points
        H[[1, 2, 3, 5], [1, 2, 3, 5]] = 1e6
        return H

    Ha, Hb = firm(1.0), firm(1.2)
    truth = np.eye(4)
    Ta = se3_exp([0.0003, 0, 0, 0, 0, 0])  # the dense pose, 0.3 mm off along its firm combination
    Tb = np.eye(4)
    slid = fuse_poses(Ta, Ha, Tb, Hb)
    tr = FrameToModelTracker(features=FeatureOdometry(100), motion_prior_weight=50.0, motion_prior_sigma_m=0.01)
    prior = tr._prior_term(truth, 1 / 30)
    held = fuse_poses(Ta, Ha, Tb, Hb, *prior)

    def err_mm(T: np.ndarray) -> float:
        return float(1e3 * np.linalg.norm((np.linalg.inv(truth) @ T)[:3, 3]))

    assert err_mm(slid) > 1.0  # slid along the free direction: 1.8 mm and 0.09 deg from 0.3 mm of disagreement
    assert err_mm(held) < 0.5 * err_mm(slid)
    assert np.allclose(fuse_poses(Tb, Ha, Tb, Hb, *prior), Tb)  # agreeing estimates at the guess stay there
    assert FrameToModelTracker(features=FeatureOdometry(100), motion_prior_weight=0.0)._prior_term(truth, 1 / 30) == []
