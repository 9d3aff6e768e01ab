import numpy as np
import pytest

from drivers.sim.mesh import MeshBuilder
from drivers.sim.worlds import World


def _looking_along(axis_world: str, position) -> np.ndarray:
    """T_world_camera of an optical frame at ``position`` looking along +x or -x of the world (z up)."""
    T = np.eye(4)
    if axis_world == "+x":
        T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    elif axis_world == "-x":
        T[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    else:
        raise ValueError(axis_world)
    T[:3, 3] = position
    return T


@pytest.fixture
def wall_world():
    """A single large wall facing -x at x = 0 (a flat target for depth tests)."""

    def make(x_m: float = 0.0) -> World:
        b = MeshBuilder()
        b.quad([(x_m, -20, -20), (x_m, 20, -20), (x_m, 20, 20), (x_m, -20, 20)], (0.8, 0.8, 0.8))
        v, t, c, m = b.arrays()
        return World("wall", "one wall", v, t, c, m, tuple(b.materials), ((x_m, -20, -20), (x_m, 20, 20)))

    return make


@pytest.fixture
def looking_along():
    """``looking_along("+x" | "-x", position)`` -> T_world_camera."""
    return _looking_along
