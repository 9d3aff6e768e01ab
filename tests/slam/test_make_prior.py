"""Where each mode's prior starts a wheeled rig when the recording gives no first pose."""

import numpy as np
import pytest

from slam.modes import MODES, make_prior
from slam.rig import Rig
from slam.geometry import make_T
from slam.wheel_odometry import WheelCalibration

# a camera 0.4 m up, looking along the base's x (optical z forward, y down)
T_BC = make_T(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.15, 0.0, 0.4])


@pytest.mark.parametrize("mode", MODES)
def test_a_rig_starts_with_its_base_level_at_the_origin(mode):
    """The fused filter holds gravity along -z and the base on the floor plane; started at the
    identity, a rig's first camera pose would put the optical axis up and the floor on a wall.
    Every mode starts the same way, so that their trajectories share one frame."""
    prior = make_prior(mode, Rig(WheelCalibration(), T_BC, np.eye(4)))
    assert np.allclose(prior.predict(1_000_000_000), T_BC)


def test_a_hand_held_camera_starts_at_the_identity():
    assert np.allclose(make_prior("fused", None).predict(1_000_000_000), np.eye(4))
