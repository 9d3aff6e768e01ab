"""The simulator's hand-held mode replays a real trajectory's motion in a simulated world."""

from __future__ import annotations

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
