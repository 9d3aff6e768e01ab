import math

import numpy as np
import pytest

from drivers.sim.config import CalibrationErrorConfig, NoiseConfig, RobotConfig, SimConfig, WheelNoiseConfig
from drivers.sim.motion import MotionScript, Profile, Segment, corridor_run
from drivers.sim.robot import drive, nominal_calibration, true_calibration
from drivers.sim.run import SimRun
from slam.wheel_odometry import dead_reckon


@pytest.mark.parametrize("world", ["corridor", "lab", "loop"])
def test_dead_reckoning_noise_free_ticks_reproduces_ground_truth(world):
    run = SimRun.plan(SimConfig(world=world, noise=NoiseConfig.none()))
    poses = dead_reckon(run.true_calibration, run.wheel_ticks())
    assert len(poses) == len(run.drive.times_s)
    T_world_base = run.T_world_base_at(run.drive.times_s)
    est = run.T_world_odom @ np.stack([p.T_frame_child for p in poses])
    assert np.abs(est[:, :3, 3] - T_world_base[:, :3, 3]).max() < 1e-6
    yaw_est = np.arctan2(est[:, 1, 0], est[:, 0, 0])
    yaw_gt = np.arctan2(T_world_base[:, 1, 0], T_world_base[:, 0, 0])
    assert np.abs(np.angle(np.exp(1j * (yaw_est - yaw_gt)))).max() < 1e-9


def test_slip_makes_the_ticks_disagree_with_the_path():
    run = SimRun.plan(SimConfig(world="corridor", max_duration_s=60.0))
    poses = dead_reckon(run.true_calibration, run.wheel_ticks())
    err = np.abs(poses[-1].T_frame_child[:2, 3] - run.drive.odom_xy_yaw[-1, :2]).max()
    assert err > 1e-4
    # the steering loop keeps the slipping robot near the corridor's centreline
    assert np.abs(run.world_base_xy_yaw[:, 1]).max() < 0.1


def test_nominal_calibration_differs_from_the_true_one_by_the_configured_errors():
    robot = RobotConfig()
    true, nominal = true_calibration(robot), nominal_calibration(robot, CalibrationErrorConfig())
    assert nominal.radius_left_m / true.radius_left_m == pytest.approx(1.002)
    assert nominal.radius_right_m / true.radius_right_m == pytest.approx(1.002)
    assert nominal.track_width_m / true.track_width_m == pytest.approx(1.01)
    assert true.ticks_per_rev == nominal.ticks_per_rev == 20000


def test_corridor_run_matches_the_experiment():
    run = SimRun.plan(SimConfig(world="corridor", noise=NoiseConfig.none()))
    xy = run.world_base_xy_yaw
    assert xy[0, 2] == pytest.approx(math.pi)  # starts facing the first door (-x)
    assert xy[-1, 2] == pytest.approx(2 * math.pi, abs=1e-3)  # after the 180 degree turn, facing +x
    assert xy[:, 0].max() - xy[:, 0].min() >= 38.0  # ground truth spans at least 38 m
    assert xy[:, 0].max() <= 43.47 - 1.0  # stops about 1 m before the far door
    cam_x0 = run.frame_T_world_camera[0][0, 3]
    assert cam_x0 - 0.15 == pytest.approx(1.0, abs=0.01)  # camera 1 m from the first door's wall
    # backs up ~1 m first
    before_turn = run.drive.times_s < 10.0
    assert xy[before_turn, 0].max() - xy[0, 0] == pytest.approx(1.0, abs=0.01)
    assert xy[before_turn][-1, 0] == pytest.approx(xy[0, 0], abs=0.01)  # and returns
    # drives the long leg at 0.5 m/s
    speed = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])) * run.config.robot.encoder_rate_hz
    assert speed.max() == pytest.approx(0.5, abs=0.01)


def test_loop_returns_to_its_start():
    run = SimRun.plan(SimConfig(world="loop", noise=NoiseConfig.none()))
    xy = run.world_base_xy_yaw
    assert np.hypot(*(xy[-1, :2] - xy[0, :2])) < 0.01
    assert xy[-1, 2] - xy[0, 2] == pytest.approx(2 * math.pi, abs=1e-3)
    assert np.ptp(xy[:, 0]) == pytest.approx(12.0, abs=0.01) and np.ptp(xy[:, 1]) == pytest.approx(8.0, abs=0.01)


def test_velocity_profile_is_acceleration_limited():
    robot = RobotConfig()
    prof = Profile(corridor_run(robot), robot)
    t = np.arange(0.0, prof.duration_s, 0.001)
    e = prof.evaluate(t)
    assert np.abs(np.diff(e["v"])).max() <= robot.max_accel_m_s2 * 0.001 + 1e-9
    assert np.abs(np.diff(e["w"])).max() <= robot.max_angular_accel_rad_s2 * 0.001 + 1e-9
    assert np.abs(e["a"]).max() <= robot.max_accel_m_s2 + 1e-9


def test_ticks_follow_the_wheel_geometry():
    robot = RobotConfig()
    prof = Profile(MotionScript("straight", (0, 0, 0), (Segment(distance_m=2 * math.pi * 0.1),)), robot)
    rec = drive(prof, robot, WheelNoiseConfig(slip_enabled=False), np.random.default_rng(0))
    # one wheel revolution = 20000 counts
    assert rec.left_counts[-1] == rec.right_counts[-1] == 20000
    assert rec.left_counts.dtype == np.int64


def test_noise_free_gyro_integrates_to_the_ground_truth_yaw():
    run = SimRun.plan(SimConfig(world="lab", noise=NoiseConfig.none()))
    dt = 1.0 / run.config.robot.imu_rate_hz
    yaw = np.concatenate([[0.0], np.cumsum(run.imu.gyro[:-1, 2] * dt)])
    gt = np.interp(run.imu.times_s, run.drive.times_s, run.drive.odom_xy_yaw[:, 2])
    assert np.abs(yaw - gt).max() < 1e-9


def test_accelerometer_sees_the_centripetal_acceleration_on_arcs():
    cfg = SimConfig(world="loop", noise=NoiseConfig.none())
    run = SimRun.plan(cfg)
    cmd = run.profile.evaluate(run.imu.times_s)
    turning = np.abs(cmd["w"]) > 0.5
    assert turning.any()
    rx, ry, _ = cfg.robot.imu_xyz_m
    expected_y = cmd["v"] * cmd["w"] + cmd["alpha"] * rx - cmd["w"] ** 2 * ry
    assert np.allclose(run.imu.accel[:, 1], expected_y)
    assert np.abs(run.imu.accel[turning, 1]).min() > 0.2


def test_the_nominal_calibration_carries_the_slip_models_noise_figure():
    import math

    from drivers.sim.config import WheelNoiseConfig
    from drivers.sim.robot import slip_noise_per_sqrt_m

    slip = WheelNoiseConfig(slip_sigma=0.001, slip_tau_s=0.5)
    assert math.isclose(slip_noise_per_sqrt_m(slip, 0.5), 0.001 * math.sqrt(0.5), rel_tol=1e-12)
    assert slip_noise_per_sqrt_m(WheelNoiseConfig(slip_enabled=False), 0.5) == 1e-4
    robot = RobotConfig()
    cal = nominal_calibration(robot, CalibrationErrorConfig(), 0.0007)
    assert cal.noise_per_sqrt_m == 0.0007 and cal.radius_left_m == nominal_calibration(robot, CalibrationErrorConfig()).radius_left_m
