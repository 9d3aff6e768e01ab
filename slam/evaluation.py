"""Trajectory evaluation: time association, Umeyama alignment, ATE and RPE.

The definitions follow the TUM RGB-D benchmark (Sturm et al., IROS 2012) and
give the same numbers as evo's ``evo_ape`` / ``evo_rpe`` for the options they
share (translation part, metres):

* :func:`associate` pairs poses by nearest time stamp within ``max_diff_s``.
* :func:`umeyama_alignment` is the least-squares rigid (or similarity)
  transform between two point sets (Umeyama, PAMI 1991).
* :func:`ate` is the absolute trajectory error: the distance between each
  reference position and the (aligned) estimated position at the same time.
* :func:`rpe` is the relative pose error: for pose pairs ``(i, j)`` a fixed
  ``delta`` apart, the error of the estimated motion ``P_i^-1 P_j`` against
  the reference motion ``Q_i^-1 Q_j``, i.e. ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``.

Every function is pure: inputs are never modified, results are new objects.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from decimal import Decimal
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from slam.trajectory_io import Trajectory
from slam.types import SlamError

DeltaUnit = Literal["frames", "seconds", "meters"]
DELTA_UNITS: tuple[str, ...] = ("frames", "seconds", "meters")


class EvaluationError(SlamError, ValueError):
    """Two trajectories could not be compared as asked."""


# -- statistics -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorStatistics:
    """Summary of a set of non-negative errors (population standard deviation)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    n: int

    @classmethod
    def of(cls, errors: npt.ArrayLike) -> "ErrorStatistics":
        e = np.asarray(errors, dtype=np.float64).ravel()
        if e.size == 0:
            raise EvaluationError("no errors to summarise")
        sq = e * e
        return cls(
            rmse=float(np.sqrt(sq.mean())),
            mean=float(e.mean()),
            median=float(np.median(e)),
            std=float(e.std()),
            min=float(e.min()),
            max=float(e.max()),
            sse=float(sq.sum()),
            n=int(e.size),
        )

    def statistics(self) -> "ErrorStatistics":
        """The summary alone (results that extend it carry per-pose arrays too)."""
        return ErrorStatistics(*(getattr(self, f.name) for f in fields(ErrorStatistics)))

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self.statistics())


# -- association ----------------------------------------------------------------------------------


def _seconds(stamps_ns: np.ndarray) -> npt.NDArray[np.float64]:
    """Stamps as float seconds, each the double nearest its exact value: the number evo reads from
    the same text (the association below compares differences of these, as evo does)."""
    return np.array([float(Decimal(int(t)).scaleb(-9)) for t in stamps_ns], dtype=np.float64)


def _nearest(short_s: np.ndarray, long_s: np.ndarray, max_diff_s: float) -> tuple[np.ndarray, np.ndarray]:
    """For each stamp in ``short_s`` the nearest one in sorted ``long_s`` within ``max_diff_s``
    (float seconds), chosen step by step as evo's ``matching_time_indices`` chooses it.

    Ties go to the earlier stamp, and two short stamps may share a partner. Among repeated long
    stamps, a short stamp below them pairs with the first of them and one at or above them with
    the last (at the very end of ``long_s``, as evo does, one equal to them with the first).
    """
    n = len(long_s)
    if len(short_s) == 0 or n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    in_range = (short_s >= long_s[0] - max_diff_s) & (short_s <= long_s[-1] + max_diff_s)
    upper = np.minimum(np.searchsorted(long_s, short_s, side="right"), n - 1)  # evo clamps to the last
    d_upper = long_s[upper] - short_s  # negative when clamped past the last stamp
    d_lower = np.where(upper > 0, short_s - long_s[np.maximum(upper - 1, 0)], np.inf)
    take_upper = in_range & (d_upper <= max_diff_s) & (d_upper < d_lower)
    take_lower = in_range & ~take_upper & (d_lower <= max_diff_s) & (d_lower <= d_upper)
    keep = np.flatnonzero(take_upper | take_lower)
    best = np.where(take_upper, upper, upper - 1)
    return keep.astype(np.int64), best[keep].astype(np.int64)


def associate_indices(
    ref: Trajectory, est: Trajectory, max_diff_s: float = 0.01, offset_s: float = 0.0
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Indices ``(ref_idx, est_idx)`` of poses matched in time; see :func:`associate`."""
    if not (np.isfinite(max_diff_s) and max_diff_s >= 0):
        raise EvaluationError(f"max_diff_s must be a non-negative number of seconds, got {max_diff_s}")
    if not np.isfinite(offset_s):
        raise EvaluationError(f"offset_s must be a finite number of seconds, got {offset_s}")
    ref_s, est_s = _seconds(ref.stamps_ns), _seconds(est.stamps_ns)
    # Walk the sparser trajectory so none of its poses is lost (on equal length: the estimate);
    # evo shifts the longer one's stamps by the offset.
    if len(est) > len(ref):
        ref_idx, est_idx = _nearest(ref_s, est_s + offset_s, max_diff_s)
    else:
        est_idx, ref_idx = _nearest(est_s, ref_s - offset_s, max_diff_s)
    if len(ref_idx) == 0:
        raise EvaluationError(
            f"no stamps of the estimate ({len(est)} poses) lie within {max_diff_s} s of a reference stamp "
            f"({len(ref)} poses) with time offset {offset_s} s; check that both use the same clock, "
            f"or raise max_diff_s / set offset_s"
        )
    return ref_idx, est_idx


def associate(
    ref: Trajectory, est: Trajectory, max_diff_s: float = 0.01, offset_s: float = 0.0
) -> tuple[Trajectory, Trajectory]:
    """Match poses of ``ref`` and ``est`` by time stamp; returns two trajectories of equal length.

    Each pose of the trajectory with fewer poses is paired with the pose of the
    other whose stamp is nearest (``est`` stamps shifted by ``offset_s``), if
    that is at most ``max_diff_s`` away, as evo associates them: two poses may share a
    partner, and repeated stamps (TUM's ground-truth files have them) are paired like any
    other. Both results keep their own stamps.
    """
    ref_idx, est_idx = associate_indices(ref, est, max_diff_s, offset_s)
    return ref.select(ref_idx), est.select(est_idx)


# -- alignment ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Alignment:
    """A similarity transform ``x -> scale * rotation @ x + translation`` (from estimate to reference frame)."""

    rotation: npt.NDArray[np.float64]  # (3, 3) orthonormal, det +1
    translation: npt.NDArray[np.float64]  # (3,) metres
    scale: float = 1.0

    @classmethod
    def identity(cls) -> "Alignment":
        return cls(np.eye(3), np.zeros(3), 1.0)

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """(4, 4) ``T_ref_est`` as a Sim(3) matrix (top-left block ``scale * rotation``)."""
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T

    def apply_points(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 3) points mapped into the reference frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return self.scale * p @ self.rotation.T + self.translation

    def apply(self, traj: Trajectory) -> Trajectory:
        """The trajectory in the reference frame: positions transformed, orientations rotated.

        With ``scale != 1`` only the positions are scaled, so the poses stay rigid.
        """
        poses = np.array(traj.poses, copy=True)
        poses[:, :3, :3] = self.rotation @ traj.poses[:, :3, :3]
        poses[:, :3, 3] = self.apply_points(traj.poses[:, :3, 3])
        return Trajectory(traj.stamps_ns, poses)


def umeyama_alignment(
    source: npt.ArrayLike, target: npt.ArrayLike, with_scale: bool = False
) -> Alignment:
    """Least-squares ``Alignment`` with ``target ~ scale * R @ source + t`` for (N, 3) point sets.

    SE(3) by default; Sim(3) (the scale estimated too) with ``with_scale``.
    Raises :class:`EvaluationError` when the points do not determine a rotation
    (fewer than three, or all on one line).
    """
    x = np.asarray(source, dtype=np.float64)
    y = np.asarray(target, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape != y.shape:
        raise EvaluationError(f"alignment needs two (N, 3) point sets of equal size, got {x.shape} and {y.shape}")
    if len(x) < 3:
        raise EvaluationError(f"alignment needs at least 3 matched positions, got {len(x)}")
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mu_x, y - mu_y
    var_x = float((xc * xc).sum(axis=1).mean())
    cov = yc.T @ xc / len(x)
    U, d, Vt = np.linalg.svd(cov)
    if var_x <= 0.0 or d[1] <= 1e-12 * max(d[0], 1e-300):
        raise EvaluationError(
            "the matched positions lie on a line or a point, so no rotation aligns them; "
            "evaluate a longer stretch of trajectory or pass align=False"
        )
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float((d * np.diag(S)).sum() / var_x) if with_scale else 1.0
    t = mu_y - s * R @ mu_x
    return Alignment(R, t, s)


def _alignment(ref: Trajectory, est: Trajectory, align: bool, correct_scale: bool) -> Alignment:
    if not align and not correct_scale:
        return Alignment.identity()
    found = umeyama_alignment(est.poses[:, :3, 3], ref.poses[:, :3, 3], with_scale=correct_scale)
    if not align:  # scale only, about the origin
        return Alignment(np.eye(3), np.zeros(3), found.scale)
    return found


# -- absolute trajectory error --------------------------------------------------------------------


@dataclass(frozen=True)
class AteResult(ErrorStatistics):
    """Absolute trajectory error, translation part, metres.

    errors: (n,) per matched pose; stamps_ns: (n,) the estimate's stamps of those poses.
    alignment: the transform applied to the estimate before comparing (identity if none).
    """

    errors: npt.NDArray[np.float64]
    stamps_ns: npt.NDArray[np.int64]
    alignment: Alignment

    @property
    def T_ref_est(self) -> npt.NDArray[np.float64]:
        return self.alignment.matrix

    def as_dict(self) -> dict[str, object]:
        return {
            **self.statistics().as_dict(),
            "unit": "m",
            "scale": self.alignment.scale,
            "T_ref_est": self.alignment.matrix.tolist(),
        }


def ate(
    ref: Trajectory,
    est: Trajectory,
    align: bool = True,
    correct_scale: bool = False,
    max_diff_s: float = 0.01,
    offset_s: float = 0.0,
) -> AteResult:
    """Absolute trajectory error of ``est`` against ``ref`` (translation part, metres).

    Poses are associated by time, the estimate is aligned to the reference with
    Umeyama's method (``align``; with scale when ``correct_scale``; scale only
    when ``correct_scale`` without ``align``), and the error of each pair is the
    distance between the positions. Same as ``evo_ape tum REF EST [-a] [-s]``.
    """
    ref_m, est_m = associate(ref, est, max_diff_s, offset_s)
    alignment = _alignment(ref_m, est_m, align, correct_scale)
    est_positions = alignment.apply_points(est_m.poses[:, :3, 3])
    errors = np.linalg.norm(ref_m.poses[:, :3, 3] - est_positions, axis=1)
    errors.setflags(write=False)
    stats = ErrorStatistics.of(errors)
    return AteResult(**asdict(stats), errors=errors, stamps_ns=est_m.stamps_ns, alignment=alignment)


# -- relative pose error --------------------------------------------------------------------------


def _pairs_by_frames(n: int, delta: int, all_pairs: bool) -> np.ndarray:
    if all_pairs:
        i = np.arange(max(n - delta, 0))
        return np.stack([i, i + delta], axis=1)
    ids = np.arange(0, n, delta)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def _pairs_by_path(positions: np.ndarray, delta_m: float, tol_m: float, all_pairs: bool) -> np.ndarray:
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    if all_pairs:
        travelled = np.concatenate([[0.0], np.cumsum(steps)])
        pairs = []
        for i in range(len(positions) - 1):
            ahead = travelled[i + 1 :] - travelled[i]
            k = int(np.argmin(np.abs(ahead - delta_m)))
            if abs(ahead[k] - delta_m) <= tol_m:
                pairs.append((i, i + 1 + k))
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)
    # Consecutive: start a new pair whenever the path since the last start reaches delta.
    ids, since = [0], 0.0
    for k, step in enumerate(steps, start=1):
        since += float(step)
        if since >= delta_m:
            ids.append(k)
            since = 0.0
    return np.stack([ids[:-1], ids[1:]], axis=1).astype(np.int64).reshape(-1, 2)


def _pairs_by_time(stamps_ns: np.ndarray, delta_ns: int, tol_ns: int, all_pairs: bool) -> np.ndarray:
    n = len(stamps_ns)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    wanted = stamps_ns + delta_ns
    above = np.searchsorted(stamps_ns, wanted, side="right")
    lo = np.clip(above - 1, 0, n - 1)
    hi = np.clip(above, 0, n - 1)
    partner = np.where(np.abs(stamps_ns[hi] - wanted) < np.abs(wanted - stamps_ns[lo]), hi, lo)
    good = (partner > np.arange(n)) & (np.abs(stamps_ns[partner] - wanted) <= tol_ns)
    if all_pairs:
        i = np.flatnonzero(good)
        return np.stack([i, partner[i]], axis=1).astype(np.int64)
    # Consecutive: chain pairs end to start, skipping over gaps with no partner.
    pairs, i = [], 0
    while i < n - 1:
        if good[i]:
            pairs.append((i, int(partner[i])))
            i = int(partner[i])
        else:
            i += 1
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def rpe_pairs(
    traj: Trajectory,
    delta: float = 1,
    delta_unit: DeltaUnit = "frames",
    all_pairs: bool | None = None,
    rel_tol: float = 0.1,
) -> npt.NDArray[np.int64]:
    """(K, 2) index pairs ``(i, j)``, ``i < j``, that are ``delta`` apart along ``traj``.

    * ``frames``: ``j = i + delta``. Consecutive pairs (default) start every
      ``delta`` frames (0-d, d-2d, ...), as evo does.
    * ``meters``: path length travelled from ``i`` to ``j``. Consecutive pairs
      (default) close as soon as the path reaches ``delta`` (evo's rule);
      ``all_pairs`` takes, for each ``i``, the ``j`` whose path is nearest to
      ``delta`` within ``rel_tol * delta``.
    * ``seconds``: time from ``i`` to ``j``; ``j`` is the pose whose stamp is
      nearest to ``t_i + delta``, accepted within ``rel_tol * delta``. The
      default here is all pairs, one per pose ``i``, as the TUM benchmark's
      ``evaluate_rpe.py`` does (without its random subsampling); evo has no
      time unit. ``all_pairs=False`` chains pairs end to start instead.
    """
    if delta_unit not in DELTA_UNITS:
        raise EvaluationError(f"delta_unit must be one of {', '.join(DELTA_UNITS)}, got {delta_unit!r}")
    if not (np.isfinite(delta) and delta > 0):
        raise EvaluationError(f"delta must be a positive number of {delta_unit}, got {delta}")
    if delta_unit == "frames":
        if int(delta) != delta:
            raise EvaluationError(f"a delta in frames must be a whole number, got {delta}")
        pairs = _pairs_by_frames(len(traj), int(delta), bool(all_pairs))
    elif delta_unit == "meters":
        pairs = _pairs_by_path(traj.poses[:, :3, 3], float(delta), float(delta) * rel_tol, bool(all_pairs))
    else:
        delta_ns = int(round(delta * 1e9))
        pairs = _pairs_by_time(
            traj.stamps_ns, delta_ns, int(round(delta_ns * rel_tol)), True if all_pairs is None else all_pairs
        )
    return pairs.astype(np.int64).reshape(-1, 2)


def _inverse_rigid(T: np.ndarray) -> np.ndarray:
    """Inverses of (K, 4, 4) rigid transforms."""
    inv = np.zeros_like(T)
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)
    inv[:, :3, :3] = Rt
    inv[:, :3, 3] = -np.einsum("kij,kj->ki", Rt, T[:, :3, 3])
    inv[:, 3, 3] = 1.0
    return inv


@dataclass(frozen=True)
class RpeResult(ErrorStatistics):
    """Relative pose error over pairs ``delta`` apart.

    The statistics fields are of the translation part, metres. ``rotation`` holds
    the statistics of the rotation angle of the error, degrees.
    errors / rotation_errors_deg: (K,) per pair; pairs: (K, 2) indices into the
    associated trajectories; stamps_ns: (K,) the estimate's stamp at each pair's start.
    """

    errors: npt.NDArray[np.float64]
    rotation_errors_deg: npt.NDArray[np.float64]
    rotation: ErrorStatistics
    pairs: npt.NDArray[np.int64]
    stamps_ns: npt.NDArray[np.int64]
    delta: float
    delta_unit: str
    alignment: Alignment

    def as_dict(self) -> dict[str, object]:
        return {
            **self.statistics().as_dict(),
            "unit": "m",
            "delta": self.delta,
            "delta_unit": self.delta_unit,
            "rotation_deg": self.rotation.as_dict(),
        }


def rpe(
    ref: Trajectory,
    est: Trajectory,
    delta: float = 1,
    delta_unit: DeltaUnit = "frames",
    align: bool = False,
    correct_scale: bool = False,
    max_diff_s: float = 0.01,
    offset_s: float = 0.0,
    all_pairs: bool | None = None,
    rel_tol: float = 0.1,
    pairs_from_reference: bool = False,
) -> RpeResult:
    """Relative pose error of ``est`` against ``ref``.

    Poses are associated by time, optionally aligned (SE(3) alignment does not
    change the RPE; Sim(3) rescales it), and pairs ``delta`` apart are chosen on
    the estimate (or the reference, ``pairs_from_reference``) by
    :func:`rpe_pairs`. Per frame with the defaults this equals
    ``evo_rpe tum REF EST`` (``--delta 1 --delta_unit f``, translation part);
    per metre it equals ``evo_rpe ... --delta_unit m``.
    """
    ref_m, est_m = associate(ref, est, max_diff_s, offset_s)
    alignment = _alignment(ref_m, est_m, align, correct_scale)
    est_a = alignment.apply(est_m)
    pairs = rpe_pairs(ref_m if pairs_from_reference else est_a, delta, delta_unit, all_pairs, rel_tol)
    if len(pairs) == 0:
        raise EvaluationError(
            f"no pose pairs are {delta} {delta_unit} apart among {len(est_m)} matched poses; "
            f"use a smaller delta or a larger rel_tol"
        )
    i, j = pairs[:, 0], pairs[:, 1]
    Q, P = ref_m.poses, est_a.poses
    Q_rel = _inverse_rigid(Q[i]) @ Q[j]
    P_rel = _inverse_rigid(P[i]) @ P[j]
    E = _inverse_rigid(Q_rel) @ P_rel
    errors = np.linalg.norm(E[:, :3, 3], axis=1)
    angles = np.degrees(Rotation.from_matrix(E[:, :3, :3]).magnitude())
    for a in (errors, angles):
        a.setflags(write=False)
    pairs.setflags(write=False)
    return RpeResult(
        **asdict(ErrorStatistics.of(errors)),
        errors=errors,
        rotation_errors_deg=angles,
        rotation=ErrorStatistics.of(angles),
        pairs=pairs,
        stamps_ns=est_m.stamps_ns[i],
        delta=float(delta),
        delta_unit=delta_unit,
        alignment=alignment,
    )


# -- what doing nothing scores --------------------------------------------------------------------


def still_camera(ref: Trajectory, stamps_ns: npt.ArrayLike, max_diff_s: float = 0.01) -> dict[str, float]:
    """The trivial baseline of a sequence: the errors of a camera reported as never moving at
    the frames' ``stamps_ns``, against which an estimate's figures are to be read.

    ``ate_rmse_m``: the RMS of the true positions about their mean (an SE(3)-aligned ATE of a
    constant pose); ``rpe_frame_m`` / ``rpe_frame_deg``: the RMS of the true motion from frame
    to frame (its RPE per frame), ``rpe_second_m`` / ``rpe_second_deg`` the same over 1 s when
    the frames span more than 1.2 s.
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    still = Trajectory(stamps, np.tile(np.eye(4), (len(stamps), 1, 1)))
    ref_m, _ = associate(ref, still, max_diff_s)
    p = ref_m.positions
    out = {"ate_rmse_m": float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))}
    r = rpe(ref, still, 1, "frames", max_diff_s=max_diff_s)
    out.update(rpe_frame_m=r.rmse, rpe_frame_deg=r.rotation.rmse)
    if len(stamps) and (stamps[-1] - stamps[0]) / 1e9 > 1.2:
        r = rpe(ref, still, 1.0, "seconds", max_diff_s=max_diff_s)
        out.update(rpe_second_m=r.rmse, rpe_second_deg=r.rotation.rmse)
    return out
