"""Evaluation math: association, Umeyama alignment, ATE and RPE, checked by properties and against evo."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from slam.evaluation import (
    Alignment,
    ErrorStatistics,
    EvaluationError,
    associate,
    associate_indices,
    ate,
    rpe,
    rpe_pairs,
    umeyama_alignment,
)
from slam.evaluation import _nearest, _seconds
from slam.trajectory_io import Trajectory, read_tum

EVO_TOL_M = 1e-6
STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def data_dir() -> Path:
    """The shared sensor data: ``$FUSEMAP_DATA`` or ``../shared/data`` next to the repository."""
    root = Path(os.environ.get("FUSEMAP_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"shared data folder not found at {root}; set FUSEMAP_DATA to run this test")
    return root


def fr1_xyz_paths() -> tuple[Path, Path]:
    d = data_dir() / "trajectories"
    gt, est = d / "freiburg1_xyz-groundtruth.txt", d / "freiburg1_xyz-rgbdslam.txt"
    if not (gt.is_file() and est.is_file()):
        pytest.skip(f"{d} lacks the freiburg1_xyz trajectories; set FUSEMAP_DATA to the full data folder")
    return gt, est


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def wobbly_trajectory(n: int = 120, seed: int = 0, rate_hz: float = 30.0) -> Trajectory:
    """A smooth 3-D path with rotating orientation, sampled at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    xyz = np.stack([np.sin(t), 0.5 * np.cos(1.3 * t), 0.2 * t], axis=1) + rng.normal(scale=1e-3, size=(n, 3))
    rot = Rotation.from_rotvec(np.stack([0.3 * np.sin(t), 0.2 * t, 0.1 * np.cos(2 * t)], axis=1))
    stamps = 1_000_000_000 + np.round(t * 1e9).astype(np.int64)
    return Trajectory.from_positions_quaternions(stamps, xyz, rot.as_quat())


def noisy(traj: Trajectory, sigma_m: float, seed: int = 1) -> Trajectory:
    rng = np.random.default_rng(seed)
    poses = np.array(traj.poses)
    poses[:, :3, 3] += rng.normal(scale=sigma_m, size=(len(traj), 3))
    return Trajectory(traj.stamps_ns, poses)


# -- statistics and association -------------------------------------------------------------------


def test_error_statistics_of_known_values() -> None:
    s = ErrorStatistics.of([3.0, 4.0, 0.0, 5.0])
    assert s.n == 4
    assert s.rmse == pytest.approx(np.sqrt(50 / 4))
    assert (s.mean, s.median, s.min, s.max, s.sse) == (3.0, 3.5, 0.0, 5.0, 50.0)
    assert s.std == pytest.approx(np.sqrt(((np.array([3, 4, 0, 5]) - 3.0) ** 2).mean()))
    with pytest.raises(EvaluationError):
        ErrorStatistics.of([])


def test_associate_nearest_within_max_diff_and_offset() -> None:
    poses10 = np.tile(np.eye(4), (10, 1, 1))
    ref = Trajectory(np.arange(10, dtype=np.int64) * 10_000_000, poses10)  # 100 Hz
    est_stamps = np.array([4_000_000, 21_000_000, 55_000_000, 200_000_000], dtype=np.int64)
    est = Trajectory(est_stamps, np.tile(np.eye(4), (4, 1, 1)))
    ref_idx, est_idx = associate_indices(ref, est, max_diff_s=0.005)
    # 4 ms -> 0 ms, 21 -> 20, 55 is a tie between 50 and 60: the earlier wins; 200 is too far from 90.
    assert ref_idx.tolist() == [0, 2, 5]
    assert est_idx.tolist() == [0, 1, 2]
    ref_idx, est_idx = associate_indices(ref, est, max_diff_s=0.002, offset_s=-0.001)
    assert list(zip(ref_idx.tolist(), est_idx.tolist())) == [(2, 1)]
    assert associate_indices(ref, est, max_diff_s=0.004)[0].tolist() == [0, 2]
    ref_m, est_m = associate(ref, est, max_diff_s=0.005)
    assert len(ref_m) == len(est_m) == 3
    assert est_m.stamps_ns.tolist() == [4_000_000, 21_000_000, 55_000_000]
    with pytest.raises(EvaluationError, match="no stamps of the estimate"):
        associate(ref, est, max_diff_s=0.0001, offset_s=5.0)


def test_associate_walks_the_sparser_trajectory() -> None:
    ref = Trajectory(np.array([0, 100], dtype=np.int64) * 1_000_000, np.tile(np.eye(4), (2, 1, 1)))
    est = Trajectory(np.array([-3, 2, 99], dtype=np.int64) * 1_000_000, np.tile(np.eye(4), (3, 1, 1)))
    ref_idx, est_idx = associate_indices(ref, est, max_diff_s=0.01)
    # each of ref's two poses takes its nearest estimate: 2 ms (not -3 ms) for 0 ms
    assert list(zip(ref_idx.tolist(), est_idx.tolist())) == [(0, 1), (1, 2)]


def test_associate_lets_two_poses_share_a_partner_as_evo_does() -> None:
    sync = pytest.importorskip("evo.core.sync", reason="evo is a test extra: pip install -e .[test]")
    ref = Trajectory(np.array([0, 4, 100], dtype=np.int64) * 1_000_000, np.tile(np.eye(4), (3, 1, 1)))
    est = Trajectory(np.array([2, 50, 60, 99], dtype=np.int64) * 1_000_000, np.tile(np.eye(4), (4, 1, 1)))
    ref_idx, est_idx = associate_indices(ref, est, max_diff_s=0.01)
    assert list(zip(ref_idx.tolist(), est_idx.tolist())) == [(0, 0), (1, 0), (2, 3)]
    a, b = sync.matching_time_indices(ref.stamps_s, est.stamps_s, 0.01)
    assert (list(a), list(b)) == (ref_idx.tolist(), est_idx.tolist())


@settings(max_examples=200, deadline=None)
@given(
    short=st.lists(st.integers(-20, 80), min_size=1, max_size=12),
    long=st.lists(st.integers(0, 60), min_size=1, max_size=12),
)
def test_association_is_evos_with_repeated_and_tied_stamps(short: list[int], long: list[int]) -> None:
    """Every choice evo's ``matching_time_indices`` makes, ties and repeated stamps included."""
    sync = pytest.importorskip("evo.core.sync", reason="evo is a test extra: pip install -e .[test]")
    base = 1_305_031_102 * 1_000_000_000  # a TUM-sized stamp, where float seconds round
    s = np.sort(np.array(short, dtype=np.int64)) * 1_000_000 + base
    g = np.sort(np.array(long, dtype=np.int64)) * 1_000_000 + base
    s_s, g_s = _seconds(s), _seconds(g)
    mine = _nearest(s_s, g_s, 0.01)
    a, b = sync.matching_time_indices(s_s, g_s, 0.01)
    assert (mine[0].tolist(), mine[1].tolist()) == (list(a), list(b))


# -- Umeyama alignment ----------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**32 - 1), with_scale=st.booleans())
def test_umeyama_recovers_a_known_transform(seed: int, with_scale: bool) -> None:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(50, 3)) * 2.0
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(size=3) * 5.0
    s = float(rng.uniform(0.2, 5.0)) if with_scale else 1.0
    target = s * points @ R.T + t
    found = umeyama_alignment(points, target, with_scale=with_scale)
    np.testing.assert_allclose(found.rotation, R, atol=1e-9)
    np.testing.assert_allclose(found.translation, t, atol=1e-8)
    assert found.scale == pytest.approx(s, rel=1e-9)
    assert np.linalg.det(found.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(found.apply_points(points), target, atol=1e-8)


def test_umeyama_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(5)
    points = rng.normal(size=(30, 3))
    mirrored = points * np.array([1.0, 1.0, -1.0])
    found = umeyama_alignment(points, mirrored)
    assert np.linalg.det(found.rotation) == pytest.approx(1.0)


def test_umeyama_rejects_degenerate_points() -> None:
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(EvaluationError, match="on a line"):
        umeyama_alignment(line, line + 1.0)
    with pytest.raises(EvaluationError, match="at least 3"):
        umeyama_alignment(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(EvaluationError, match="equal size"):
        umeyama_alignment(np.zeros((5, 3)), np.zeros((4, 3)))


def test_alignment_apply_keeps_poses_rigid_and_input_untouched() -> None:
    traj = wobbly_trajectory(20)
    before = traj.poses.copy()
    a = Alignment(Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix(), np.array([1.0, 2.0, 3.0]), 2.5)
    out = a.apply(traj)
    np.testing.assert_array_equal(traj.poses, before)
    R = out.poses[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(out.positions, a.apply_points(traj.positions))
    np.testing.assert_allclose(a.matrix[:3, :3], 2.5 * a.rotation)


# -- ATE ------------------------------------------------------------------------------------------


def test_ate_of_a_rigidly_moved_copy_is_zero_after_alignment() -> None:
    ref = wobbly_trajectory()
    T = se3(Rotation.from_rotvec([0.4, -1.0, 2.0]).as_matrix(), np.array([3.0, -2.0, 0.5]))
    est = ref.transformed(T)
    aligned = ate(ref, est)
    assert aligned.n == len(ref)
    assert aligned.rmse < 1e-9 and aligned.max < 1e-9
    np.testing.assert_allclose(aligned.T_ref_est, np.linalg.inv(T), atol=1e-9)
    unaligned = ate(ref, est, align=False)
    assert unaligned.rmse > 1.0


def test_ate_with_scale_correction_undoes_a_scaled_copy() -> None:
    ref = wobbly_trajectory()
    poses = np.array(ref.poses)
    poses[:, :3, 3] *= 0.4
    est = Trajectory(ref.stamps_ns, poses).transformed(se3(Rotation.from_rotvec([0, 0, 1.0]).as_matrix(), np.ones(3)))
    assert ate(ref, est).rmse > 0.05
    fixed = ate(ref, est, correct_scale=True)
    assert fixed.rmse < 1e-9
    assert fixed.alignment.scale == pytest.approx(2.5)


def test_ate_of_noise_matches_the_noise_and_inputs_are_untouched() -> None:
    ref = wobbly_trajectory(600)
    est = noisy(ref, sigma_m=0.01)
    ref_before, est_before = ref.poses.copy(), est.poses.copy()
    result = ate(ref, est, align=False)
    np.testing.assert_allclose(result.errors, np.linalg.norm(est.positions - ref.positions, axis=1))
    assert result.rmse == pytest.approx(0.01 * np.sqrt(3), rel=0.1)
    np.testing.assert_array_equal(ref.poses, ref_before)
    np.testing.assert_array_equal(est.poses, est_before)


# -- RPE ------------------------------------------------------------------------------------------


def test_rpe_is_invariant_to_a_rigid_change_of_frame() -> None:
    ref = wobbly_trajectory()
    est = noisy(ref, 0.005)
    moved = est.transformed(se3(Rotation.from_rotvec([1.0, 0.5, -0.2]).as_matrix(), np.array([10.0, 0, 0])))
    a, b = rpe(ref, est), rpe(ref, moved)
    np.testing.assert_allclose(a.errors, b.errors, atol=1e-10)
    np.testing.assert_allclose(a.rotation_errors_deg, b.rotation_errors_deg, atol=1e-8)
    assert rpe(ref, ref.transformed(se3(np.eye(3), np.array([1.0, 2, 3])))).max < 1e-12


def test_rpe_of_a_known_drift() -> None:
    # Straight line with 0.10 m steps; the estimate makes 0.11 m steps and turns 1 degree per step about its x axis.
    n = 30
    stamps = np.arange(n, dtype=np.int64) * 100_000_000
    ref = Trajectory.from_positions_quaternions(stamps, np.outer(np.arange(n) * 0.10, [1, 0, 0]), np.tile([0, 0, 0, 1.0], (n, 1)))
    q = Rotation.from_rotvec(np.outer(np.radians(np.arange(n)), [1, 0, 0])).as_quat()
    est = Trajectory.from_positions_quaternions(stamps, np.outer(np.arange(n) * 0.11, [1, 0, 0]), q)
    result = rpe(ref, est)
    assert result.n == n - 1
    np.testing.assert_allclose(result.errors, 0.01, atol=1e-12)
    np.testing.assert_allclose(result.rotation_errors_deg, 1.0, atol=1e-9)
    five = rpe(ref, est, delta=5)
    assert five.n == 5  # pairs 0-5, 5-10, ..., 20-25
    np.testing.assert_allclose(five.errors, 0.05, atol=1e-12)
    # 10 frames per second, a pair at every pose; a tight tolerance leaves out the last poses, which lack a partner.
    per_second = rpe(ref, est, delta=1, delta_unit="seconds", rel_tol=0.01)
    assert per_second.pairs.tolist() == [[i, i + 10] for i in range(n - 10)]
    np.testing.assert_allclose(per_second.errors, 0.1, atol=1e-12)
    per_metre = rpe(ref, est, delta=0.5, delta_unit="meters")  # on the estimate's 0.11 m steps: every 5 frames
    assert per_metre.pairs[:, 1].tolist()[:3] == [5, 10, 15]


def test_rpe_pairs_in_seconds_match_frames_on_uniform_stamps() -> None:
    traj = wobbly_trajectory(90, rate_hz=30.0)
    by_time = rpe_pairs(traj, 0.5, "seconds", rel_tol=0.01)
    by_frames = rpe_pairs(traj, 15, "frames", all_pairs=True)
    np.testing.assert_array_equal(by_time, by_frames)
    chained = rpe_pairs(traj, 0.5, "seconds", all_pairs=False, rel_tol=0.01)
    np.testing.assert_array_equal(chained, rpe_pairs(traj, 15, "frames"))
    # The default 10 % tolerance also accepts the last pose for starts less than 0.05 s short of it.
    loose = rpe_pairs(traj, 0.5, "seconds")
    assert len(loose) == len(by_time) + 1 and loose[-1].tolist() == [75, 89]


def test_rpe_pairs_in_seconds_skip_gaps() -> None:
    stamps = np.array([0, 100, 200, 1000, 1100, 1200], dtype=np.int64) * 1_000_000
    traj = Trajectory(stamps, np.tile(np.eye(4), (6, 1, 1)))
    pairs = rpe_pairs(traj, 0.1, "seconds")
    assert pairs.tolist() == [[0, 1], [1, 2], [3, 4], [4, 5]]


def test_rpe_rejects_bad_deltas() -> None:
    ref = wobbly_trajectory(10)
    with pytest.raises(EvaluationError, match="no pose pairs"):
        rpe(ref, ref, delta=50)
    with pytest.raises(EvaluationError, match="whole number"):
        rpe(ref, ref, delta=1.5)
    with pytest.raises(EvaluationError, match="positive"):
        rpe(ref, ref, delta=0)
    with pytest.raises(EvaluationError, match="delta_unit must be one of"):
        rpe(ref, ref, delta_unit="parsecs")  # type: ignore[arg-type]


# -- agreement with evo on real data --------------------------------------------------------------


@pytest.fixture(scope="module")
def fr1_xyz():
    """Our trajectories, and evo's (already associated the way evo_ape/evo_rpe do)."""
    file_interface = pytest.importorskip("evo.tools.file_interface", reason="evo is a test extra: pip install -e .[test]")
    sync = pytest.importorskip("evo.core.sync")
    gt, est = fr1_xyz_paths()
    evo_ref = file_interface.read_tum_trajectory_file(str(gt))
    evo_est = file_interface.read_tum_trajectory_file(str(est))
    evo_ref, evo_est = sync.associate_trajectories(evo_ref, evo_est, max_diff=0.01)
    return read_tum(gt), read_tum(est), evo_ref, evo_est


def _assert_stats_agree(ours, theirs: dict[str, float], n: int) -> None:
    assert ours.n == n
    for key in STAT_KEYS:
        tol = EVO_TOL_M * max(1.0, abs(theirs[key])) if key == "sse" else EVO_TOL_M
        assert getattr(ours, key) == pytest.approx(theirs[key], abs=tol), key


def test_association_matches_evo(fr1_xyz) -> None:
    ref, est, evo_ref, evo_est = fr1_xyz
    ref_m, est_m = associate(ref, est, max_diff_s=0.01)
    assert len(ref_m) == evo_ref.num_poses == 785
    np.testing.assert_allclose(ref_m.stamps_s, evo_ref.timestamps, rtol=0, atol=1e-6)
    np.testing.assert_allclose(est_m.stamps_s, evo_est.timestamps, rtol=0, atol=1e-6)


@pytest.mark.parametrize(("align", "correct_scale"), [(True, False), (False, False), (True, True)])
def test_ate_matches_evo(fr1_xyz, align: bool, correct_scale: bool) -> None:
    metrics = pytest.importorskip("evo.core.metrics")
    ref, est, evo_ref, evo_est = fr1_xyz
    aligned = copy.deepcopy(evo_est)
    if align:
        aligned.align(evo_ref, correct_scale=correct_scale)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((evo_ref, aligned))
    ours = ate(ref, est, align=align, correct_scale=correct_scale, max_diff_s=0.01)
    _assert_stats_agree(ours, ape.get_all_statistics(), evo_ref.num_poses)
    np.testing.assert_allclose(ours.errors, ape.error, rtol=0, atol=EVO_TOL_M)


@pytest.mark.parametrize(
    ("delta", "unit"),
    [(1, "frames"), (5, "frames"), (0.2, "meters")],
)
def test_rpe_matches_evo(fr1_xyz, delta: float, unit: str) -> None:
    metrics = pytest.importorskip("evo.core.metrics")
    ref, est, evo_ref, evo_est = fr1_xyz
    evo_unit = {"frames": metrics.Unit.frames, "meters": metrics.Unit.meters}[unit]
    ours = rpe(ref, est, delta=delta, delta_unit=unit)  # type: ignore[arg-type]

    trans = metrics.RPE(metrics.PoseRelation.translation_part, delta=delta, delta_unit=evo_unit, all_pairs=False)
    trans.process_data((evo_ref, evo_est))
    _assert_stats_agree(ours, trans.get_all_statistics(), len(trans.error))
    np.testing.assert_allclose(ours.errors, trans.error, rtol=0, atol=EVO_TOL_M)

    rot = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=delta, delta_unit=evo_unit, all_pairs=False)
    rot.process_data((evo_ref, evo_est))
    np.testing.assert_allclose(ours.rotation_errors_deg, rot.error, rtol=0, atol=1e-6)
    assert ours.rotation.rmse == pytest.approx(rot.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)


def test_rpe_per_second_on_real_data(fr1_xyz) -> None:
    ref, est, *_ = fr1_xyz
    result = rpe(ref, est, delta=1, delta_unit="seconds")
    ref_m, est_m = associate(ref, est)
    gaps_s = (est_m.stamps_ns[result.pairs[:, 1]] - est_m.stamps_ns[result.pairs[:, 0]]) / 1e9
    assert np.all(np.abs(gaps_s - 1.0) <= 0.1)
    assert result.n > 0.9 * (len(est_m) - 30 * 1)  # about one pair per pose but the last second
    # Independent per-pair computation of the translational error.
    i, j = result.pairs[0]
    Q = np.linalg.inv(ref_m.poses[i]) @ ref_m.poses[j]
    P = np.linalg.inv(est_m.poses[i]) @ est_m.poses[j]
    assert result.errors[0] == pytest.approx(np.linalg.norm((np.linalg.inv(Q) @ P)[:3, 3]), abs=1e-12)


# -- repeated stamps, as the benchmark's own ground-truth files have them -----------------------------


def _with_repeated_stamps(gt: Path, out: Path, every: int = 7) -> int:
    """A copy of a TUM ground truth in which every ``every``-th line is followed by a second line
    with the same stamp and a pose 2 mm and 0.1 deg away (the motion-capture system's doubles)."""
    lines, repeated = [], 0
    rng = np.random.default_rng(3)
    for i, line in enumerate(l for l in gt.read_text().splitlines() if l.strip() and not l.startswith("#")):
        lines.append(line)
        if i % every == 3:
            v = [float(x) for x in line.split()[1:]]
            t = np.array(v[:3]) + rng.normal(scale=0.002, size=3)
            q = (Rotation.from_quat(v[3:]) * Rotation.from_rotvec(rng.normal(size=3) * np.radians(0.1) / np.sqrt(3))).as_quat()
            lines.append(" ".join([line.split()[0], *(f"{x:.6f}" for x in (*t, *q))]))
            repeated += 1
    out.write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")
    return repeated


def test_repeated_ground_truth_stamps_are_read_and_scored_as_evo_does(tmp_path: Path) -> None:
    """``fusemap eval ate`` on a ground truth with repeated stamps equals ``evo_ape tum GT EST -a``."""
    import json
    import shutil
    import subprocess
    import sys

    evo_ape = Path(sys.executable).with_name("evo_ape")
    if not evo_ape.exists():
        evo_ape = Path(shutil.which("evo_ape") or "")
    if not evo_ape.is_file():
        pytest.skip("evo_ape not installed (a test extra: pip install -e .[test])")
    gt_src, est = fr1_xyz_paths()
    gt = tmp_path / "groundtruth.txt"
    assert _with_repeated_stamps(gt_src, gt) > 100
    ref = read_tum(gt)
    assert (np.diff(ref.stamps_ns) == 0).sum() > 100  # read, repeats kept
    fusemap = Path(sys.executable).with_name("fusemap")
    ours = json.loads(subprocess.run([str(fusemap), "eval", "ate", str(gt), str(est), "--json"],
                                     check=True, capture_output=True, text=True).stdout)
    r = subprocess.run([str(evo_ape), "tum", str(gt), str(est), "-a"], check=True, capture_output=True, text=True)
    theirs = {l.split()[0]: float(l.split()[1]) for l in r.stdout.splitlines() if len(l.split()) == 2
              and l.split()[0] in ("rmse", "mean", "max")}
    for key in ("rmse", "mean", "max"):
        assert ours[key] == pytest.approx(theirs[key], abs=1e-6), key
    # the same for the estimate walking the ground truth (a ground truth sparser than the estimate)
    sparse = tmp_path / "sparse_gt.txt"
    kept = [l for l in gt.read_text().splitlines() if not l.startswith("#")][::40]
    sparse.write_text("\n".join(kept) + "\n")
    a = ate(read_tum(sparse), read_tum(est)).rmse
    r = subprocess.run([str(evo_ape), "tum", str(sparse), str(est), "-a"], check=True, capture_output=True, text=True)
    assert a == pytest.approx(float(next(l.split()[1] for l in r.stdout.splitlines() if l.strip().startswith("rmse"))), abs=1e-6)
