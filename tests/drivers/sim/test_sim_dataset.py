import json

import cv2
import numpy as np
import pytest
import yaml

from drivers.sim.config import NoiseConfig, SimConfig, SimError
from drivers.sim.dataset import write_dataset
from drivers.sim.run import SimRun
from slam.wheel_odometry import WheelCalibration


def _rows(path):
    return [line.split() for line in path.read_text().splitlines() if line and not line.startswith("#")]


def test_same_seed_same_run_other_seed_other_noise():
    cfg = SimConfig(world="lab", scale=0.25, seed=5, max_duration_s=2.0)
    a, b = SimRun.plan(cfg), SimRun.plan(cfg)
    c = SimRun.plan(cfg.model_copy(update={"seed": 6}))
    assert np.array_equal(a.drive.left_counts, b.drive.left_counts) and np.array_equal(a.imu.gyro, b.imu.gyro)
    fa, fb, fc = a.render_frame(10), b.render_frame(10), c.render_frame(10)
    assert np.array_equal(fa.depth, fb.depth) and np.array_equal(fa.colour, fb.colour)
    assert not np.array_equal(fa.depth, fc.depth)
    assert not np.array_equal(a.imu.gyro, c.imu.gyro)


def test_written_folder_round_trips(tmp_path):
    cfg = SimConfig(world="lab", scale=0.25, seed=1, max_duration_s=1.0)
    calls = []
    summary = write_dataset(cfg, tmp_path / "ds", progress=lambda d, n: calls.append((d, n)))
    out = summary.path
    run = SimRun.plan(cfg)
    assert summary.n_frames == run.n_frames == 31 and calls[-1] == (31, 31)

    rgb, depth = _rows(out / "rgb.txt"), _rows(out / "depth.txt")
    assert len(rgb) == len(depth) == summary.n_frames
    assert [r[0] for r in rgb] == [d[0] for d in depth]
    gt = _rows(out / "groundtruth.txt")
    assert len(gt) == summary.n_frames and all(len(r) == 8 for r in gt)
    q = np.array([[float(v) for v in r[4:]] for r in gt])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose([[float(v) for v in r[1:4]] for r in gt], run.frame_T_world_camera[:, :3, 3], atol=1e-8)

    col = cv2.imread(str(out / rgb[5][1]), cv2.IMREAD_UNCHANGED)
    dep = cv2.imread(str(out / depth[5][1]), cv2.IMREAD_UNCHANGED)
    frame = run.render_frame(5)
    assert dep.dtype == np.uint16 and np.array_equal(dep, frame.depth)
    assert np.array_equal(col[:, :, ::-1], frame.colour)
    assert 0.5 * 5000 < np.median(dep[dep > 0]) < 4.5 * 5000  # TUM factor 5000

    wheel = _rows(out / "wheel.txt")
    assert (out / "wheel.txt").read_text().startswith("# stamp left right\n")
    assert len(wheel) == summary.n_wheel == 101
    assert [int(r[1]) for r in wheel] == run.drive.left_counts.tolist()
    imu = _rows(out / "imu.txt")
    assert (out / "imu.txt").read_text().startswith("# stamp gx gy gz ax ay az\n")
    assert len(imu) == summary.n_imu == 201 and all(len(r) == 7 for r in imu)
    assert len(_rows(out / "groundtruth_base.txt")) == summary.n_wheel

    cal = WheelCalibration.from_yaml(out / "calibration.yaml")
    assert cal == run.nominal_calibration != run.true_calibration
    extra = yaml.safe_load((out / "calibration.yaml").read_text())
    assert np.allclose(extra["T_base_camera"], run.T_base_camera)
    assert np.allclose(extra["T_base_imu"], run.T_base_imu)
    assert extra["camera"]["depth_scale"] == 5000.0 and extra["camera"]["width"] == 128

    info = json.loads((out / "sim.json").read_text())
    assert info["config"]["seed"] == 1 and info["world"]["name"] == "lab"
    assert SimConfig.model_validate(info["config"]) == cfg
    assert info["counts"] == {"frames": 31, "wheel": 101, "imu": 201}
    assert (out / "README.md").exists()


def test_refuses_to_write_into_a_non_empty_folder(tmp_path):
    (tmp_path / "x").write_text("keep me")
    with pytest.raises(SimError, match="not empty"):
        write_dataset(SimConfig(world="lab", scale=0.25, max_duration_s=0.2), tmp_path)


def test_noise_none_frames_have_no_missing_pixels_on_walls():
    run = SimRun.plan(SimConfig(world="lab", scale=0.25, noise=NoiseConfig.none(), max_duration_s=0.5))
    f = run.render_frame(0)
    d = f.depth_m()
    # only what lies beyond the camera's range is missing
    assert ((d == 0) | ((d >= 0.5) & (d <= 4.5))).all()
