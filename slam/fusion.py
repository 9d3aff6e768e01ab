"""Error-state extended Kalman filter fusing wheel odometry, gyro, accelerometer, dense visual
tracking and external poses.

Nominal state (what the filter believes)::

    p      (3)  position of base_link in the world
    R      (3x3) orientation of base_link in the world, R = R_world_base
    v      (3)  velocity in the world (drives the constant-velocity model of a hand-held rig)
    w      (3)  angular velocity in base_link
    s      (1)  wheel scale: true travel = s * nominal travel (both wheels)
    k      (1)  track width scale: true track = k * nominal track
    bg     (3)  gyro bias in base_link (rad/s)
    pcs, Rcs    clones of the base pose at up to K keyframes (stochastic cloning), each with the
                id the map's anchors know it by: the current estimate of each keyframe's pose,
                corrected by later updates, beside ``pcs_map, Rcs_map``, the pose the keyframe
                was integrated into the map with (fixed); ``pc``/``Rc`` name the newest
                keyframe's integrated pose, the reference of relative visual measurements

Error state (17 + 6K): dp 0:3, dth 3:6 (world-frame rotation error, R = Exp(dth) R_hat),
dv 6:9, dw 9:12, ds 12, dk 13, dbg 14:17, then per clone slot j dpc, dthc at 17 + 6j.

Prediction
  * with wheel travel: the mid-point model (eq. 6.18 of the original thesis) driven by
    s * nominal travel and the track k * b; when the gyro covers the same interval its
    yaw increment and the wheels' yaw increment are combined by inverse variance, and
    their difference -- statistically independent of that combination -- is a scalar
    measurement of (s, k, bg_z). Roll and pitch increments come from the gyro.
  * without wheel travel: constant velocity (v, w), rotation from the gyro if present.
Updates
  * visual tracking as the pose of the current frame against the map, whose error is that of
    the keyframe poses the map in view was first integrated from: the clones of those keyframes,
    weighted by their share of the surface in view (``slam.anchors``); up to
    ``map_keyframe_clones`` keyframes are kept, the one seen longest ago is replaced. Without
    those shares (or with one clone) it is a relative pose from the newest keyframe.
    Covariance = inflation * inverse information, projected onto the
    information matrix's well-constrained eigen-directions, chi-square gated;
  * absolute poses of base_link / camera / imu in a named frame (external poses);
  * gravity direction from the accelerometer (roll, pitch), gated;
  * for a wheeled rig on a flat floor, the ground plane: base height and level attitude.

The covariance arithmetic is filterpy's (``filterpy.kalman.predict`` / ``update``, the
update in Joseph form so that P stays symmetric positive definite).
"""

from __future__ import annotations

import functools

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from scipy.stats import chi2

from slam.geometry import make_T, orthonormalise, se3_exp, se3_log, skew, so3_exp, transform_or_identity
from slam.types import InputError

NB = 17  # error-state entries before the clones
IP, ITH, IV, IW, IS, IK, IBG = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    12,
    13,
    slice(14, 17),
)


UNTAGGED = -2  # keyframe id of a clone made without one (its part of the map is not anchored)
EMPTY = -1  # keyframe id of a clone slot that holds no clone yet
_NO_NOISE = np.zeros(9)  # the noises of ``FusionFilter._wheel_increment`` at their mean
_NO_NOISE.flags.writeable = False


def clone_slice(j: int) -> slice:
    """Error-state entries (dpc, dthc) of clone slot j."""
    return slice(NB + 6 * j, NB + 6 * j + 6)


@functools.lru_cache(maxsize=64)
def _chi2_quantile(probability: float, dof: int) -> float:
    """``chi2.ppf`` of a gate: a handful of constant (probability, dof) pairs, computed once each
    (scipy's ppf costs about 0.1 ms, and a gate asks for it at every update)."""
    return float(chi2.ppf(probability, dof))


def _rigid_jacobian(R_wc: npt.NDArray[np.float64], lever: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """d local(inv(T_hat) T(dx)) / d(dp, dth) of a frame with orientation R_wc whose position is
    ``lever`` away from the point the world-frame error (dp, dth) turns about (6x6)."""
    J = np.zeros((6, 6))
    J[:3, :3] = R_wc.T
    J[:3, 3:] = -R_wc.T @ skew(lever)
    J[3:, 3:] = R_wc.T
    return J
GRAVITY = 9.80665


# -- configuration ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FusionConfig:
    """Noise model and gates of the fusion filter (units in the names)."""

    # wheels
    wheel_noise_per_sqrt_m: float = 0.002  # std of one wheel's travel error per sqrt(metre)
    lateral_slip_per_sqrt_m: float = 0.001
    vertical_per_sqrt_m: float = 0.0005
    tilt_rad_per_sqrt_m: float = 0.0005  # roll/pitch change per sqrt(metre) when no gyro says otherwise
    scale_walk_per_sqrt_m: float = 1e-6
    track_walk_per_sqrt_m: float = 1e-6
    # gyro
    gyro_noise_rad_s_sqrt_hz: float = 2.4e-4
    gyro_bias_walk_rad_s_sqrt_s: float = 2e-5
    # accelerometer (gravity direction)
    accel_noise_m_s2: float = 0.05
    accel_motion_m_s2: float = 0.3  # unmodelled acceleration allowance
    accel_norm_gate_m_s2: float = 1.0
    # constant-velocity model (no wheels)
    accel_random_walk_m_s2_sqrt_hz: float = 2.0
    angular_accel_rad_s2_sqrt_hz: float = 4.0
    # initial uncertainty
    init_pose_sigma_m: float = 1e-4
    init_rot_sigma_rad: float = 1e-4
    init_velocity_sigma_m_s: float = 0.5
    init_angular_velocity_sigma_rad_s: float = 1.0
    init_scale_sigma: float = 0.01
    init_track_sigma: float = 0.03
    init_gyro_bias_sigma_rad_s: float = 0.01
    # visual measurement
    visual_inflation: float = 4.0  # covariance = inflation * inverse(information) + floor
    # Floor of the visual relative pose's error, per axis of the camera frame. The information
    # matrix treats every pixel's residual as independent, which makes a dense alignment look
    # sub-millimetre certain; the tracker's real errors against its own TSDF model are
    # millimetres and hundredths to tenths of a degree (``bench/tracking_on_true_map.py``: 1-5 mm
    # and 0.01-0.08 deg RMS on the simulated corridor with the map built at the true poses).
    # 2 mm lets the back-and-forth in front of the start's wall of the simulated corridor
    # calibrate the wheel scale; the 5 mm chosen before the ray-cast corrections of
    # ``slam.mapping`` left it poorly known (README, fusion experiment).
    visual_floor_m: float = 0.002
    visual_floor_rad: float = 0.002
    visual_min_information: float = 100.0  # keep eigen-directions with at least this information (1/m^2, 1/rad^2)
    # Keep only directions with at least this share of the strongest direction's information:
    # in the corridor the weaker ones are the axis, which the walls do not pin down.
    visual_min_normalised: float = 0.02
    # Below this share of the strongest direction's information, a kept direction's model-error
    # floor (its std) grows as share_ref / share: the fewer surfaces constrain a direction, the
    # more a small error in the model (a partly observed end wall at the range limit, a door
    # recess) moves its optimum.
    visual_weak_share: float = 0.25
    # the model error of a weakly constrained translation starts from this (its std grows as
    # share_ref / share): a corridor's axis is pinned by a door recess or a wall at the range
    # limit, whose place in the model is less certain than that of the walls alongside
    visual_weak_floor_m: float = 0.005
    gate_probability: float = 0.9999
    # The map a frame is tracked against was integrated from many keyframes, not from the last
    # one: the door wall a robot backs away from and returns to is the start's, the corridor
    # walls ahead are the last metres'. Up to this many keyframe poses are cloned and the
    # tracked pose's error is their error, weighted by their share of the surface in view. With
    # 1, the measurement is relative to the newest keyframe: a map lagging the estimate reads
    # as fresh motion, and a wall integrated at the start gives no more than the last second.
    map_keyframe_clones: int = 1
    # Travel over which the map's offset from the estimate (``FusionFilter.T_map_camera``) shrinks
    # by a factor e: about the depth range, beyond which surfaces integrated at the old offset
    # are out of view. 0 integrates at the estimate itself.
    map_offset_relax_m: float = 3.0
    # external poses
    pose_gate_probability: float = 0.99999
    # ground plane: a wheeled rig on a flat floor keeps its base height and stays level. Applied
    # each frame when wheels drive the prediction; turn off for ramps and uneven ground.
    planar_ground: bool = True
    ground_height_sigma_m: float = 0.005
    ground_tilt_sigma_rad: float = 0.003

    @classmethod
    def from_dict(cls, d: dict) -> "FusionConfig":
        try:
            return cls(**d)
        except TypeError as e:
            raise InputError(f"unknown fusion setting ({e}); see slam.fusion.FusionConfig for the names") from e


@dataclass
class UpdateReport:
    """What an update did: accepted or why not, its Mahalanobis distance and dimension."""

    accepted: bool
    mahalanobis2: float = 0.0
    dof: int = 0
    reason: str = ""


@dataclass
class FilterState:
    """Everything the filter holds; ``copy()`` makes an independent checkpoint."""

    t_ns: int
    p: npt.NDArray[np.float64]
    R: npt.NDArray[np.float64]
    v: npt.NDArray[np.float64]
    w: npt.NDArray[np.float64]
    s: float
    k: float
    bg: npt.NDArray[np.float64]
    pcs: npt.NDArray[np.float64]  # (K, 3) clone positions (estimates)
    Rcs: npt.NDArray[np.float64]  # (K, 3, 3) clone orientations (estimates)
    P: npt.NDArray[np.float64]
    distance_m: float = 0.0
    pcs_map: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((1, 3)))  # as integrated
    Rcs_map: npt.NDArray[np.float64] = field(default_factory=lambda: np.eye(3)[None].copy())
    clone_ids: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(1, np.int64))  # keyframe id per slot, -1 empty
    clone_seen_ns: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(1, np.int64))  # last time a slot's map was seen
    ref: int = 0  # slot of the newest clone, the reference of relative visual measurements
    # the estimate's offset from the map it builds (see ``FusionFilter.T_map_camera``)
    T_world_map: npt.NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    T_relaxed: npt.NDArray[np.float64] | None = None  # base pose at the last relaxation of T_world_map

    @property
    def pc(self) -> npt.NDArray[np.float64]:
        """Position the newest keyframe (the reference) was integrated with."""
        return self.pcs_map[self.ref]

    @property
    def Rc(self) -> npt.NDArray[np.float64]:
        return self.Rcs_map[self.ref]

    def copy(self) -> "FilterState":
        return FilterState(
            self.t_ns, self.p.copy(), self.R.copy(), self.v.copy(), self.w.copy(), self.s, self.k,
            self.bg.copy(), self.pcs.copy(), self.Rcs.copy(), self.P.copy(), self.distance_m,
            self.pcs_map.copy(), self.Rcs_map.copy(), self.clone_ids.copy(), self.clone_seen_ns.copy(), self.ref,
            self.T_world_map.copy(), None if self.T_relaxed is None else self.T_relaxed.copy(),
        )


@dataclass(frozen=True)
class _Constants:
    """Measurement covariances fixed by a configuration, built once per configuration instead of at
    every update (read-only arrays)."""

    cfg: FusionConfig
    visual_floor: npt.NDArray[np.float64]  # (6, 6) model-error floor of a visual pose, camera frame
    ground: npt.NDArray[np.float64]  # (3, 3) flat floor: height, two tilts

    @classmethod
    def of(cls, c: FusionConfig) -> "_Constants":
        floor = np.diag([c.visual_floor_m**2] * 3 + [c.visual_floor_rad**2] * 3)
        ground = np.diag([c.ground_height_sigma_m**2, c.ground_tilt_sigma_rad**2, c.ground_tilt_sigma_rad**2])
        for a in (floor, ground):
            a.flags.writeable = False
        return cls(c, floor, ground)


_G_WORLD = np.array([0.0, 0.0, GRAVITY])  # gravity's reaction (the specific force at rest) in the world
_G_WORLD.flags.writeable = False


class FusionFilter:
    """The error-state EKF. Geometry: ``T_base_camera`` and ``T_base_imu`` are fixed mounts."""

    def __init__(
        self,
        T_world_base0: npt.NDArray[np.float64],
        t0_ns: int,
        track_width_m: float,
        T_base_camera: npt.NDArray[np.float64] | None = None,
        T_base_imu: npt.NDArray[np.float64] | None = None,
        config: FusionConfig | None = None,
    ) -> None:
        self.cfg = config or FusionConfig()
        if not (track_width_m > 0):
            raise InputError(f"track width must be positive metres, got {track_width_m}")
        self.b = float(track_width_m)
        self.T_base_camera = transform_or_identity(T_base_camera)
        self.T_base_imu = transform_or_identity(T_base_imu)
        c = self.cfg
        T0 = np.asarray(T_world_base0, dtype=np.float64)
        if int(c.map_keyframe_clones) < 1:
            raise InputError(f"map_keyframe_clones must be at least 1, got {c.map_keyframe_clones}")
        self.K = int(c.map_keyframe_clones)
        self.n = NB + 6 * self.K
        N = self.n
        P = np.zeros((N, N))
        d = np.zeros(N)
        d[IP] = c.init_pose_sigma_m**2
        d[ITH] = c.init_rot_sigma_rad**2
        d[IV] = c.init_velocity_sigma_m_s**2
        d[IW] = c.init_angular_velocity_sigma_rad_s**2
        d[IS] = c.init_scale_sigma**2
        d[IK] = c.init_track_sigma**2
        d[IBG] = c.init_gyro_bias_sigma_rad_s**2
        P[np.diag_indices(N)] = d
        self.x = FilterState(
            int(t0_ns), T0[:3, 3].copy(), T0[:3, :3].copy(), np.zeros(3), np.zeros(3), 1.0, 1.0,
            np.zeros(3), np.repeat(T0[None, :3, 3], self.K, axis=0), np.repeat(T0[None, :3, :3], self.K, axis=0), P,
            pcs_map=np.repeat(T0[None, :3, 3], self.K, axis=0), Rcs_map=np.repeat(T0[None, :3, :3], self.K, axis=0),
            clone_ids=np.full(self.K, EMPTY, np.int64), clone_seen_ns=np.zeros(self.K, np.int64),
        )
        self._clone(0)

    # -- views -----------------------------------------------------------------------------
    @property
    def _const(self) -> _Constants:
        """The configuration's constants; rebuilt when the configuration is another (``with_config``)."""
        k = self.__dict__.get("_constants")
        if k is None or k.cfg is not self.cfg:
            k = self.__dict__["_constants"] = _Constants.of(self.cfg)
        return k

    @property
    def P(self) -> npt.NDArray[np.float64]:
        return self.x.P

    @property
    def t_ns(self) -> int:
        return self.x.t_ns

    @property
    def T_world_base(self) -> npt.NDArray[np.float64]:
        return make_T(self.x.R, self.x.p)

    @property
    def T_world_camera(self) -> npt.NDArray[np.float64]:
        return self.T_world_base @ self.T_base_camera

    @property
    def T_map_world(self) -> npt.NDArray[np.float64]:
        return np.linalg.inv(self.x.T_world_map)

    @property
    def T_map_camera(self) -> npt.NDArray[np.float64]:
        """The camera pose in the frame of the map this filter's frames are integrated into.

        A visual update that moves the reference keyframe's estimate as well as the current
        one (the wheel scale changed, so everything driven since the start is elsewhere) corrects
        the poses the map was built with, but the map cannot follow. Frames keep being
        integrated where that map has them, offset from the estimate by the accumulated
        correction, which relaxes towards the estimate as the rig drives on and the map in view
        is rebuilt (``map_offset_relax_m``); otherwise the next frames would add the same walls
        a few centimetres away from where the map holds them, and the next measurement against
        that blend would read the gap as motion."""
        return self.T_map_world @ self.T_world_camera

    def relax_map_offset(self) -> None:
        """Shrink the map offset by the share ``travel / map_offset_relax_m`` of itself, where
        travel is the base's motion since the last call (a radian of turn counts as a metre)."""
        x = self.x
        T = make_T(x.R, x.p)
        if x.T_relaxed is not None:
            d = se3_log(np.linalg.inv(x.T_relaxed) @ T)
            travel = float(np.linalg.norm(d[:3]) + np.linalg.norm(d[3:]))
            L = self.cfg.map_offset_relax_m
            a = 1.0 if L <= 0 else min(1.0, travel / L)
            if a > 0.0:
                x.T_world_map = se3_exp((1.0 - a) * se3_log(x.T_world_map))
        x.T_relaxed = T

    @property
    def wheel_scale(self) -> float:
        return self.x.s

    @property
    def track_scale(self) -> float:
        return self.x.k

    @property
    def gyro_bias(self) -> npt.NDArray[np.float64]:
        return self.x.bg.copy()

    def checkpoint(self) -> FilterState:
        return self.x.copy()

    def restore(self, state: FilterState) -> None:
        self.x = state.copy()

    # -- machinery -------------------------------------------------------------------------
    def _propagate(self, F: npt.NDArray[np.float64], Q: npt.NDArray[np.float64]) -> None:
        _, P = kf_predict(np.zeros(self.n), self.x.P, F=F, Q=Q)
        self.x.P = 0.5 * (P + P.T)

    def _update(
        self, y: npt.NDArray[np.float64], H: npt.NDArray[np.float64], Rm: npt.NDArray[np.float64], gate_p: float | None
    ) -> tuple[UpdateReport, npt.NDArray[np.float64] | None]:
        """Gate and apply y = H dx + noise; returns the report and the error-state correction."""
        S = H @ self.x.P @ H.T + Rm
        S = 0.5 * (S + S.T)
        try:
            m2 = float(y @ np.linalg.solve(S, y))
        except np.linalg.LinAlgError:
            return UpdateReport(False, math.inf, len(y), "singular innovation covariance"), None
        if gate_p is not None and m2 > _chi2_quantile(gate_p, len(y)):
            return UpdateReport(False, m2, len(y), "rejected by chi-square gate"), None
        dx, P = kf_update(np.zeros(self.n), self.x.P, y, Rm, H)
        self.x.P = 0.5 * (P + P.T)
        self._inject(np.asarray(dx).reshape(self.n))
        return UpdateReport(True, m2, len(y)), dx

    def _inject(self, dx: npt.NDArray[np.float64]) -> None:
        x = self.x
        x.p = x.p + dx[IP]
        x.R = orthonormalise(so3_exp(dx[ITH]) @ x.R)
        x.v = x.v + dx[IV]
        x.w = x.w + dx[IW]
        x.s = x.s + dx[IS]
        x.k = x.k + dx[IK]
        x.bg = x.bg + dx[IBG]
        # The clones' estimates move with their corrections; beside them each keeps the pose it
        # was integrated into the map with, so that the map's offset (estimate against
        # integrated pose) is known to the next visual update. Dropping the correction instead
        # would leave the filter believing the map where the correction moved the keyframe: a
        # relative measurement that moves the wheel scale then shifts the estimate off the map.
        for j in np.flatnonzero(x.clone_ids != EMPTY):
            sl = clone_slice(int(j))
            x.pcs[j] = x.pcs[j] + dx[sl][:3]
            x.Rcs[j] = orthonormalise(so3_exp(dx[sl][3:]) @ x.Rcs[j])

    def _clone(self, keyframe_id: int, T_map_base: npt.NDArray[np.float64] | None = None) -> None:
        """Copy the current base pose, with its covariance, into a clone slot: an empty one, else
        the one whose part of the map was seen longest ago. ``T_map_base``: the pose it was
        integrated with, by default where the map's frame has the current estimate."""
        x = self.x
        empty = np.flatnonzero(x.clone_ids == EMPTY)
        slot = int(empty[0]) if len(empty) else int(np.argmin(x.clone_seen_ns))
        x.pcs[slot], x.Rcs[slot] = x.p.copy(), x.R.copy()
        T_map = self.T_map_world @ self.T_world_base if T_map_base is None else np.asarray(T_map_base, dtype=np.float64)
        x.pcs_map[slot], x.Rcs_map[slot] = T_map[:3, 3].copy(), orthonormalise(T_map[:3, :3])
        J = np.eye(self.n)
        J[clone_slice(slot), :] = 0.0
        J[clone_slice(slot), 0:6] = np.eye(6)
        P = J @ x.P @ J.T
        x.P = 0.5 * (P + P.T)
        x.clone_ids[slot], x.clone_seen_ns[slot], x.ref = int(keyframe_id), x.t_ns, slot

    def set_reference(self, keyframe_id: int = UNTAGGED, T_world_base_integrated: npt.NDArray[np.float64] | None = None) -> None:
        """The current base pose becomes a keyframe clone (``keyframe_id``: the map's anchor id of
        that keyframe) and the reference of the following relative visual updates.

        ``T_world_base_integrated``: the pose the keyframe was integrated into the map with, when
        that is not the current estimate (re-filtering after late data moves the estimate of a
        frame whose pose the map already holds); the difference is the map's offset there."""
        self._clone(keyframe_id, T_world_base_integrated)

    @property
    def clone_ids(self) -> list[int]:
        return [int(i) for i in self.x.clone_ids]

    # -- prediction ------------------------------------------------------------------------
    def _wheel_increment(
        self, s: float, k: float, bg: npt.NDArray[np.float64], dl: float, dr: float,
        gyro: npt.NDArray[np.float64] | None, dt: float, wgt: float, n: npt.NDArray[np.float64],
    ) -> npt.NDArray[np.float64]:
        """(t_b (3), phi (3)) of one wheel step as a function of the calibration states and noises.

        n = (n_left, n_right, n_gx, n_gy, n_gz, n_lateral, n_vertical, n_roll, n_pitch)."""
        dl_t, dr_t = s * (dl + n[0]), s * (dr + n[1])
        ds = 0.5 * (dl_t + dr_t)
        dphi_w = (dr_t - dl_t) / (k * self.b)
        if gyro is not None:
            g = gyro - bg * dt + n[2:5]
            phi = np.array([g[0], g[1], wgt * g[2] + (1.0 - wgt) * dphi_w])
        else:
            phi = np.array([n[7], n[8], dphi_w])
        h = 0.5 * phi[2]
        t_b = np.array([ds * math.cos(h), ds * math.sin(h) + n[5], n[6]])
        return np.concatenate([t_b, phi])

    def _wheel_jacobians(
        self, s: float, k: float, dl: float, dr: float, with_gyro: bool, dt: float, wgt: float,
        f0: npt.NDArray[np.float64],
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Jacobians of ``_wheel_increment`` at zero noise, w.r.t. s (6,), k (6,), bg (6, 3) and the
        noises n (6, 9); ``f0`` is the increment itself.

        With ds = s (dl + dr) / 2, dphi_w = s (dr - dl) / (k b), phi_z = wgt g_z' + u dphi_w (u = 1 - wgt
        with the gyro, 1 without) and h = phi_z / 2: t_b = (ds cos h, ds sin h + n_lat, n_vert), so a
        change (d ds, d phi_z) moves t_b by (cos h d ds - t_y d phi_z / 2, sin h d ds + t_x d phi_z / 2, 0)."""
        tx, ty = f0[0], f0[1]
        h = 0.5 * f0[5]
        ch, sh = math.cos(h), math.sin(h)
        u = 1.0 - wgt if with_gyro else 1.0
        kb = k * self.b

        def column(d_ds: float, d_phiz: float) -> npt.NDArray[np.float64]:
            return np.array([ch * d_ds - 0.5 * ty * d_phiz, sh * d_ds + 0.5 * tx * d_phiz, 0.0, 0.0, 0.0, d_phiz])

        Js = column(0.5 * (dl + dr), u * (dr - dl) / kb)
        Jk = column(0.0, -u * s * (dr - dl) / (kb * k))
        Jbg = np.zeros((6, 3))
        Jn = np.zeros((6, 9))
        Jn[:, 0] = column(0.5 * s, -u * s / kb)
        Jn[:, 1] = column(0.5 * s, u * s / kb)
        if with_gyro:
            Jbg[3, 0] = Jbg[4, 1] = -dt
            Jbg[:, 2] = column(0.0, -wgt * dt)
            Jn[3, 2] = Jn[4, 3] = 1.0
            Jn[:, 4] = column(0.0, wgt)
        else:
            Jn[3, 7] = Jn[4, 8] = 1.0
        Jn[1, 5] = Jn[2, 6] = 1.0
        return Js, Jk, Jbg, Jn

    def predict_wheels(
        self, t1_ns: int, dl_m: float, dr_m: float, gyro_rad: npt.NDArray[np.float64] | None = None
    ) -> UpdateReport | None:
        """Advance to t1 by one wheel step of nominal travel (dl, dr) metres.

        gyro_rad: the gyro's integrated rotation over the same interval in base_link (raw, bias included).
        Returns the report of the wheel/gyro yaw consistency update when the gyro was given.
        """
        c, x = self.cfg, self.x
        dt = max((t1_ns - x.t_ns) * 1e-9, 1e-6)
        travel = 0.5 * (abs(dl_m) + abs(dr_m))
        var_wheel = c.wheel_noise_per_sqrt_m**2 * (abs(dl_m) + abs(dr_m) + 1e-6)
        var_wyaw = var_wheel / self.b**2  # (var_left + var_right) / b^2 through (dr - dl) / b
        var_gyro = c.gyro_noise_rad_s_sqrt_hz**2 * dt
        wgt = var_wyaw / (var_wyaw + var_gyro) if gyro_rad is not None else 0.0
        f0 = self._wheel_increment(x.s, x.k, x.bg, dl_m, dr_m, gyro_rad, dt, wgt, _NO_NOISE)
        Js, Jk, Jbg, Jn = self._wheel_jacobians(x.s, x.k, dl_m, dr_m, gyro_rad is not None, dt, wgt, f0)
        qn = np.array(
            [
                c.wheel_noise_per_sqrt_m**2 * (abs(dl_m) + 1e-6),
                c.wheel_noise_per_sqrt_m**2 * (abs(dr_m) + 1e-6),
                var_gyro, var_gyro, var_gyro,
                c.lateral_slip_per_sqrt_m**2 * (travel + 1e-6),
                c.vertical_per_sqrt_m**2 * (travel + 1e-6),
                c.tilt_rad_per_sqrt_m**2 * (travel + 1e-6),
                c.tilt_rad_per_sqrt_m**2 * (travel + 1e-6),
            ]
        )
        t_b, phi = f0[:3], f0[3:]
        R0 = x.R
        R1 = orthonormalise(R0 @ so3_exp(phi))
        N = self.n
        F = np.eye(N)
        F[IP, ITH] = -skew(R0 @ t_b)
        A = np.zeros((6, N))  # increment (t_b, phi) w.r.t. the error state
        A[:, IS] = Js
        A[:, IK] = Jk
        A[:, IBG] = Jbg
        F[IP, :] += R0 @ A[:3]
        F[ITH, :] += R1 @ A[3:]
        # the velocities are this step's increments over dt (world, body): their errors are the
        # increment's, over dt, and they carry the constant-velocity extrapolation to a frame
        # that falls after the newest tick sample
        F[IV, :] = 0.0
        F[IV, ITH] = -skew(R0 @ t_b) / dt
        F[IV, :] += R0 @ A[:3] / dt
        F[IW, :] = A[3:] / dt
        G = np.zeros((N, 9))
        G[IP] = R0 @ Jn[:3]
        G[ITH] = R1 @ Jn[3:]
        G[IV] = R0 @ Jn[:3] / dt
        G[IW] = Jn[3:] / dt
        Q = G @ np.diag(qn) @ G.T
        Q[IS, IS] += c.scale_walk_per_sqrt_m**2 * (travel + 1e-6)
        Q[IK, IK] += c.track_walk_per_sqrt_m**2 * (travel + 1e-6)
        Q[IBG, IBG] += np.eye(3) * c.gyro_bias_walk_rad_s_sqrt_s**2 * dt
        self._propagate(F, Q)
        x.p = x.p + R0 @ t_b
        x.R = R1
        x.v = R0 @ t_b / dt
        x.w = phi / dt
        x.t_ns = int(t1_ns)
        x.distance_m += travel * x.s
        if gyro_rad is None:
            return None
        # the gyro's and the wheels' yaw increments must agree: 0 = (g_z - bg_z dt) - s (dr - dl) / (k b)
        dphi_w = x.s * (dr_m - dl_m) / (x.k * self.b)
        h = (gyro_rad[2] - x.bg[2] * dt) - dphi_w
        H = np.zeros((1, self.n))
        H[0, IBG.start + 2] = -dt
        H[0, IS] = -dphi_w / x.s
        H[0, IK] = dphi_w / x.k
        return self._update(np.array([-h]), H, np.array([[var_wyaw + var_gyro]]), gate_p=None)[0]

    def predict_constant_velocity(self, t1_ns: int, gyro_rad: npt.NDArray[np.float64] | None = None) -> None:
        """Advance to t1 with the constant-velocity model; rotation from the gyro when given (base_link, raw)."""
        c, x = self.cfg, self.x
        dt = (t1_ns - x.t_ns) * 1e-9
        if dt <= 0:
            return
        N = self.n
        F = np.eye(N)
        F[IP, IV] = np.eye(3) * dt
        Q = np.zeros((N, N))
        Q[IV, IV] = np.eye(3) * c.accel_random_walk_m_s2_sqrt_hz**2 * dt
        Q[IP, IP] = np.eye(3) * c.accel_random_walk_m_s2_sqrt_hz**2 * dt**3 / 3.0
        Q[IP, IV] = Q[IV, IP] = np.eye(3) * c.accel_random_walk_m_s2_sqrt_hz**2 * dt**2 / 2.0
        if gyro_rad is not None:
            phi = np.asarray(gyro_rad) - x.bg * dt
            R1 = orthonormalise(x.R @ so3_exp(phi))
            F[ITH, IBG] = -R1 * dt
            Q[ITH, ITH] = np.eye(3) * c.gyro_noise_rad_s_sqrt_hz**2 * dt
            Q[IBG, IBG] = np.eye(3) * c.gyro_bias_walk_rad_s_sqrt_s**2 * dt
            w_new = phi / dt
        else:
            phi = x.w * dt
            R1 = orthonormalise(x.R @ so3_exp(phi))
            F[ITH, IW] = R1 * dt
            Q[IW, IW] = np.eye(3) * c.angular_accel_rad_s2_sqrt_hz**2 * dt
            Q[ITH, ITH] = np.eye(3) * c.angular_accel_rad_s2_sqrt_hz**2 * dt**3 / 3.0
            w_new = x.w
        self._propagate(F, Q)
        x.p = x.p + x.v * dt
        x.R = R1
        x.w = w_new
        x.t_ns = int(t1_ns)

    # -- measurements ----------------------------------------------------------------------
    def _pose_jacobian(self, T_base_child: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """d local(inv(T_child_hat) T_child(dx)) / d(dp, dth) for a child frame fixed on the base (6x6)."""
        R_wb = self.x.R
        return _rigid_jacobian(R_wb @ T_base_child[:3, :3], R_wb @ T_base_child[:3, 3])

    def update_relative_camera(
        self,
        delta_meas: npt.NDArray[np.float64],
        information: npt.NDArray[np.float64],
        degenerate_directions: npt.NDArray[np.float64] | None = None,
        gate: bool = True,
        anchors: dict[int, float] | None = None,
    ) -> UpdateReport:
        """Visual update: ``delta_meas`` = inv(T_world_camera at the clone) @ T_world_camera tracked.

        information: (6, 6) in (tx, ty, tz, rx, ry, rz), of the tracked pose's correction in its
        camera frame. Only eigen-directions with enough information are used; directions the
        tracker reported degenerate (unit 6-vectors) are dropped as well. ``gate=False`` applies
        the update without the chi-square test (re-filtering a measurement that was accepted).
        ``anchors`` (keyframe id -> share of the frame's surface in map parts first integrated from
        that keyframe, ``slam.anchors``): the map's error is the share-weighted error of those
        keyframes' clones; without it (or with none of them cloned) it is the reference's.
        """
        c, x = self.cfg, self.x
        Lam = 0.5 * (np.asarray(information, dtype=np.float64) + np.asarray(information, dtype=np.float64).T)
        if not np.all(np.isfinite(Lam)):
            return UpdateReport(False, reason="information matrix not finite")
        vals, vecs = np.linalg.eigh(Lam)
        keep = vals >= max(c.visual_min_information, c.visual_min_normalised * max(vals.max(), 0.0))
        if degenerate_directions is not None and len(degenerate_directions):
            D = np.asarray(degenerate_directions, dtype=np.float64).reshape(-1, 6)
            overlap = np.abs(vecs.T @ D.T).max(axis=1)
            keep &= overlap < 0.5
        if not keep.any():
            return UpdateReport(False, reason="no constrained direction")
        U = vecs[:, keep]
        Tbc = self.T_base_camera
        T_cam_hat = self.T_world_camera
        T_clone_cam = make_T(x.Rc, x.pc) @ Tbc
        T_tracked = T_clone_cam @ np.asarray(delta_meas, dtype=np.float64)  # in the map's frame
        wts = self._anchor_weights(anchors)
        # the map near the keyframes in view is off the world by their estimates' corrections
        # since they were integrated: move the tracked pose by their weighted mean
        xi = np.zeros(6)
        for j in np.flatnonzero(wts):
            C = make_T(x.Rcs[j], x.pcs[j]) @ np.linalg.inv(make_T(x.Rcs_map[j], x.pcs_map[j]))
            xi += wts[j] * se3_log(C)
        T_meas = se3_exp(xi) @ T_tracked
        r0 = se3_log(np.linalg.inv(T_cam_hat) @ T_meas)
        H = np.zeros((6, self.n))
        H[:, 0:6] = self._pose_jacobian(Tbc)
        # d r / d clones: the map, and the pose measured against it, moves with the mean error
        # of the keyframe poses it was integrated at (a rotation error of a clone turns its part
        # of the map about that clone's position)
        R_wc = T_cam_hat[:3, :3]
        for j in np.flatnonzero(wts):
            H[:, clone_slice(int(j))] = -wts[j] * _rigid_jacobian(R_wc, T_meas[:3, 3] - x.pcs[j])
        y = U.T @ r0
        Hp = U.T @ H
        floor = self._const.visual_floor
        share = vals[keep] / max(vals.max(), 1e-300)
        weak = np.maximum(1.0, c.visual_weak_share / np.maximum(share, 1e-12))
        Rm = np.diag(c.visual_inflation / vals[keep]) + (weak[:, None] * (U.T @ floor @ U) * weak[None, :])
        Rm = Rm + U.T @ self._weak_translation_covariance(Lam) @ U
        if gate:
            # each direction is also gated on its own: a gross error confined to one direction
            # (the corridor's axis as an end wall comes into range) is not diluted by five that
            # agree; such a tracking result is suspect as a whole and is not used
            S = Hp @ x.P @ Hp.T + Rm
            d2 = y**2 / np.diag(S)
            if np.any(d2 > _chi2_quantile(c.gate_probability, 1)):
                return UpdateReport(False, float(d2.max()), len(y), "a direction rejected by the per-direction gate")
        T_ref_before = make_T(x.Rcs[x.ref], x.pcs[x.ref])
        rep = self._update(y, Hp, Rm, c.gate_probability if gate else None)[0]
        if rep.accepted and c.map_offset_relax_m > 0:
            # the part of the correction the reference keyframe shares: the map's offset grows by it
            x = self.x
            x.T_world_map = make_T(x.Rcs[x.ref], x.pcs[x.ref]) @ np.linalg.inv(T_ref_before) @ x.T_world_map
        return rep

    def _anchor_weights(self, anchors: dict[int, float] | None) -> npt.NDArray[np.float64]:
        """Weight of each clone slot in the map's error; marks the slots as seen now."""
        x = self.x
        w = np.zeros(self.K)
        if anchors:
            for j, kid in enumerate(x.clone_ids):
                if kid >= 0:
                    w[j] = float(anchors.get(int(kid), 0.0))
        if w.sum() <= 0.0:
            w[x.ref] = 1.0
        w /= w.sum()
        x.clone_seen_ns[w > 0.02] = x.t_ns
        return w

    def _weak_translation_covariance(self, Lam: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Extra (6, 6) covariance along the translations the alignment barely constrains.

        The translation information left once rotation is solved for (the Schur complement)
        says how well each translation direction is pinned on its own; eigen-directions of the
        full matrix mix translation with rotation, so a direction led by a well-measured rotation
        can carry a corridor's axis along with it. Translations holding less than
        ``visual_weak_share`` of the best one's information get a model error whose std grows
        as ``visual_weak_floor_m * share_ref / share``, in whatever direction of the measurement they
        appear."""
        c = self.cfg
        Itt, Itr, Irr = Lam[:3, :3], Lam[:3, 3:], Lam[3:, 3:]
        try:
            Mt = Itt - Itr @ np.linalg.solve(Irr, Itr.T)
        except np.linalg.LinAlgError:
            Mt = Itt
        mv, mvec = np.linalg.eigh(0.5 * (Mt + Mt.T))
        share = np.maximum(mv, 0.0) / max(float(mv.max()), 1e-300)
        out = np.zeros((6, 6))
        for j in range(3):
            if share[j] < c.visual_weak_share:
                sig = min(c.visual_weak_floor_m * c.visual_weak_share / max(float(share[j]), 1e-6), 10.0)
                d = np.concatenate([mvec[:, j], np.zeros(3)])
                out += sig**2 * np.outer(d, d)
        return out

    def update_pose(
        self, T_world_child: npt.NDArray[np.float64], covariance: npt.NDArray[np.float64], T_base_child: npt.NDArray[np.float64]
    ) -> UpdateReport:
        """Absolute pose of a frame fixed on the base (camera, imu, base_link) in the world."""
        T_hat = self.T_world_base @ T_base_child
        r0 = se3_log(np.linalg.inv(T_hat) @ np.asarray(T_world_child, dtype=np.float64))
        H = np.zeros((6, self.n))
        H[:, 0:6] = self._pose_jacobian(T_base_child)
        C = np.asarray(covariance, dtype=np.float64)
        C = 0.5 * (C + C.T) + np.eye(6) * 1e-12
        return self._update(r0, H, C, self.cfg.pose_gate_probability)[0]

    def update_gravity(self, accel_imu: npt.NDArray[np.float64], spread_m_s2: float = 0.0) -> UpdateReport:
        """Roll and pitch from the mean specific force (IMU frame), when it is close to gravity alone."""
        c = self.cfg
        a = np.asarray(accel_imu, dtype=np.float64)
        if abs(np.linalg.norm(a) - GRAVITY) > c.accel_norm_gate_m_s2:
            return UpdateReport(False, reason="accelerating: |a| far from g")
        R_wi = self.x.R @ self.T_base_imu[:3, :3]
        g_w = _G_WORLD
        h = R_wi.T @ g_w
        H = np.zeros((3, self.n))
        H[:, ITH] = R_wi.T @ skew(g_w)
        var = c.accel_noise_m_s2**2 + c.accel_motion_m_s2**2 + spread_m_s2**2
        return self._update(a - h, H, np.eye(3) * var, c.gate_probability)[0]

    def update_ground(self, height_m: float) -> UpdateReport:
        """Flat floor: base_link stays at ``height_m`` and its z axis stays vertical."""
        c = self.cfg
        z_hat = self.x.R[:, 2]
        r = np.array([height_m - self.x.p[2], -z_hat[0], -z_hat[1]])
        H = np.zeros((3, self.n))
        H[0, 2] = 1.0
        H[1:3, ITH] = -skew(z_hat)[0:2]
        C = self._const.ground
        return self._update(r, H, C, c.gate_probability)[0]

    def with_config(self, **changes: float) -> "FusionFilter":
        """This filter with some settings changed (shares no state)."""
        f = object.__new__(FusionFilter)
        f.__dict__.update(self.__dict__)
        f.cfg = replace(self.cfg, **changes)
        f.x = self.x.copy()
        return f
