import numpy as np
import pytest

from drivers.sim.camera import CAMERAS, base_camera_transform, camera_model
from drivers.sim.config import DepthNoiseConfig, RobotConfig
from drivers.sim.noise import apply_depth_noise
from drivers.sim.renderer import Renderer
from drivers.sim.worlds import CORRIDOR_DOOR_DISTANCE_M, corridor



@pytest.mark.parametrize("distance_m", [0.8, 1.0, 2.5, 4.0])
def test_wall_depth_matches_distance_without_noise(wall_world, looking_along, distance_m):
    cam = camera_model("kinect2").scaled(0.5)
    view = Renderer(wall_world(distance_m), cam.intrinsics).render(looking_along("+x", (0.0, 0.3, 1.2)))
    assert view.depth_m.shape == (cam.intrinsics.height, cam.intrinsics.width)
    # depth is along the optical axis, so a wall facing the camera has one depth everywhere
    assert np.abs(view.depth_m - distance_m).max() < 1e-3
    assert view.cos_incidence[view.depth_m.shape[0] // 2, view.depth_m.shape[1] // 2] == pytest.approx(1.0, abs=1e-3)
    noise_free = apply_depth_noise(view.depth_m, view.cos_incidence, cam, DepthNoiseConfig(enabled=False), np.random.default_rng(0))
    assert np.abs(noise_free - distance_m).max() < 1e-3


def test_depth_beyond_range_reads_zero(wall_world, looking_along):
    cam = camera_model("kinect2").scaled(0.25)
    view = Renderer(wall_world(6.0), cam.intrinsics).render(looking_along("+x", (0.0, 0.0, 1.0)))
    out = apply_depth_noise(view.depth_m, view.cos_incidence, cam, DepthNoiseConfig(enabled=False), np.random.default_rng(0))
    assert (out == 0).all()


def test_door_centres_are_43_47_m_apart():
    w = corridor()
    assert w.door_distance_m == pytest.approx(CORRIDOR_DOOR_DISTANCE_M, abs=1e-9)
    assert CORRIDOR_DOOR_DISTANCE_M == 43.47
    (x0, y0, z0), (x1, y1, z1) = w.door_centres
    assert (y0, z0) == (y1, z1) and x1 - x0 == pytest.approx(43.47)


def test_rendered_door_distance_adds_up_to_43_47_m(looking_along):
    """Measure the corridor by rendering: depth to each end door from two known points."""
    w = corridor()
    k = camera_model("kinect2").intrinsics
    r = Renderer(w, k)
    (x0, _, zc), (x1, _, _) = w.door_centres
    near, far = 5.0, 40.0
    d0 = r.render(looking_along("-x", (near, 0.0, zc))).depth_m
    d1 = r.render(looking_along("+x", (far, 0.0, zc))).depth_m
    # pixel of the optical axis: the row/column through (cx, cy)
    v, u = int(round(k.cy)), int(round(k.cx))
    measured = d0[v, u] + (far - near) + d1[v, u]
    assert measured == pytest.approx(43.47, abs=1e-3)


@pytest.mark.parametrize("name", ["corridor", "lab", "loop"])
def test_worlds_are_closed_along_their_scripts(name):
    """Every ray from the scripted camera poses hits a surface: no cracks, no missing floor."""
    from drivers.sim.config import NoiseConfig, SimConfig
    from drivers.sim.run import SimRun

    run = SimRun.plan(SimConfig(world=name, scale=0.25, noise=NoiseConfig.none()))
    w = run.world
    assert w.triangles.shape[1] == 3 and len(w.triangles) == len(w.triangle_materials)
    assert w.vertex_colours.shape == w.vertices.shape
    assert 0.0 <= w.vertex_colours.min() and w.vertex_colours.max() <= 1.0
    assert w.to_open3d().vertex.colors.shape[0] == len(w.vertices)
    for k in range(0, run.n_frames, 40):
        view = run.renderer.render(run.frame_T_world_camera[k])
        assert (view.depth_m > 0).all(), f"frame {k} of {name} sees a hole in the world"
        # the camera stays inside free space: nothing closer than 0.2 m fills the view
        assert np.median(view.depth_m) > 0.5


def test_camera_models_match_the_sensor_facts():
    k2 = CAMERAS["kinect2"]
    assert (k2.intrinsics.width, k2.intrinsics.height) == (512, 424)
    assert (k2.intrinsics.fx, k2.intrinsics.fy) == (364.97, 365.52)
    h, v = k2.fov_deg
    assert h == pytest.approx(70, abs=1.0) and v == pytest.approx(60, abs=1.0)
    assert (k2.min_range_m, k2.max_range_m) == (0.5, 4.5)
    assert k2.sigma_m(1.0) == pytest.approx(0.002, rel=1e-6) and k2.sigma_m(4.0) == pytest.approx(0.005, rel=1e-6)
    assert CAMERAS["d435"].intrinsics.fx == 617.201
    assert (CAMERAS["kinect1"].intrinsics.width, CAMERAS["kinect1"].intrinsics.height) == (640, 480)


def test_camera_mount_is_an_optical_frame_looking_forward():
    T = base_camera_transform(RobotConfig())
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ [0, 0, 1], [1, 0, 0])  # optical z = base x (forward)
    assert np.allclose(R @ [1, 0, 0], [0, -1, 0])  # optical x = right
    assert np.allclose(R @ [0, 1, 0], [0, 0, -1])  # optical y = down
    assert T[2, 3] == pytest.approx(0.40)
