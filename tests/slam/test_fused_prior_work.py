"""The fused prior's work per frame: a recording's samples after a frame spare it the re-filtering."""

import json
import math

import numpy as np
from typer.testing import CliRunner

from app.cli import app
from slam.geometry import make_T, so3_exp
from slam.priors import FusedPrior
from slam.types import ImuSample, TrackingResult, WheelTicks
from slam.wheel_odometry import WheelCalibration

T_BC = make_T(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.15, 0.0, 0.4])
INFO = np.diag([1 / 0.003**2] * 3 + [1 / 0.002**2] * 3)
RATE = 600  # ground-truth steps per second: ticks every 6 (100 Hz), IMU every 3 (200 Hz), frames every 20 (30 Hz)


def _drive(seconds: float):
    """A planar drive (standing, straight, then a left arc) with its wheel ticks and gyro samples;
    the frames' times (30 Hz) fall between tick samples two times out of three."""
    cal = WheelCalibration()
    b, dt = cal.track_width_m, 1.0 / RATE
    x = y = phi = L = R = 0.0
    poses, ticks, imu = [], [], []
    for i in range(int(seconds * RATE) + 1):
        t = i * dt
        v, w = (0.5 if t > 0.5 else 0.0), (0.4 if t > 2.0 else 0.0)
        poses.append((x, y, phi))
        stamp = round(i * 1e9 / RATE)
        if i % 6 == 0:
            ticks.append(WheelTicks(stamp, int(round(L)), int(round(R))))
        if i % 3 == 0:
            imu.append(ImuSample(stamp, np.array([0.0, 0.0, w]), np.array([0.0, 0.0, 9.80665])))
        h = phi + 0.5 * w * dt
        x, y, phi = x + v * dt * math.cos(h), y + v * dt * math.sin(h), phi + w * dt
        L += (v - w * b / 2) * dt / cal.metres_per_tick_left
        R += (v + w * b / 2) * dt / cal.metres_per_tick_right
    return poses, ticks, imu


def _map(lookahead: bool, seconds: float = 4.0):
    """Feed the prior as ``MappingPipeline.run`` does: samples in time order before each frame, up
    to the frame's time (a live source) or also the first of each stream after it (a recording)."""
    poses, ticks, imu = _drive(seconds)
    prior = FusedPrior(WheelCalibration().with_errors(1.01, 1.0), T_BC, T_world_camera0=T_BC)
    events = sorted([(s.stamp_ns, 0, s) for s in ticks] + [(s.stamp_ns, 1, s) for s in imu], key=lambda e: e[:2])
    rng = np.random.default_rng(5)
    k, out = 0, []
    for i in range(0, len(poses), 20):
        stamp = round(i * 1e9 / RATE)
        until = stamp
        if lookahead:
            until = max([stamp] + [next((s.stamp_ns for s in st if s.stamp_ns > stamp), stamp) for st in (ticks, imu)])
        while k < len(events) and events[k][0] <= until:
            e = events[k][2]
            prior.add_wheel_ticks(e) if isinstance(e, WheelTicks) else prior.add_imu(e)
            k += 1
        guess = prior.predict(stamp)
        px, py, pphi = poses[i]
        T_gt = make_T(so3_exp([0.0, 0.0, pphi]), [px, py, 0.0]) @ T_BC
        T = T_gt @ make_T(so3_exp(rng.normal(0, 0.0005, 3)), rng.normal(0, 0.001, 3))
        res = TrackingResult(stamp, T, guess, 0.9, 0.01, INFO, "ok" if i else "first")
        out.append((prior.correct(res), T_gt))
    return prior, out


def _ate(out) -> float:
    return float(np.sqrt(np.mean([np.sum((T[:3, 3] - G[:3, 3]) ** 2) for T, G in out])))


def test_samples_known_after_the_frame_spare_the_refiltering_and_give_the_same_estimate():
    live, out_live = _map(lookahead=False)
    rec, out_rec = _map(lookahead=True)
    n = len(out_rec)
    # live: every frame between two tick samples is extrapolated, then filtered again
    assert live.stats()["refiltered_frames"] >= n // 2 and live.stats()["replays"] >= n // 2
    # a recording's next samples before the frame: nothing to roll back
    assert rec.stats()["refiltered_frames"] == 0 and rec.stats()["replays"] == 0
    # the re-filtered estimate is the one filtered once with the samples at hand (the frames'
    # measurements are the same; re-filtering applies them without gating them again)
    assert np.allclose(rec.filter.T_world_camera, live.filter.T_world_camera, atol=2e-4)
    assert abs(rec.filter.wheel_scale - live.filter.wheel_scale) < 1e-4
    # what was integrated: the recording's poses come from a filter that did not extrapolate
    assert _ate(out_rec) <= _ate(out_live) + 1e-4, (_ate(out_rec), _ate(out_live))


def test_a_mapped_recording_re_filters_no_frame(tmp_path):
    """``fusemap map`` on a simulated recording with wheels and IMU: frames fall between tick
    samples (15 fps against 100 Hz), yet the prior's summary counts no re-filtered frame."""
    sim = tmp_path / "lab"
    r = CliRunner().invoke(app, ["simulate", "lab", "--out", str(sim), "--seed", "3", "--scale", "0.25", "--duration", "2.0",
                                 "--fps", "15"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "map"
    r = CliRunner().invoke(app, ["map", str(sim), "--out", str(out), "--fusion", "fused", "--no-mesh"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] > 20 and s["prior"]["refiltered_frames"] == 0 and s["prior"]["replays"] == 0, s["prior"]
