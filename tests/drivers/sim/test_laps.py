"""A script driven there and back returns to its start; one lap is the script as written."""

import numpy as np

from drivers.sim import SimConfig, SimRun


def test_an_even_number_of_laps_ends_at_the_start_and_lasts_that_many_tours():
    one = SimRun.plan(SimConfig(world="lab", scale=0.25, fps=5))
    four = SimRun.plan(SimConfig(world="lab", scale=0.25, fps=5, laps=4))
    assert abs(four.duration_s - 4 * one.duration_s) < 0.05 * one.duration_s
    p = four.frame_T_world_base[:, :3, 3]
    assert np.linalg.norm(p[-1] - p[0]) < 0.02  # back at the start (wheel slip is the only error)
    assert np.linalg.norm(one.frame_T_world_base[-1, :3, 3] - one.frame_T_world_base[0, :3, 3]) > 0.5
    # the first pass is the script itself
    n = one.n_frames
    assert np.allclose(four.frame_T_world_base[: n - 2, :3, 3], one.frame_T_world_base[: n - 2, :3, 3], atol=0.02)
