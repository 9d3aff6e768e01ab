"""The simulator's hand-held mode replays a real trajectory's motion in a simulated world."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.sim.handheld import poses_at, write_handheld
from drivers.tum import TumFolderSource
from slam.trajectory_io import Trajectory, read_tum
from tests.conftest import dataset


def test_replay_follows_the_real_motion_without_wheels(tmp_path):
    gt_path = dataset("tum_fr1_rpy_head") / "groundtruth.txt"
    real = read_tum(gt_path)
    s = write_handheld("lab", gt_path, tmp_path / "hh", camera="kinect1", seed=1, fps=30, scale=0.25, duration_s=0.5)
    assert s.n_frames == 16 and s.rotation_deg > 5
    src = TumFolderSource.open(tmp_path / "hh")
    assert len(src) == 16 and src.wheel_ticks() == [] and not src.rig().has_wheels
    assert (src.intrinsics.width, src.intrinsics.height) == (160, 120)
    gt = src.groundtruth()
    # the simulated camera's motion relative to its start is the real one's at the same times
    t = (gt.stamps_ns - real.stamps_ns[0]) / 1e9  # frames keep the real clock
    rel_sim = np.linalg.inv(gt.poses[0]) @ gt.poses
    real_at = poses_at(real, t)
    rel_real = np.linalg.inv(real_at[0]) @ real_at
    np.testing.assert_allclose(rel_sim, rel_real, atol=1e-6)
    frame = next(iter(src))
    assert (np.asarray(frame.depth) > 0).mean() > 0.5  # the lab is in view


def test_repeated_stamps_in_the_followed_trajectory_are_accepted():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 0, 3] = [0.0, 0.1, 0.2]
    traj = Trajectory(np.array([0, 10**8, 10**8], dtype=np.int64), T)
    np.testing.assert_allclose(poses_at(traj, np.array([0.05]))[0][0, 3], 0.1, atol=1e-9)  # the last of the repeats
    with pytest.raises(Exception, match="two poses"):
        poses_at(Trajectory(np.array([0], dtype=np.int64), T[:1]), np.array([0.0]))


def test_real_stamps_render_colour_and_depth_each_at_its_own_time(tmp_path):
    """With a real recording's rgb.txt and depth.txt, every image is written under its own listed
    stamp and the ground truth holds the pose at each; colour and depth stay apart."""
    from drivers.sim.handheld import read_stamp_list

    head = dataset("tum_fr1_rpy_head")
    s = write_handheld("lab", head / "groundtruth.txt", tmp_path / "hh", camera="kinect1", seed=1, scale=0.25,
                       duration_s=1.0, stamps=[head / "rgb.txt", head / "depth.txt"])
    rgb, dep = read_stamp_list(head / "rgb.txt"), read_stamp_list(head / "depth.txt")
    w_rgb, w_dep = read_stamp_list(tmp_path / "hh" / "rgb.txt"), read_stamp_list(tmp_path / "hh" / "depth.txt")
    assert s.n_frames == len(w_rgb) >= 29 and w_rgb == rgb[: len(w_rgb)] and w_dep == dep[: len(w_dep)] and len(w_dep) >= 29
    assert max(abs(a[1] - b[1]) for a, b in zip(w_rgb, w_dep)) > 5_000_000  # more than 5 ms apart somewhere
    gt = read_tum(tmp_path / "hh" / "groundtruth.txt")
    assert set(gt.stamps_ns) == {t for _, t in w_rgb} | {t for _, t in w_dep}
    src = TumFolderSource.open(tmp_path / "hh")
    f = next(iter(src))
    assert f.stamp_ns == w_rgb[0][1] and f.depth_time_ns == w_dep[0][1]
    with pytest.raises(Exception, match="RGB_TXT"):
        write_handheld("lab", head / "groundtruth.txt", tmp_path / "bad", stamps=[head / "rgb.txt"] * 3)


def test_a_rolling_shutter_exposes_each_row_from_its_own_pose():
    from drivers.sim.realism import PoseTrack, row_poses

    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, 0, 3] = 1.0  # 1 m/s along x
    track = PoseTrack(np.array([0.0, 1.0]), T)
    rows = row_poses(track.at, 0.5, 5, 0.02)
    np.testing.assert_allclose(rows[:, 0, 3], [0.49, 0.495, 0.5, 0.505, 0.51])  # the middle row at the stamp
    assert np.allclose(row_poses(track.at, 0.5, 5, 0.0)[:, 0, 3], 0.5)


def test_disparity_quantisation_gives_kinect_v1_depth_steps():
    from drivers.sim.realism import KINECT1, quantise_disparity

    z = np.linspace(0.95, 1.05, 2001, dtype=np.float32)[None, :]
    steps = np.diff(np.unique(quantise_disparity(z, KINECT1)))
    # z^2 / (f b) / 8 at 1 m: 2.9 mm (Khoshelham and Elberink 2012)
    assert 0.0025 < float(np.median(steps)) < 0.0032
    assert quantise_disparity(np.zeros((1, 3), np.float32), KINECT1).max() == 0.0


def test_a_replay_in_a_floor_frame_keeps_its_attitude_to_gravity_and_stands_at_the_world_hand_stand(tmp_path):
    """TUM's ground truth is in a floor frame (z up): the replay keeps the real camera's height and
    its tilt to the floor, so it looks down at the lab's table as the real camera looked down at its
    desk, instead of level at a wall 2.5 m away."""
    from drivers.sim.handheld import HAND_STANDS, placement

    gt_path = dataset("tum_fr1_rpy_head") / "groundtruth.txt"
    real0 = read_tum(gt_path).poses[0]
    T, how = placement("lab", real0)
    sim0 = T @ real0
    assert how == "upright"
    np.testing.assert_allclose(sim0[:2, 3], HAND_STANDS["lab"][:2], atol=1e-9)
    assert sim0[2, 3] == pytest.approx(real0[2, 3], abs=1e-9)  # the real height above the floor
    np.testing.assert_allclose(sim0[2, :3], real0[2, :3], atol=1e-9)  # each camera axis's tilt to the vertical
    assert sim0[2, 2] < -0.4  # pitched down, as the real camera
    ahead = sim0[:2, 2] / np.linalg.norm(sim0[:2, 2])
    np.testing.assert_allclose(ahead, [np.cos(HAND_STANDS["lab"][2]), np.sin(HAND_STANDS["lab"][2])], atol=1e-9)
    write_handheld("lab", gt_path, tmp_path / "hh", camera="kinect1", seed=1, fps=30, scale=0.25, duration_s=0.3)
    depth = np.asarray(next(iter(TumFolderSource.open(tmp_path / "hh"))).depth) / 5000.0
    assert 0.8 < np.median(depth[depth > 0]) < 2.2  # the table and the shelves, not the far wall


def test_a_trajectory_without_a_floor_frame_starts_level_at_hand_height():
    from drivers.sim.handheld import HAND_HEIGHT_M, placement, start_pose

    T_first = np.eye(4)  # a camera frame (y down), as a visual odometry writes its own trajectory
    T, how = placement("lab", T_first)
    assert how == "level"
    np.testing.assert_allclose(T @ T_first, start_pose("lab"))
    assert (T @ T_first)[2, 3] == HAND_HEIGHT_M


def test_a_replay_rendered_by_an_older_simulator_is_not_taken_as_current(tmp_path):
    from drivers.sim.handheld import is_current_replay

    gt_path = dataset("tum_fr1_rpy_head") / "groundtruth.txt"
    write_handheld("lab", gt_path, tmp_path / "hh", camera="kinect1", seed=1, fps=30, scale=0.25, duration_s=0.1)
    assert is_current_replay(tmp_path / "hh")
    meta = tmp_path / "hh" / "sim.json"
    old = json.loads(meta.read_text())
    del old["handheld"]["version"]
    meta.write_text(json.dumps(old))
    assert not is_current_replay(tmp_path / "hh") and not is_current_replay(tmp_path / "missing")
