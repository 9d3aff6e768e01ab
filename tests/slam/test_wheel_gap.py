"""The encoder link drops for two seconds mid-drive and comes back: the fused prior bridges the gap
with vision, loses no frame, and uses the wheels again afterwards (the first sample after the gap
carries the cumulative counts of the whole gap, which must not be counted twice)."""

import numpy as np

from slam.geometry import make_T, so3_exp
from slam.priors import FusedPrior
from slam.types import TrackingResult
from slam.wheel_odometry import WheelCalibration

from tests.slam.planar_drive import INFO, T_BC, planar_drive

def drive():
    """Ten seconds: straight, then a left arc at 0.3 rad/s; (t, (x, y, phi), ticks) at 100 Hz."""
    t, X, _, ticks = planar_drive(10.0, turn_rad_s=0.3)
    return t, X, ticks

def camera_pose(p) -> np.ndarray:
    return make_T(so3_exp([0.0, 0.0, p[2]]), [p[0], p[1], 0.0]) @ T_BC

def run(gap_s: tuple[float, float] | None, vision_until_s: float, seed: int = 0):
    """Frames at 100/3 Hz; ticks as they arrive (none inside ``gap_s``); vision (1 mm / 0.5 mrad
    noise) until ``vision_until_s``, lost after it. Returns (stamp s, estimate, truth) per frame."""
    t, X, ticks = drive()
    if gap_s is not None:
        ticks = [k for k in ticks if not gap_s[0] * 1e9 < k.stamp_ns < gap_s[1] * 1e9]
    prior = FusedPrior(WheelCalibration(), T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    rng = np.random.default_rng(seed)
    k, out = 0, []
    for i in range(0, len(t), 3):
        stamp = int(round(t[i] * 1e9))
        while k < len(ticks) and ticks[k].stamp_ns <= stamp:
            prior.add_wheel_ticks(ticks[k])
            k += 1
        guess = prior.predict(stamp)
        T_gt = camera_pose(X[i])
        if i == 0:
            res = TrackingResult(stamp, guess, guess, 1.0, 0.0, np.zeros((6, 6)), "first")
        elif t[i] <= vision_until_s:
            noise = make_T(so3_exp(rng.normal(0, 0.0005, 3)), rng.normal(0, 0.001, 3))
            res = TrackingResult(stamp, T_gt @ noise, guess, 0.9, 0.01, INFO, "ok")
        else:
            res = TrackingResult(stamp, guess, guess, 0.0, 0.0, np.zeros((6, 6)), "lost")
        out.append((t[i], prior.correct(res), T_gt))
    return prior, out

def position_error(rows, t0: float, t1: float) -> float:
    return max(float(np.linalg.norm(E[:3, 3] - G[:3, 3])) for s, E, G in rows if t0 <= s <= t1)

def test_vision_bridges_the_gap_and_the_wheels_carry_on_after_it():
    # the link is down from 3 s to 5 s (in the arc's start); vision is lost from 6 s on, so the last
    # four seconds are the wheels' alone: they only hold if the wheels were taken up again
    prior, rows = run(gap_s=(3.0, 5.0), vision_until_s=6.0)
    assert prior.counters.lost_frames == 0
    assert position_error(rows, 3.0, 5.2) < 0.01, "vision did not bridge the wheel gap"
    assert position_error(rows, 5.2, 6.0) < 0.01, "the cumulative counts after the gap moved the estimate (counted twice?)"
    with_gap = position_error(rows, 6.0, 10.0)
    _, no_gap_rows = run(gap_s=None, vision_until_s=6.0)
    no_gap = position_error(no_gap_rows, 6.0, 10.0)
    assert with_gap < 0.05, f"wheels did not carry the pose after the gap: {with_gap:.3f} m off"
    assert with_gap < no_gap + 0.02, (with_gap, no_gap)  # 10 against 2 mm when measured

def test_without_wheels_after_the_gap_the_pose_would_drift():
    """The effect the test above relies on: with neither wheels (the link never comes back) nor
    vision the estimate goes far off, so holding the pose after 6 s is the wheels' doing."""
    _, rows = run(gap_s=(3.0, 11.0), vision_until_s=6.0)
    assert position_error(rows, 6.0, 10.0) > 0.2
