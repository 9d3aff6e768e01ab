"""A live simulated rig driven by velocity commands (teleoperation).

:class:`DrivenRig` is the simulated robot of :mod:`drivers.sim.rig` without a scripted tour:
it stands still until ``command(linear_m_s, angular_rad_s)`` asks it to move. A command holds
for 0.5 s (the dead-man rule); after that the robot brakes to a stop.

How a step of motion is made, reusing the scripted simulator's models unchanged:

1. every 0.1 s of simulated time (one *chunk*, 10 encoder steps) the newest command, clamped to
   the speed limits, becomes the target of an acceleration-limited velocity ramp;
2. the ramp is handed, as a motion profile, to ``drivers.sim.robot.drive`` (tick quantisation,
   wheel slip, ground truth from the counts) and to ``drivers.sim.imu.simulate_imu`` (gyro,
   accelerometer, bias walk, carried over from chunk to chunk);
3. the chunk's poses are composed onto the robot's world pose; the frames due in the chunk are
   handed to a render thread (``drivers.sim.renderer.Renderer`` plus the noise models of
   ``drivers.sim.noise``), which drops a frame it cannot start before the next one is due;
4. ``events()`` yields ticks (100 Hz), IMU samples (200 Hz) and frames in time order, paced to
   the wall clock (ties: ticks, IMU, then the frame, as ``SimulatedRig``).

Walls: before each chunk a fan of horizontal rays from the base (at bumper heights) looks
along the direction of travel; when the clearance is less than the chunk's travel plus the
braking distance, the robot brakes hard and will not drive further that way.

The chunks are made one ahead of the wall clock, so a command takes effect within about 0.2 s.
Slip's Gauss-Markov process restarts from its stationary law at every chunk (correlated over
0.1 s instead of the scripted runs' 0.5 s).
"""

from __future__ import annotations

import heapq
import math
import threading
import time
from collections import deque
from typing import Iterator, Union

import numpy as np
import numpy.typing as npt

from drivers.sim.camera import base_camera_transform, base_imu_transform, camera_model
from drivers.sim.config import CameraName, SimConfig, SimError, WorldName
from drivers.sim.imu import simulate_imu
from drivers.sim.motion import script_for
from drivers.sim.noise import NoiseBank, apply_colour_noise, apply_depth_noise
from drivers.sim.renderer import Renderer
from drivers.sim.robot import compose_planar, drive, interpolate_planar, nominal_calibration, planar_to_matrices, slip_noise_per_sqrt_m
from drivers.sim.run import TUM_DEPTH_SCALE
from drivers.sim.worlds import make_world
from slam.rig import Rig
from slam.types import CameraIntrinsics, ImuSample, RgbdFrame, WheelTicks
from slam.wheel_odometry import WheelCalibration

RigEvent = Union[RgbdFrame, WheelTicks, ImuSample]
_ORDER = {WheelTicks: 0, ImuSample: 1, RgbdFrame: 2}
_STREAM_DRIVE, _STREAM_IMU, _STREAM_FRAME = 1, 2, 3  # as drivers.sim.run

DEAD_MAN_S = 0.5
CHUNK_STEPS = 10  # encoder steps per chunk (0.1 s at 100 Hz)
BODY_RADIUS_M = 0.32  # the base's footprint, for the wall check
BUMPER_HEIGHTS_M = (0.08, 0.25, 0.45)
BUMPER_ANGLES_RAD = tuple(math.radians(a) for a in (-40, -20, 0, 20, 40))
BRAKE_M_S2 = 3.0  # an obstacle ahead: brake this hard
HISTORY_S = 120.0  # true poses kept for pose(stamp_ns)


def _ramp(v0: float, target: float, accel: float, t: npt.NDArray[np.float64]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, rate and acceleration at ``t`` of a rate ramping from ``v0`` to ``target`` at ``accel``."""
    dv = target - v0
    a = math.copysign(accel, dv) if dv else 0.0
    tr = abs(dv) / accel if dv else 0.0
    tu = np.minimum(t, tr)
    p = v0 * tu + 0.5 * a * tu * tu + target * np.maximum(t - tr, 0.0)
    rate = np.where(t < tr, v0 + a * t, target)
    acc = np.where(t < tr, a, 0.0)
    return p, rate, acc


class _ChunkProfile:
    """One chunk's commanded motion in the interface of ``drivers.sim.motion.Profile``."""

    def __init__(self, duration_s: float, v: tuple[float, float, float], w: tuple[float, float, float]) -> None:
        self.duration_s = duration_s
        self._v, self._w = v, w  # (start rate, target rate, acceleration limit)

    def evaluate(self, t: npt.ArrayLike) -> dict[str, npt.NDArray[np.float64]]:
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration_s)
        s, v, a = _ramp(*self._v, t)
        th, w, alpha = _ramp(*self._w, t)
        return {"s": s, "theta": th, "v": v, "w": w, "a": a, "alpha": alpha}


class DrivenRig:
    """The simulated robot as a live source that moves only when commanded.

    ``command()`` is thread-safe and may be called from any thread (the service's drive route);
    ``events()`` is meant to be iterated once, by one consumer.
    """

    def __init__(
        self,
        world: WorldName = "lab",
        seed: int = 0,
        camera: CameraName = "kinect2",
        scale: float = 0.5,
        fps: float = 15.0,
        max_linear_m_s: float = 0.6,
        max_angular_rad_s: float = 1.2,
        config: SimConfig | None = None,
        start_xy_yaw: tuple[float, float, float] | None = None,
    ) -> None:
        if not (max_linear_m_s > 0 and max_angular_rad_s > 0):
            raise SimError(f"speed limits must be positive, got {max_linear_m_s} m/s and {max_angular_rad_s} rad/s")
        base = config or SimConfig()
        self.config = base.model_copy(update={"world": world, "seed": seed, "camera": camera, "scale": scale, "fps": fps})
        SimConfig.model_validate(self.config.model_dump())  # the usual range checks on scale and fps
        cfg = self.config
        self.max_linear_m_s, self.max_angular_rad_s = float(max_linear_m_s), float(max_angular_rad_s)
        self.world = make_world(world)
        self.camera = camera_model(camera).with_noise_override(cfg.noise.depth).scaled(scale)
        self.T_base_camera = base_camera_transform(cfg.robot)
        self.T_base_imu = base_imu_transform(cfg.robot)
        self.calibration: WheelCalibration = nominal_calibration(
            cfg.robot, cfg.calibration_error, slip_noise_per_sqrt_m(cfg.noise.wheel, self.max_linear_m_s)
        )
        self.start_xy_yaw = tuple(start_xy_yaw) if start_xy_yaw is not None else script_for(world, cfg.robot).start_xy_yaw
        self.depth_scale = TUM_DEPTH_SCALE
        self._dt = 1.0 / cfg.robot.encoder_rate_hz
        self._chunk_s = CHUNK_STEPS * self._dt

        self._lock = threading.Condition()
        self._cmd = (0.0, 0.0)
        self._cmd_at = -math.inf  # monotonic time of the last command
        # motion state (owned by the motion thread once started)
        self._xy_yaw = np.array(self.start_xy_yaw, dtype=np.float64)
        self._v = self._w = 0.0
        self._counts = (0, 0)
        self._gyro_bias = np.asarray(cfg.noise.imu.gyro_bias_rad_s, dtype=np.float64)
        self._accel_bias = np.asarray(cfg.noise.imu.accel_bias_m_s2, dtype=np.float64)
        self._rng_drive = np.random.default_rng([seed, _STREAM_DRIVE])
        self._rng_imu = np.random.default_rng([seed, _STREAM_IMU])
        self._history: deque[tuple[float, float, float, float]] = deque()  # (t_s, x, y, yaw)
        self._history.append((0.0, *self._xy_yaw))
        # output
        self._heap: list[tuple[int, int, int, RigEvent]] = []
        self._seq = 0
        self._unresolved: deque[int] = deque()  # stamps of frames handed to the renderer, not yet done
        self._jobs: deque[tuple[int, int, npt.NDArray[np.float64]]] = deque()  # (k, stamp, T_world_camera)
        self._latest_frame_stamp = -1
        self._dropped = 0
        self._closed = False
        self._started = False
        self._t0 = 0.0
        self._threads: list[threading.Thread] = []
        self._error: BaseException | None = None
        self._bumper = None

    # --- what a run needs to know ------------------------------------------------------------
    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.camera.intrinsics

    def rig(self) -> Rig:
        """Nominal wheel calibration and the mounts, as a user of the robot knows them."""
        return Rig(self.calibration, self.T_base_camera.copy(), self.T_base_imu.copy())

    @property
    def dropped_frames(self) -> int:
        return self._dropped

    @property
    def start_stamp_ns(self) -> int:
        return self.config.start_stamp_ns

    def stamp_ns(self, t_s: float) -> int:
        return self.config.start_stamp_ns + int(round(t_s * 1e9))

    # --- commands ----------------------------------------------------------------------------
    def command(self, linear_m_s: float, angular_rad_s: float) -> tuple[float, float]:
        """Ask for a body velocity; returns it clamped to the limits. Holds for 0.5 s."""
        v, w = float(linear_m_s), float(angular_rad_s)
        if not (math.isfinite(v) and math.isfinite(w)):
            raise SimError(f"drive command must be finite numbers, got linear {linear_m_s!r}, angular {angular_rad_s!r}")
        v = min(max(v, -self.max_linear_m_s), self.max_linear_m_s)
        w = min(max(w, -self.max_angular_rad_s), self.max_angular_rad_s)
        with self._lock:
            self._cmd, self._cmd_at = (v, w), time.monotonic()
        return v, w

    def velocity(self) -> tuple[float, float]:
        """The base's true (linear m/s, angular rad/s) at the end of the latest simulated step."""
        with self._lock:
            return self._v, self._w

    def pose(self, stamp_ns: int | None = None) -> npt.NDArray[np.float64]:
        """True ``T_world_base`` (4x4): at the latest simulated instant, or at ``stamp_ns``
        (interpolated; clamped to the last two minutes simulated)."""
        with self._lock:
            if stamp_ns is None:
                xy_yaw = self._xy_yaw.copy()
            else:
                h = np.array(self._history)
                t = (int(stamp_ns) - self.config.start_stamp_ns) * 1e-9
                xy_yaw = interpolate_planar(h[:, 0], h[:, 1:], np.array([t]))[0]
        return planar_to_matrices(xy_yaw[None])[0]

    # --- the stream ---------------------------------------------------------------------------
    def events(self) -> Iterator[RigEvent]:
        """Ticks, IMU samples and frames in time order, paced to the wall clock, until ``close()``."""
        self._start()
        try:
            while True:
                e = self._next_event()
                if e is None:
                    return
                yield e
        finally:
            self.close()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._lock.notify_all()
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(timeout=5)

    def __enter__(self) -> "DrivenRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- internals ----------------------------------------------------------------------------
    def _due_in_s(self, stamp_ns: int) -> float:
        return (stamp_ns - self.config.start_stamp_ns) * 1e-9 - (time.monotonic() - self._t0)

    def _start(self) -> None:
        with self._lock:
            if self._started:
                raise SimError("DrivenRig.events() can be iterated once; make a new rig for a new run")
            self._started = True
            self._t0 = time.monotonic()
            # the first sample: everything at rest at t = 0
            self._push(WheelTicks(self.stamp_ns(0.0), 0, 0, seq=0))
        for name, target in (("sim-drive", self._motion_loop), ("sim-render", self._render_loop)):
            th = threading.Thread(target=self._guard(target), daemon=True, name=name)
            th.start()
            self._threads.append(th)

    def _guard(self, target):
        def run() -> None:
            try:
                target()
            except BaseException as e:  # handed to the consumer
                with self._lock:
                    self._error = e
                    self._closed = True
                    self._lock.notify_all()

        return run

    def _push(self, e: RigEvent) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (e.stamp_ns, _ORDER[type(e)], self._seq, e))

    def _next_event(self) -> RigEvent | None:
        frame_period_s = 1.0 / self.config.fps
        with self._lock:
            while True:
                if self._error is not None:
                    err, self._error = self._error, None
                    raise err
                if self._closed:
                    return None
                if self._heap:
                    stamp, order, _, e = self._heap[0]
                    blocked = bool(self._unresolved) and (self._unresolved[0], 2) < (stamp, order)
                    if not blocked:
                        due = self._due_in_s(stamp)
                        if due <= 0:
                            heapq.heappop(self._heap)
                            if isinstance(e, RgbdFrame) and self._latest_frame_stamp > stamp and self._due_in_s(self._latest_frame_stamp) <= 0:
                                self._dropped += 1  # the consumer is a whole frame behind: keep the newest
                                continue
                            return e
                        self._lock.wait(min(due, frame_period_s))
                        continue
                self._lock.wait(0.05)

    def _motion_loop(self) -> None:
        k = 0
        while True:
            with self._lock:
                if self._closed:
                    return
            # make chunk k one chunk ahead of the wall clock
            wait = k * self._chunk_s - self._chunk_s - (time.monotonic() - self._t0)
            if wait > 0:
                time.sleep(min(wait, 0.05))
                continue
            self._step_chunk(k)
            k += 1

    def _clearance_m(self, heading: float) -> float:
        """Free distance ahead of the body's edge along ``heading`` (inf when nothing is near)."""
        import open3d as o3d

        if self._bumper is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(self.world.vertices), o3d.core.Tensor(self.world.triangles.astype(np.uint32)))
            self._bumper = scene
        x, y, _ = self._xy_yaw
        rays, cosines = [], []
        for z in BUMPER_HEIGHTS_M:
            for a in BUMPER_ANGLES_RAD:
                rays.append((x, y, z, math.cos(heading + a), math.sin(heading + a), 0.0))
                cosines.append(math.cos(a))
        t = self._bumper.cast_rays(o3d.core.Tensor(np.array(rays, dtype=np.float32)))["t_hit"].numpy()
        ahead = np.where(np.isfinite(t), t, np.inf) * np.array(cosines)
        return float(ahead.min()) - BODY_RADIUS_M

    def _step_chunk(self, k: int) -> None:
        robot = self.config.robot
        with self._lock:
            (v_cmd, w_cmd), age = self._cmd, time.monotonic() - self._cmd_at
        if age > DEAD_MAN_S:
            v_cmd = w_cmd = 0.0
        v0, w0 = self._v, self._w
        # braking is allowed twice the driving acceleration
        a_lin = robot.max_accel_m_s2 * (2.0 if abs(v_cmd) < abs(v0) or v_cmd * v0 < 0 else 1.0)
        a_ang = robot.max_angular_accel_rad_s2 * (2.0 if abs(w_cmd) < abs(w0) or w_cmd * w0 < 0 else 1.0)
        moving = v_cmd if abs(v_cmd) > 1e-9 else v0
        if abs(moving) > 1e-9:
            heading = self._xy_yaw[2] + (0.0 if moving > 0 else math.pi)
            speed = max(abs(v0), abs(v_cmd))
            needed = speed * self._chunk_s + speed * speed / (2 * BRAKE_M_S2) + 0.02
            if self._clearance_m(heading) < needed:
                v_cmd = 0.0 if v_cmd * moving > 0 else v_cmd  # keep a command that backs away
                a_lin = max(a_lin, BRAKE_M_S2)
        profile = _ChunkProfile(self._chunk_s, (v0, v_cmd, a_lin), (w0, w_cmd, a_ang))
        rec = drive(profile, robot, self.config.noise.wheel, self._rng_drive)
        noise = self.config.noise.imu.model_copy(
            update={"gyro_bias_rad_s": tuple(self._gyro_bias), "accel_bias_m_s2": tuple(self._accel_bias)}
        )
        imu = simulate_imu(profile, rec, robot, noise, self._rng_imu)
        t_start = k * self._chunk_s
        world = compose_planar(tuple(self._xy_yaw), rec.odom_xy_yaw)  # (11, 3)
        times = t_start + rec.times_s
        cl, cr = self._counts
        end = profile.evaluate(np.array([self._chunk_s]))
        # frames due in [t_start, t_start + chunk)
        fps = self.config.fps
        k0 = int(math.ceil(t_start * fps - 1e-9))
        k1 = int(math.ceil((t_start + self._chunk_s) * fps - 1e-9))
        frame_jobs = []
        for fk in range(k0, k1):
            t = fk / fps
            xy_yaw = interpolate_planar(times, world, np.array([t]))
            frame_jobs.append((fk, self.stamp_ns(t), planar_to_matrices(xy_yaw)[0] @ self.T_base_camera))
        with self._lock:
            for i in range(1, len(rec.times_s)):
                self._push(WheelTicks(self.stamp_ns(times[i]), int(cl + rec.left_counts[i]), int(cr + rec.right_counts[i]), seq=k * CHUNK_STEPS + i))
            n_imu = len(imu.times_s) - 1  # the last sample is the next chunk's first
            for i in range(n_imu):
                self._push(ImuSample(self.stamp_ns(t_start + imu.times_s[i]), imu.gyro[i], imu.accel[i]))
            for job in frame_jobs:
                self._unresolved.append(job[1])
                self._jobs.append(job)
            self._counts = (int(cl + rec.left_counts[-1]), int(cr + rec.right_counts[-1]))
            self._xy_yaw = world[-1].copy()
            self._v, self._w = float(end["v"][0]), float(end["w"][0])
            self._gyro_bias, self._accel_bias = imu.gyro_bias[-1].copy(), imu.accel_bias[-1].copy()
            for i in range(1, len(times)):
                self._history.append((float(times[i]), *world[i]))
            while self._history and self._history[0][0] < times[-1] - HISTORY_S:
                self._history.popleft()
            self._lock.notify_all()

    def _render_loop(self) -> None:
        renderer = Renderer(self.world, self.camera.intrinsics)
        bank = NoiseBank(self.config.seed)
        period = 1.0 / self.config.fps
        noise = self.config.noise
        while True:
            with self._lock:
                while not self._jobs and not self._closed:
                    self._lock.wait(0.1)
                if self._closed:
                    return
                # a frame that could not be started before the next one was due is dropped
                while len(self._jobs) > 1 and self._due_in_s(self._jobs[1][1]) < 0:
                    _, stamp, _ = self._jobs.popleft()
                    self._unresolved.remove(stamp)
                    self._dropped += 1
                if self._due_in_s(self._jobs[0][1]) < -period:
                    _, stamp, _ = self._jobs.popleft()
                    self._unresolved.remove(stamp)
                    self._dropped += 1
                    self._lock.notify_all()
                    continue
                fk, stamp, T_world_camera = self._jobs.popleft()
            view = renderer.render(T_world_camera)
            rng = np.random.default_rng([self.config.seed, _STREAM_FRAME, fk])
            depth = apply_depth_noise(view.depth_m, view.cos_incidence, self.camera, noise.depth, rng, bank)
            colour = apply_colour_noise(view.colour, noise.colour, rng, bank)
            raw = np.clip(np.rint(depth * TUM_DEPTH_SCALE), 0, 65535).astype(np.uint16)
            frame = RgbdFrame(stamp, colour, raw, TUM_DEPTH_SCALE, self.camera.intrinsics, index=fk)
            with self._lock:
                self._unresolved.remove(stamp)
                self._push(frame)
                self._latest_frame_stamp = max(self._latest_frame_stamp, stamp)
                self._lock.notify_all()
