import numpy as np
import pytest

from drivers.sim.camera import camera_model
from drivers.sim.config import ColourNoiseConfig, DepthNoiseConfig, ImuNoiseConfig, NoiseConfig, RobotConfig, WheelNoiseConfig
from drivers.sim.imu import GRAVITY_M_S2, simulate_imu
from drivers.sim.motion import MotionScript, Profile, Segment
from drivers.sim.noise import apply_colour_noise, apply_depth_noise
from drivers.sim.renderer import Renderer
from drivers.sim.robot import drive



@pytest.mark.parametrize("camera", ["kinect2", "d435"])
@pytest.mark.parametrize("distance_m", [1.0, 2.0, 4.0])
def test_depth_sigma_on_a_flat_wall_matches_the_model(wall_world, looking_along, camera, distance_m):
    cam = camera_model(camera)
    view = Renderer(wall_world(distance_m), cam.intrinsics).render(looking_along("+x", (0.0, 0.0, 1.0)))
    cfg = DepthNoiseConfig(dropout_probability=0.0)
    z = apply_depth_noise(view.depth_m, view.cos_incidence, cam, cfg, np.random.default_rng(7))
    valid = z[z > 0]
    assert valid.size > 0.95 * z.size  # a wall facing the camera loses no pixels
    expected = float(cam.sigma_m(distance_m))
    assert np.std(valid) == pytest.approx(expected, rel=0.10)
    assert np.mean(valid) == pytest.approx(distance_m, abs=3 * expected / np.sqrt(valid.size) + 1e-4)


def test_kinect2_sigma_grows_from_2_to_5_mm():
    cam = camera_model("kinect2")
    s = cam.sigma_m([1.0, 2.0, 4.0])
    assert s[0] == pytest.approx(0.002) and s[2] == pytest.approx(0.005) and s[0] < s[1] < s[2]


def test_grazing_surfaces_lose_pixels():
    cam = camera_model("kinect2").scaled(0.25)
    k = cam.intrinsics
    depth = np.full((k.height, k.width), 2.0, np.float32)
    cos_inc = np.full_like(depth, np.cos(np.radians(87.0)))
    cfg = DepthNoiseConfig(dropout_probability=0.0)
    z = apply_depth_noise(depth, cos_inc, cam, cfg, np.random.default_rng(1))
    lost = (z == 0).mean()
    # 87 deg lies 9/10 of the way from the ramp's start (78) to its end (88)
    assert lost == pytest.approx(0.9, abs=0.05)


def test_flying_pixels_appear_between_surfaces_at_a_depth_edge():
    cam = camera_model("kinect2").scaled(0.25)
    k = cam.intrinsics
    depth = np.full((k.height, k.width), 3.0, np.float32)
    depth[:, : k.width // 2] = 1.0
    cfg = DepthNoiseConfig(sigma_a_m=0.0, sigma_b_per_m=0.0, dropout_probability=0.0, flying_probability=1.0)
    z = apply_depth_noise(depth, np.ones_like(depth), cam.with_noise_override(cfg), cfg, np.random.default_rng(2))
    between = (z > 1.01) & (z < 2.99)
    assert between.any()
    cols = np.nonzero(between.any(axis=0))[0]
    assert set(cols) <= {k.width // 2 - 1, k.width // 2}


def test_colour_noise_sigma_and_noise_off():
    c = np.full((100, 100, 3), 0.5, np.float32)
    off = apply_colour_noise(c, ColourNoiseConfig(enabled=False), np.random.default_rng(0))
    assert (off == 128).all()
    on = apply_colour_noise(c, ColourNoiseConfig(gain_jitter=0.0, sigma_dn=4.0), np.random.default_rng(0)).astype(float)
    assert on.std() == pytest.approx(4.0, rel=0.10)


def _stationary(seconds: float, noise: ImuNoiseConfig, seed: int = 3):
    robot = RobotConfig()
    prof = Profile(MotionScript("still", (0.0, 0.0, 0.0), (Segment(pause_s=seconds),)), robot)
    rec = drive(prof, robot, WheelNoiseConfig(slip_enabled=False), np.random.default_rng(seed))
    return simulate_imu(prof, rec, robot, noise, np.random.default_rng(seed)), robot


def test_gyro_bias_and_noise_match_their_parameters():
    cfg = ImuNoiseConfig()
    imu, robot = _stationary(60.0, cfg)
    # bias starts at the configured constant, walks with the configured density
    assert np.allclose(imu.gyro_bias[0], cfg.gyro_bias_rad_s)
    steps = np.diff(imu.gyro_bias, axis=0)
    dt = 1.0 / robot.imu_rate_hz
    assert steps.std() == pytest.approx(cfg.gyro_bias_walk_rad_s_sqrt_s * np.sqrt(dt), rel=0.10)
    # at rest the gyro reads its bias: mean within 10 % of the bias
    assert np.abs(imu.gyro.mean(axis=0) - imu.gyro_bias.mean(axis=0)).max() < 0.1 * np.abs(cfg.gyro_bias_rad_s).min()
    mean = imu.gyro.mean(axis=0)
    assert np.allclose(mean, cfg.gyro_bias_rad_s, rtol=0.10, atol=0)
    white = imu.gyro - imu.gyro_bias
    assert white.std() == pytest.approx(cfg.gyro_noise_density_rad_s_sqrt_hz * np.sqrt(robot.imu_rate_hz), rel=0.10)


def test_accelerometer_reads_gravity_plus_bias_at_rest():
    cfg = ImuNoiseConfig()
    imu, robot = _stationary(20.0, cfg)
    mean = imu.accel.mean(axis=0)
    expected = np.array([0.0, 0.0, GRAVITY_M_S2]) + imu.accel_bias.mean(axis=0)
    assert np.abs(mean - expected).max() < 1e-3
    white = imu.accel - imu.accel_bias
    assert white[:, 0].std() == pytest.approx(cfg.accel_noise_density_m_s2_sqrt_hz * np.sqrt(robot.imu_rate_hz), rel=0.10)


def test_noise_none_switches_every_sensor_error_off():
    n = NoiseConfig.none()
    assert not (n.depth.enabled or n.colour.enabled or n.wheel.slip_enabled or n.imu.enabled)
    imu, _ = _stationary(2.0, n.imu)
    assert np.allclose(imu.gyro, 0.0) and np.allclose(imu.accel, [0.0, 0.0, GRAVITY_M_S2])


def test_rotated_imu_mount_rotates_the_measurements():
    from drivers.sim.camera import base_imu_transform

    robot = RobotConfig(imu_rpy_deg=(0.0, 0.0, 90.0))
    prof = Profile(MotionScript("turn", (0.0, 0.0, 0.0), (Segment(angle_rad=1.0), Segment(distance_m=1.0))), robot)
    rec = drive(prof, robot, WheelNoiseConfig(slip_enabled=False), np.random.default_rng(0))
    off = ImuNoiseConfig(enabled=False)
    rotated = simulate_imu(prof, rec, robot, off, np.random.default_rng(0))
    aligned = simulate_imu(prof, rec, RobotConfig(), off, np.random.default_rng(0))
    R_base_imu = base_imu_transform(robot)[:3, :3]
    assert np.allclose(rotated.gyro @ R_base_imu.T, aligned.gyro)
    assert np.allclose(rotated.accel @ R_base_imu.T, aligned.accel)
    # IMU x points along base_link y: forward acceleration shows on the IMU's -y axis
    moving = np.abs(aligned.accel[:, 0]) > 0.1
    assert np.allclose(rotated.accel[moving, 1], -aligned.accel[moving, 0])
