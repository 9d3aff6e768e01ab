"""The fusion filter and the priors, driven by synthetic data."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slam.fusion import FusionFilter
from slam.geometry import make_T, so3_exp
from slam.priors import FusedPrior, ThesisPrior, WheelPrior
from slam.types import PoseStamped, TrackingResult, WheelTicks
from slam.wheel_odometry import WheelCalibration

from tests.slam.planar_drive import INFO, T_BC
from tests.slam.planar_drive import planar_drive as _drive


def _is_spd(P: np.ndarray) -> bool:
    """The state's covariance is SPD; with the clone (an exact copy right after cloning) PSD."""
    sym = np.allclose(P, P.T, atol=1e-15)
    scale = np.abs(P).max()
    return sym and np.linalg.eigvalsh(P[:17, :17]).min() > 0 and np.linalg.eigvalsh(P).min() > -1e-9 * scale


def _T_world_base(p):
    return make_T(so3_exp([0.0, 0.0, p[2]]), [p[0], p[1], 0.0])


@settings(max_examples=40, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.sampled_from(["wheel", "cv", "visual", "pose", "gravity"])
        ),
        min_size=1,
        max_size=25,
    )
)
def test_covariance_stays_symmetric_positive_definite(steps):
    f = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    t = 0
    rng = np.random.default_rng(0)
    for dl, dr, kind in steps:
        t += 10_000_000
        if kind == "wheel":
            f.predict_wheels(t, dl, dr, np.array([0.0, 0.0, (dr - dl) / 0.5]) + rng.normal(0, 1e-4, 3))
        elif kind == "cv":
            f.predict_constant_velocity(t)
        elif kind == "visual":
            delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera @ make_T(so3_exp([dl * 0.1, 0, 0]), [dl * 0.1, dr * 0.1, 0])
            f.update_relative_camera(delta, INFO)
        elif kind == "pose":
            f.update_pose(f.T_world_camera @ make_T(np.eye(3), [dl, dr, 0.0]), np.eye(6) * 1e-4, T_BC)
        else:
            f.update_gravity(np.array([dl, dr, 9.80665]))
        f.set_reference()
        assert _is_spd(f.P)


def _run_prior(prior, t, X, ticks, visual=None, every=3, poses=()):
    """Feed a prior like the pipeline does; visual(i, T_gt_camera, guess) -> TrackingResult or None."""
    events = sorted([(k.stamp_ns, 0, k) for k in ticks] + [(p.stamp_ns, 1, p) for p in poses], key=lambda e: (e[0], e[1]))
    k, out = 0, []
    for i in range(0, len(t), every):
        stamp = int(round(t[i] * 1e9))
        while k < len(events) and events[k][0] <= stamp:
            e = events[k][2]
            prior.add_wheel_ticks(e) if isinstance(e, WheelTicks) else prior.add_pose(e)
            k += 1
        guess = prior.predict(stamp)
        T_gt = _T_world_base(X[i]) @ T_BC
        res = visual(i, T_gt, guess, stamp) if visual else None
        if res is None:
            res = TrackingResult(stamp, guess, guess, 0.0, 0.0, np.zeros((6, 6)), "lost" if i else "first")
        out.append((prior.correct(res), T_gt))
    return out


def test_a_one_metre_visual_outlier_is_rejected():
    t, X, _, ticks = _drive(4.0)
    cal = WheelCalibration()
    prior = FusedPrior(cal, T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    rng = np.random.default_rng(1)

    def visual(i, T_gt, guess, stamp):
        noise = make_T(so3_exp(rng.normal(0, 0.001, 3)), rng.normal(0, 0.002, 3))
        T = T_gt @ noise
        if i == 240:
            T = T.copy()
            T[0, 3] += 1.0  # a 1 m jump
        return TrackingResult(stamp, T, guess, 0.9, 0.01, INFO, "ok" if i else "first")

    out = _run_prior(prior, t, X, ticks, visual)
    assert prior.counters.rejected == 1
    assert prior.counters.lost_spans == [(80, 80)]
    err = max(np.linalg.norm(T[:3, 3] - G[:3, 3]) for T, G in out)
    assert err < 0.02


def test_vision_lost_falls_back_to_wheels_without_lost_frames():
    t, X, _, ticks = _drive(8.0)
    prior = FusedPrior(WheelCalibration(), T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    out = _run_prior(prior, t, X, ticks, visual=None)
    assert prior.counters.lost_frames == 0
    assert prior.counters.tracking_lost == len(out) - 1
    assert np.linalg.norm(out[-1][0][:3, 3] - out[-1][1][:3, 3]) < 0.01


def test_filter_estimates_wheel_scale_from_vision():
    t, X, _, ticks = _drive(8.0)
    nominal = WheelCalibration().with_errors(1.01, 1.0)  # 1 % too large wheels
    prior = FusedPrior(nominal, T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    rng = np.random.default_rng(2)

    def visual(i, T_gt, guess, stamp):
        noise = make_T(so3_exp(rng.normal(0, 0.0005, 3)), rng.normal(0, 0.001, 3))
        return TrackingResult(stamp, T_gt @ noise, guess, 0.9, 0.01, INFO, "ok" if i else "first")

    _run_prior(prior, t, X, ticks, visual)
    assert prior.filter.wheel_scale == pytest.approx(1 / 1.01, abs=2e-3)


def test_degenerate_direction_is_not_updated():
    f = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    f.predict_constant_velocity(100_000_000)
    P0 = f.P.copy()
    # measure a camera-frame z (forward) offset with that direction flagged degenerate
    delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera @ make_T(np.eye(3), [0, 0, 0.05])
    rep = f.update_relative_camera(delta, INFO, degenerate_directions=np.array([[0, 0, 1, 0, 0, 0.0]]))
    assert rep.accepted and rep.dof == 5
    assert np.allclose(f.T_world_camera[:3, 3], (make_T(np.eye(3), np.zeros(3)) @ T_BC)[:3, 3], atol=1e-6)
    forward_world = T_BC[:3, 2]
    assert forward_world @ f.P[:3, :3] @ forward_world == pytest.approx(forward_world @ P0[:3, :3] @ forward_world, rel=1e-6)


def test_external_poses_out_of_order_give_the_same_estimate():
    t, X, _, ticks = _drive(4.0)
    rng = np.random.default_rng(3)
    poses = []
    for i in range(0, len(t), 10):
        T = _T_world_base(X[i]) @ T_BC
        T = T.copy()
        T[:3, 3] += rng.normal(0, 0.02, 3)
        poses.append(PoseStamped(int(round(t[i] * 1e9)) + 1, T, np.diag([4e-4] * 3 + [1e-4] * 3), "map", "camera"))
    a = FusedPrior(WheelCalibration().with_errors(1.02, 1.0), T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    ra = _run_prior(a, t, X, ticks, poses=poses)
    # the same poses, each arriving one frame late and shuffled in pairs
    b = FusedPrior(WheelCalibration().with_errors(1.02, 1.0), T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    late = []
    for j in range(0, len(poses) - 1, 2):
        late += [poses[j + 1], poses[j]]
    shifted = [PoseStamped(p.stamp_ns, p.T_frame_child, p.covariance) for p in late]
    events = sorted([(k.stamp_ns, 0, k) for k in ticks], key=lambda e: e[0])
    k, q = 0, 0
    for i in range(0, len(t), 3):
        stamp = int(round(t[i] * 1e9))
        while k < len(events) and events[k][0] <= stamp:
            b.add_wheel_ticks(events[k][2])
            k += 1
        # deliver poses about 50 ms after their time, in swapped order
        while q < len(shifted) and max(shifted[q].stamp_ns, shifted[min(q + 1, len(shifted) - 1)].stamp_ns) + 50_000_000 <= stamp:
            b.add_pose(shifted[q])
            q += 1
        guess = b.predict(stamp)
        b.correct(TrackingResult(stamp, guess, guess, 0.0, 0.0, np.zeros((6, 6)), "lost" if i else "first"))
    assert b.sync.late_count > 0
    assert np.allclose(b.filter.T_world_camera, a.filter.T_world_camera, atol=2e-3)
    assert [p.stamp_ns for p in b.sync.poses] == sorted(p.stamp_ns for p in shifted[:q])
    # the external poses corrected the 2 % scale error
    assert np.linalg.norm(ra[-1][0][:3, 3] - ra[-1][1][:3, 3]) < 0.03


def test_wheel_prior_ignores_vision_and_thesis_prior_forces_every_n():
    t, X, _, ticks = _drive(4.0)
    w = WheelPrior(WheelCalibration(), T_BC, T_BC)
    out = _run_prior(w, t, X, ticks, visual=lambda i, T, g, s: TrackingResult(s, T @ make_T(np.eye(3), [0.5, 0, 0]), g, 1, 0, INFO, "ok"))
    assert np.linalg.norm(out[-1][0][:3, 3] - out[-1][1][:3, 3]) < 1e-3
    th = ThesisPrior(WheelCalibration(), T_BC, T_BC, force_every=4)
    off = make_T(np.eye(3), [0.0, 0.0, 0.01])
    out = _run_prior(th, t, X, ticks, visual=lambda i, T, g, s: TrackingResult(s, T @ off, g, 1, 0, INFO, "ok" if i else "first"))
    # non-forced frames are vision's pose exactly; forced ones differ
    same = [np.allclose(T, G @ off) for T, G in out[1:]]
    assert not all(same) and any(same)
    assert sum(not s for s in same) == pytest.approx(len(same) / 4, abs=2)


def test_gyro_bias_is_estimated_while_standing_still():
    f = FusionFilter(np.eye(4), 0, 0.5)
    rng = np.random.default_rng(4)
    bias = np.array([0.0, 0.0, 0.003])
    for i in range(1, 300):
        f.predict_wheels(i * 10_000_000, 0.0, 0.0, (bias + rng.normal(0, 2.4e-4 * 10, 3)) * 0.01)
    assert f.gyro_bias[2] == pytest.approx(0.003, abs=4e-4)


def test_visual_floor_keeps_a_dense_alignment_from_looking_exact():
    # a dense alignment's information claims ~0.03 mm; the floor (5 mm) is what the tracker achieves
    huge = np.diag([1e10] * 6)  # every direction equally constrained
    delta_of = lambda f: np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera @ make_T(np.eye(3), [0, 0, 0.004])
    sigma_after = {}
    for floor in (0.0, 0.005):
        f = FusionFilter(np.eye(4), 0, 0.5, T_BC)
        f = f.with_config(visual_floor_m=floor, visual_floor_rad=0.0 if floor == 0.0 else 0.002)
        f.predict_constant_velocity(100_000_000)
        assert f.update_relative_camera(delta_of(f), huge).accepted
        fwd = T_BC[:3, 2]
        sigma_after[floor] = math.sqrt(fwd @ f.P[:3, :3] @ fwd)
    assert sigma_after[0.0] < 3e-4  # the information alone (plus the reference's own 0.1 mm)
    assert 0.003 < sigma_after[0.005] < 0.006  # about the floor: the prediction alone is far less certain


def test_weakly_constrained_direction_gets_a_larger_model_error():
    # camera z constrained by 3 % of the strongest direction's information (a corridor's axis
    # with a door recess in view): kept, but trusted less than the same direction at full share
    sigma = {}
    for share in (1.0, 0.03):
        # the same floor for every direction and for the weak translation's model error
        f = FusionFilter(np.eye(4), 0, 0.5, T_BC).with_config(visual_floor_m=0.005, visual_weak_floor_m=0.005)
        f.predict_constant_velocity(100_000_000)
        info = np.diag([1e10] * 6)
        info[2, 2] = 1e10 * share
        delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera
        assert f.update_relative_camera(delta, info).accepted
        fwd = T_BC[:3, 2]
        sigma[share] = math.sqrt(fwd @ f.P[:3, :3] @ fwd)
    ratio = sigma[0.03] / sigma[1.0]
    # the floor's std scaled by share_ref / share, as the direction's floor and again as the weak
    # translation's model error (at most sqrt(2) times that together)
    assert 4.0 < ratio < (0.25 / 0.03) * math.sqrt(2.0) * 1.05


def test_direction_far_weaker_than_the_strongest_is_not_used():
    f = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    f.predict_constant_velocity(100_000_000)
    info = INFO.copy()
    info[2, 2] = INFO.max() * 0.01  # camera z: 1 % of the strongest direction (a corridor's axis)
    delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera
    rep = f.update_relative_camera(delta, info)
    assert rep.accepted and rep.dof == 5


def test_replayed_visual_update_is_not_gated_again():
    f = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    f.predict_constant_velocity(10_000_000)
    far = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera @ make_T(np.eye(3), [0.0, 0.0, 1.0])
    assert not f.with_config().update_relative_camera(far, INFO).accepted
    assert f.update_relative_camera(far, INFO, gate=False).accepted


def test_thesis_prior_holds_height_while_vision_is_lost():
    t, X, _, ticks = _drive(4.0)
    th = ThesisPrior(WheelCalibration(), T_BC, T_BC, force_every=2)

    def visual(i, T, g, s):
        if i == 0:
            return TrackingResult(s, T, g, 1, 0, INFO, "first")
        if i < 10:
            return TrackingResult(s, T, g, 1, 0, INFO, "ok")
        # lost, with a guess that climbs 5 cm a frame
        return TrackingResult(s, g @ make_T(np.eye(3), [0.0, -0.05 * i, 0.0]), g @ make_T(np.eye(3), [0.0, -0.05 * i, 0.0]), 0, 0, np.zeros((6, 6)), "lost")

    out = _run_prior(th, t, X, ticks, visual=visual)
    assert th.counters.tracking_lost > 0
    assert abs(out[-1][0][2, 3] - out[-1][1][2, 3]) < 1e-6


def test_flat_floor_pulls_height_and_tilt_back_to_the_ground_plane():
    T0 = make_T(so3_exp(np.array([0.02, -0.03, 0.4])), [1.0, 2.0, 0.08])
    f = FusionFilter(T0, 0, 0.5)
    f.x.P[0:6, 0:6] = np.eye(6) * 0.01  # an uncertain pose, as after a long drive
    before = f.P.copy()
    for _ in range(5):
        assert f.update_ground(0.0).accepted
    T = f.T_world_base
    assert abs(T[2, 3]) < 0.01  # height back on the floor
    assert np.linalg.norm(T[:2, 2]) < 0.005  # base z axis vertical again
    yaw0 = math.atan2(T0[1, 0], T0[0, 0])
    assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(yaw0, abs=0.02)  # heading not touched much
    assert np.allclose(T[:2, 3], [1.0, 2.0], atol=0.02)
    assert f.P[2, 2] < before[2, 2] and _is_spd(f.P)


def _corridor_information(axis_share: float) -> np.ndarray:
    """Point-to-plane information of a camera looking down a corridor (optical z along its axis):
    walls (normals +-x), floor and ceiling (+-y) over 1-6 m, and a little of an end wall (z)."""
    rows = []
    for z in np.linspace(1.0, 6.0, 30):
        for n, p in (((1, 0, 0), (-1.0, 0.0, z)), ((-1, 0, 0), (1.0, 0.0, z)), ((0, 1, 0), (0.0, -1.0, z)), ((0, -1, 0), (0.0, 1.5, z))):
            n, p = np.array(n, float), np.array(p, float)
            rows.append(np.concatenate([n, np.cross(p, n)]))
    J = np.array(rows)
    info = J.T @ J / 0.01**2
    end = np.concatenate([[0.0, 0.0, 1.0], np.cross([0.3, 0.2, 6.0], [0.0, 0.0, 1.0])])
    return info + axis_share * info.max() * np.outer(end, end)


def test_a_corridors_axis_moves_the_estimate_little_even_where_rotation_carries_it():
    fwd = T_BC[:3, 2]
    moved = {}
    for weak_share in (0.0, 0.25):
        f = FusionFilter(np.eye(4), 0, 0.5, T_BC).with_config(
            visual_weak_share=weak_share, visual_min_normalised=0.0, visual_floor_m=0.005
        )
        f.predict_constant_velocity(100_000_000)
        before = f.x.p.copy()
        delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera @ make_T(np.eye(3), [0, 0, 0.03])
        rep = f.update_relative_camera(delta, _corridor_information(0.01), gate=False)
        assert rep.accepted
        moved[weak_share] = float(fwd @ (f.x.p - before))
    assert moved[0.0] > 0.02  # trusted as the information says: most of the 3 cm is taken
    assert moved[0.25] < 0.25 * moved[0.0]  # the weak axis is a weak measurement


def test_an_outlier_in_one_direction_is_not_diluted_by_the_others():
    from scipy.stats import chi2

    base = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    base.predict_constant_velocity(100_000_000)
    for dz in np.linspace(0.01, 1.0, 400):
        f = base.with_config()
        delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera @ make_T(np.eye(3), [0, 0, dz])
        rep = f.update_relative_camera(delta, INFO)
        if not rep.accepted:
            break
    assert not rep.accepted and "per-direction" in rep.reason
    # rejected while the six-direction test alone would still have let it through
    assert chi2.ppf(0.9999, 1) < rep.mahalanobis2 < chi2.ppf(0.9999, 6)


def test_visual_increments_cancel_an_offset_of_the_map():
    """A map misplaced against the world (built with drifted poses) moves every tracked pose the
    same way: measured as increments between tracked poses, the offset cancels; measured against
    the integrated reference pose, it pulls the estimate onto the map."""
    t, X, _, ticks = _drive(6.0)
    offset = make_T(np.eye(3), [0.0, 0.015, 0.0])  # the map: 1.5 cm off sideways

    def visual(i, T_gt, guess, stamp):
        return TrackingResult(stamp, offset @ T_gt if i else T_gt, guess, 0.9, 0.01, INFO, "ok" if i else "first")

    errors = {}
    for increments in (False, True):
        prior = FusedPrior(WheelCalibration(), T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False,
                           visual_increments=increments)
        T_est, T_gt = _run_prior(prior, t, X, ticks, visual)[-1]
        errors[increments] = float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))
    assert errors[True] < 0.001 < 0.006 < errors[False]


def _heading_run(clones: int, anchored: bool, seconds: float = 60.0):
    """Turning back and forth in front of a wall mapped from the start pose (keyframe 0), gyro
    biased by 2 mrad/s; tracking against that map is off by 1 mm / 0.5 mrad per frame, a new
    keyframe every second."""
    from slam.fusion import FusionConfig

    f = FusionFilter(np.eye(4), 0, 0.5, T_BC, config=FusionConfig(map_keyframe_clones=clones, map_offset_relax_m=0.0))
    rng = np.random.default_rng(5)
    bias, dt, yaw, t = 0.002, 0.01, 0.0, 0
    for i in range(int(seconds / dt)):
        w = 0.3 * math.sin(2 * math.pi * i * dt / 10.0)
        yaw += w * dt
        t += int(dt * 1e9)
        f.predict_constant_velocity(t, np.array([0.0, 0.0, w * dt + bias * dt]) + rng.normal(0, 2.4e-4 * math.sqrt(dt), 3))
        if i % 100 == 99:
            T_true = make_T(so3_exp([0.0, 0.0, yaw]), [0.0, 0.0, 0.0]) @ T_BC
            T_true = T_true @ make_T(so3_exp(rng.normal(0, 5e-4, 3)), rng.normal(0, 1e-3, 3))
            delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ T_true
            assert f.update_relative_camera(delta, INFO, anchors={0: 1.0} if anchored else None).accepted
            f.set_reference(i // 100 + 1)
    yaw_est = math.atan2(f.x.R[1, 0], f.x.R[0, 0])
    return abs(yaw_est - yaw), abs(f.gyro_bias[2] - bias)


def test_a_map_anchored_at_the_start_pins_the_heading_and_the_gyro_bias():
    """With the wall's keyframe cloned, tracking against it measures the heading against the start
    over the whole minute, and the gyro bias follows from it; measured only from the newest
    keyframe, each frame says no more than the last second's turn."""
    yaw_rel, bias_rel = _heading_run(1, anchored=False)
    yaw_anc, bias_anc = _heading_run(8, anchored=True)
    assert bias_anc < 0.5 * bias_rel and bias_anc < 2e-5
    assert yaw_anc < 3 * 5e-4 and yaw_rel < 3 * 5e-4  # both within the last frames' tracking error


def test_clone_slots_replace_the_one_seen_longest_ago():
    from slam.fusion import FusionConfig

    f = FusionFilter(np.eye(4), 0, 0.5, T_BC, config=FusionConfig(map_keyframe_clones=3))
    assert f.clone_ids == [0, -1, -1]
    t = 0
    for kid in (1, 2):
        t += 10_000_000
        f.predict_constant_velocity(t)
        f.set_reference(kid)
    assert f.clone_ids == [0, 1, 2]
    t += 10_000_000
    f.predict_constant_velocity(t)
    delta = np.linalg.inv(make_T(f.x.Rc, f.x.pc) @ T_BC) @ f.T_world_camera
    f.update_relative_camera(delta, INFO, anchors={0: 0.7, 2: 0.3})  # keyframes 0 and 2 are in view
    f.set_reference(3)
    assert f.clone_ids == [0, 3, 2]  # 1 was seen longest ago
    assert _is_spd(f.P)


def test_a_scale_correction_far_from_the_start_moves_the_estimate_not_the_map():
    """20 m of wheels that overcount by 1 %, then vision measures the last half metre: the wheel
    scale drops, and with it the estimate of everything driven since the start, by centimetres.
    The map those 20 m built stays where it is, so the pose a frame is integrated with moves only
    by the half metre's correction; the offset relaxes once the rig has driven on."""
    f = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    t, step = 0, 0.005

    def drive(metres: float) -> None:
        nonlocal t
        for _ in range(int(round(metres / step))):
            t += 10_000_000
            f.predict_wheels(t, step, step)
            f.relax_map_offset()

    drive(20.0)
    f.set_reference()
    T_ref_map = make_T(f.x.Rc, f.x.pc) @ T_BC
    drive(0.5)
    Tw0, Tm0 = f.T_world_camera, f.T_map_camera
    assert np.allclose(Tw0, Tm0)
    # the camera (looking along the base's x) really moved 0.5 m / 1.01 since the reference
    delta = make_T(np.eye(3), [0.0, 0.0, 0.5 / 1.01])
    assert f.update_relative_camera(delta, INFO, gate=False).accepted
    Tw1, Tm1 = f.T_world_camera, f.T_map_camera
    assert f.wheel_scale < 0.999
    assert np.linalg.norm(Tw1[:3, 3] - Tw0[:3, 3]) > 0.02  # the estimate: 20 m times the scale's change
    assert np.linalg.norm(Tm1[:3, 3] - Tm0[:3, 3]) < 0.006  # the map's frame: the half metre's share
    assert np.allclose((np.linalg.inv(T_ref_map) @ Tm1)[2, 3], 0.5 / 1.01, atol=0.003)
    f.set_reference()
    assert np.allclose(make_T(f.x.Rc, f.x.pc) @ T_BC, Tm1)  # the new keyframe sits where it is integrated
    offset = np.linalg.norm(f.T_map_camera[:3, 3] - f.T_world_camera[:3, 3])
    drive(3.0 * f.cfg.map_offset_relax_m)
    assert np.linalg.norm(f.T_map_camera[:3, 3] - f.T_world_camera[:3, 3]) < 0.06 * offset  # e^-3


def test_a_keyframe_refiltered_after_late_ticks_keeps_the_pose_it_was_integrated_with():
    """Ticks arrive just after each frame, so every frame is re-filtered once they do; the map
    holds each keyframe at the pose returned for it then, and so must the reference clone."""
    t, X, _, ticks = _drive(4.0)
    prior = FusedPrior(WheelCalibration().with_errors(1.01, 1.0), T_BC, T_world_camera0=T_BC, use_gyro=False, use_accel=False)
    rng = np.random.default_rng(3)
    k, returned = 0, None
    for i in range(0, len(t), 3):
        stamp = int(round(t[i] * 1e9))
        while k < len(ticks) and ticks[k].stamp_ns < stamp:  # the tick at the frame's own time comes late
            prior.add_wheel_ticks(ticks[k])
            k += 1
        guess = prior.predict(stamp)
        if returned is not None:
            f = prior.filter
            assert np.allclose(make_T(f.x.Rc, f.x.pc) @ T_BC, returned, atol=1e-9)
        T_gt = _T_world_base(X[i]) @ T_BC
        T = T_gt @ make_T(so3_exp(rng.normal(0, 0.0005, 3)), rng.normal(0, 0.001, 3))
        returned = prior.correct(TrackingResult(stamp, T, guess, 0.9, 0.01, INFO, "ok" if i else "first"))


def _numerical_wheel_jacobians(f, s, k, bg, dl, dr, gyro, dt, wgt, eps=1e-6):
    """Central differences of the wheel increment w.r.t. s, k, bg and the nine noises."""
    def inc(s_, k_, bg_, n_):
        return f._wheel_increment(s_, k_, bg_, dl, dr, gyro, dt, wgt, n_)

    n0 = np.zeros(9)
    Js = (inc(s + eps, k, bg, n0) - inc(s - eps, k, bg, n0)) / (2 * eps)
    Jk = (inc(s, k + eps, bg, n0) - inc(s, k - eps, bg, n0)) / (2 * eps)
    E3, E9 = np.eye(3) * eps, np.eye(9) * eps
    Jbg = np.column_stack([(inc(s, k, bg + E3[i], n0) - inc(s, k, bg - E3[i], n0)) / (2 * eps) for i in range(3)])
    Jn = np.column_stack([(inc(s, k, bg, E9[i]) - inc(s, k, bg, -E9[i])) / (2 * eps) for i in range(9)])
    return Js, Jk, Jbg, Jn


@settings(max_examples=60, deadline=None)
@given(
    s=st.floats(0.9, 1.1), k=st.floats(0.9, 1.1), dl=st.floats(-0.02, 0.02), dr=st.floats(-0.02, 0.02),
    bg=st.tuples(*[st.floats(-0.02, 0.02)] * 3), gyro=st.one_of(st.none(), st.tuples(*[st.floats(-0.05, 0.05)] * 3)),
    dt=st.floats(0.002, 0.05),
)
def test_analytic_wheel_jacobians_match_central_differences(s, k, dl, dr, bg, gyro, dt):
    """The wheel step's Jacobians w.r.t. scale, track, gyro bias and the noises, written out, agree
    with central differences of the increment (step 1e-6, error of order 1e-12) to 1e-8 absolute plus
    1e-6 of the entry; the increment is at most a few centimetres and radians, its Jacobians O(1)."""
    f = FusionFilter(np.eye(4), 0, 0.4)
    bg = np.array(bg)
    g = None if gyro is None else np.array(gyro)
    wgt = 0.0 if g is None else 0.7
    f0 = f._wheel_increment(s, k, bg, dl, dr, g, dt, wgt, np.zeros(9))
    analytic = f._wheel_jacobians(s, k, dl, dr, g is not None, dt, wgt, f0)
    numerical = _numerical_wheel_jacobians(f, s, k, bg, dl, dr, g, dt, wgt)
    for name, a, n in zip(("s", "k", "bg", "noise"), analytic, numerical):
        assert np.allclose(a, n, rtol=1e-6, atol=1e-8), (name, a, n)


def test_a_filter_with_changed_settings_uses_their_covariances_not_the_cached_ones():
    """The measurement covariances a configuration fixes are built once per configuration; a filter
    given other settings after it was used (``with_config``, as the service's live settings do) must
    update like one built with them from the start."""
    from slam.fusion import FusionConfig

    used = FusionFilter(np.eye(4), 0, 0.5, T_BC)
    used.update_ground(0.0)  # builds the constants of the default settings
    delta = make_T(so3_exp([0.0, 0.002, 0.0]), [0.003, 0.0, 0.004])
    changes = dict(ground_height_sigma_m=0.05, visual_floor_m=0.01, visual_floor_rad=0.01)
    changed = used.with_config(**changes)
    fresh = FusionFilter(np.eye(4), 0, 0.5, T_BC, config=FusionConfig(**changes))
    fresh.x = used.x.copy()
    for f in (changed, fresh, used):
        f.predict_constant_velocity(100_000_000)
        f.x.p[2] += 0.01
        assert f.update_ground(0.0).accepted
        assert f.update_relative_camera(delta, np.diag([1e8] * 6)).accepted
    assert np.allclose(changed.P, fresh.P, rtol=0, atol=1e-15)
    assert not np.allclose(changed.P, used.P, rtol=1e-3)  # the defaults give another covariance
