import numpy as np

from drivers.tum import TumFolderSource
from slam.config import EngineConfig, TrackingConfig
from slam.evaluation import ate, rpe, still_camera
from slam.pipeline import MappingPipeline
from slam.tracking import degeneracy, point_to_plane_information
from slam.trajectory_io import Trajectory
from slam.types import CameraIntrinsics

K = CameraIntrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)


def _plane_depth(normal_z: bool = True) -> np.ndarray:
    return np.full((K.height, K.width), 2.0, np.float32)


def test_a_single_wall_leaves_in_plane_motion_unconstrained():
    info, n = point_to_plane_information(_plane_depth(), K, stride=2)
    vals, weak = degeneracy(info, n, 0.01, 1e-3)
    assert n > 1000
    # facing a wall: x, y translation and rotation about the view axis are free
    assert len(weak) == 3
    free = np.abs(weak[:, [0, 1, 5]]).sum(axis=1)
    assert np.all(free > 0.5)


def test_a_corner_of_three_walls_constrains_everything():
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    x = (u - K.cx) / K.fx
    y = (v - K.cy) / K.fy
    # three planes: z = 2, x = -0.6 (left wall), y = 0.5 (floor); take the nearest hit
    with np.errstate(divide="ignore"):
        t_front = np.full_like(x, 2.0)
        t_left = np.where(x < 0, -0.6 / x, np.inf)
        t_floor = np.where(y > 0, 0.5 / y, np.inf)
    depth = np.minimum(np.minimum(t_front, t_left), t_floor).astype(np.float32)
    info, n = point_to_plane_information(depth, K, stride=2)
    _, weak = degeneracy(info, n, 0.01, 1e-3)
    assert len(weak) == 0
    assert np.allclose(info, info.T)


def test_frame_to_model_tracking_on_real_frames(fr1_desk9):
    src = TumFolderSource.open(fr1_desk9)
    cfg = EngineConfig(tracking=TrackingConfig(scale=0.5))
    p = MappingPipeline.from_config(src.intrinsics, cfg)
    live = []  # each frame's whole outcome as it is handed on (the run keeps a slim record of it)
    r = p.run(src, on_frame=live.append)
    assert r.frames == 9 and r.lost_frames == 0
    a = ate(src.groundtruth(), Trajectory(r.stamps_ns(), r.poses()))
    # a camera reported as never moving scores 0.036 m here: tracking must do far better than nothing
    still = still_camera(src.groundtruth(), r.stamps_ns())
    assert still["ate_rmse_m"] > 0.03
    assert a.rmse < 0.35 * still["ate_rmse_m"], (a.rmse, still)
    rel = rpe(src.groundtruth(), Trajectory(r.stamps_ns(), r.poses()))
    assert rel.rmse < 0.5 * still["rpe_frame_m"] and rel.rotation.rmse < 0.5 * still["rpe_frame_deg"], (rel.as_dict(), still)
    # tracking reports its quality and the information of the problem
    t = live[-1].tracking
    assert 0.3 < t.fitness <= 1.0 and t.inlier_rmse > 0
    assert np.linalg.eigvalsh(t.information).min() > 0
    # what the run keeps of a frame: its poses, status and fitness, not the per-frame matrices
    kept = r.outcomes[-1]
    assert np.allclose(kept.T_world_camera, live[-1].T_world_camera) and kept.tracking.status == t.status
    assert kept.tracking.fitness == t.fitness and kept.tracking.map_anchors is None and kept.tracking.degenerate_directions is None


def test_a_bad_initial_guess_is_reported_lost_with_the_guess_as_its_pose(fr1_desk9):
    src = TumFolderSource.open(fr1_desk9, max_frames=3)
    p = MappingPipeline.from_config(src.intrinsics, EngineConfig(tracking=TrackingConfig(scale=0.5)))
    frames = list(src)
    p.process(frames[0])
    images = p._images(*_prep(p, frames[1]))
    # from the right place the same frame tracks
    near = p.tracker.track(frames[1].stamp_ns, *images, p.track_intrinsics, p.map, np.eye(4), 5000.0)
    assert near.status in ("ok", "degenerate") and near.fitness > 0.5
    far = np.eye(4)
    far[:3, 3] = [3.0, 0, 0]  # 3 m off: nothing of the model is in view
    result = p.tracker.track(frames[1].stamp_ns, *images, p.track_intrinsics, p.map, far, 5000.0)
    assert result.status == "lost" and not result.ok
    assert np.allclose(result.T_world_camera, far)
    assert result.fitness < 0.15 and not result.information.any()


def _prep(p, frame):
    import cv2

    f = p.camera.prepare(frame)
    Kt = p.track_intrinsics
    return (
        cv2.resize(np.asarray(f.depth), (Kt.width, Kt.height), interpolation=cv2.INTER_NEAREST),
        cv2.resize(np.asarray(f.colour), (Kt.width, Kt.height), interpolation=cv2.INTER_AREA),
    )
