"""Which keyframe first put surface into each voxel block."""

import numpy as np
import pytest

from slam.anchors import BlockAnchors, in_world, surface_points
from slam.geometry import make_T
from slam.types import CameraIntrinsics

K = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)


def test_surface_points_of_a_flat_wall():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:, :8] = 0.0  # no reading
    T = make_T(np.eye(3), [1.0, 0.0, 0.0])
    P = in_world(surface_points(depth, K, stride=4), T)
    assert len(P) == 12 * 14
    np.testing.assert_allclose(P[:, 2], 2.0)
    u = np.arange(8, 64, 4)
    np.testing.assert_allclose(np.unique(P[:, 0]), np.sort(1.0 + (u - K.cx) / K.fx * 2.0))


def test_the_first_keyframe_keeps_its_blocks_and_shares_add_up():
    a = BlockAnchors(0.32)
    wall = np.column_stack([np.full(100, 2.0), np.linspace(-1, 1, 100), np.full(100, 1.0)])
    ahead = wall + [2.0, 0.0, 0.0]
    assert a.tag(wall, 1) > 0
    assert a.tag(wall, 2) == 0  # already the start's
    a.tag(ahead, 2)
    s = a.shares(np.vstack([wall, ahead, wall + [10.0, 0, 0]]))  # the last part: no keyframe yet
    assert set(s) == {1, 2}
    assert s[1] == pytest.approx(0.5) and sum(s.values()) == pytest.approx(1.0)
    assert a.shares(np.zeros((0, 3))) == {}
    with pytest.raises(ValueError, match="block size"):
        BlockAnchors(0.0)
