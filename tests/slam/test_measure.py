"""Door-plane distance measurement on synthetic point sets."""

import numpy as np
import pytest

from slam.measure import door_distance, fit_plane, length_error_pct


def _door(x: float, rng, n=2000, noise=0.003):
    y = rng.uniform(-0.45, 0.45, n)
    z = rng.uniform(0.0, 2.0, n)
    return np.column_stack([np.full(n, x) + rng.normal(0, noise, n), y, z])


def test_plane_fit_ignores_outliers():
    rng = np.random.default_rng(0)
    P = np.vstack([_door(1.0, rng), rng.uniform(-1, 3, (200, 3))])
    f = fit_plane(P, 0.01)
    assert abs(abs(f.normal[0]) - 1.0) < 1e-3
    assert f.centre[0] == pytest.approx(1.0, abs=1e-3)


def test_door_distance_between_two_planes():
    rng = np.random.default_rng(1)
    wall = np.column_stack([rng.uniform(0, 43.47, 5000), np.full(5000, 1.0), rng.uniform(0, 3, 5000)])
    V = np.vstack([_door(0.0, rng), _door(43.47, rng), wall])
    L, a, b = door_distance(V, (0.0, 0.0, 1.0), (43.47, 0.0, 1.0))
    assert L == pytest.approx(43.47, abs=0.005)
    assert length_error_pct(L, 43.47) == pytest.approx(0.0, abs=0.02)


def test_missing_door_says_so():
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError, match="door"):
        door_distance(_door(0.0, rng), (0.0, 0.0, 1.0), (43.47, 0.0, 1.0))


def test_door_is_found_where_a_turned_map_drew_it():
    """A map 2 deg off after the start turn puts the far door 1.5 m to the side; the search box follows it."""
    from slam.experiment import doors_in_map
    from slam.geometry import make_T, so3_exp
    from slam.trajectory_io import Trajectory

    rng = np.random.default_rng(3)
    yaw = np.radians(2.0)
    M = make_T(so3_exp(np.array([0.0, 0.0, yaw])), [0.0, 0.0, 0.0])  # the map's error: turned about the start
    stamps = np.arange(50, dtype=np.int64) * 100_000_000
    gt_poses = np.stack([make_T(np.eye(3), [x, 0.0, 0.4]) for x in np.linspace(1.0, 42.5, 50)])
    gt = Trajectory(stamps, gt_poses)
    est = Trajectory(stamps, np.stack([M @ T for T in gt_poses]))
    far = _door(43.47, rng)
    V = np.vstack([_door(0.0, rng), (M[:3, :3] @ far.T).T])
    da, db = doors_in_map(est, gt, ((0.0, 0.0, 1.0), (43.47, 0.0, 1.0)))
    assert np.allclose(db[:2], [43.47 * np.cos(yaw), 43.47 * np.sin(yaw)], atol=1e-6)
    L, _, b = door_distance(V, da, db, half_extent=(0.12, 0.4, 0.9))
    assert L == pytest.approx(43.47, abs=0.01)
    with pytest.raises(ValueError, match="door"):  # the fixed box misses it
        door_distance(V, (0.0, 0.0, 1.0), (43.47, 0.0, 1.0))
