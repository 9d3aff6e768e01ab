"""What a real Kinect v1 does that an ideal pinhole RGB-D camera does not (the hand-held replay).

Each term can be switched off on its own (``SensorRealism``), so that its share of the
tracking error can be measured (``bench/realism.py``):

* **capture times**: colour and depth are separate exposures; given real stamp lists
  (``fusemap simulate ... --stamps RGB_TXT,DEPTH_TXT``) each image is rendered at its own stamp.
* **rolling shutter** (colour): the rows are exposed one after the other over ``readout_s``; row
  ``v`` sees the world from the pose at ``stamp + (v / (H - 1) - 0.5) * readout_s`` (the stamp is
  the middle row's time). Rendered exactly: each row's rays leave from its own pose.
* **motion blur** (colour): each row integrates light over ``exposure_s``; approximated by the
  mean of ``blur_samples`` views across the exposure, each a warp of the rendered image by the
  camera's motion over that sub-interval through the rendered depth.
* **disparity quantisation** (depth): structured light measures disparity in steps of
  ``disparity_step_px`` and reports ``z = f b / d``, so depth comes in steps of
  ``z^2 step / (f b)`` (2.9 mm at 1 m, 11 mm at 2 m).
* **correlated depth error** (depth): disparity comes from matching a window of the speckle
  pattern, so neighbouring pixels share their error; a part ``correlated_share`` of the depth
  noise's variance is smooth over ``correlated_px`` pixels (the rest stays per pixel).

Kinect v1 defaults and where they come from:

* ``disparity_step_px = 1/8`` and ``f b = 580 px x 0.075 m``: Khoshelham and Elberink, "Accuracy
  and Resolution of Kinect Depth Data for Indoor Mapping Applications", Sensors 12(2), 2012
  (sub-pixel disparity in 1/8 px, IR focal length about 580 px, base line about 7.5 cm).
* ``readout_s`` 15 ms, ``exposure_s`` 3 ms: the colour camera is a rolling-shutter CMOS (Aptina
  MT9M112) whose read-out and auto-exposure times are not published; at 30 frames a second both
  are bounded by the 33 ms frame time. The values were chosen within those bounds against the
  real head (``bench/realism.py``; with 15 ms of exposure ORB no longer matches the blurred
  procedural textures at all). With the replay placed as the real camera was held (looking down
  at the lab's table, ``drivers.sim.handheld.placement``), the replay of tum_fr1_rpy_head's motion
  at its real stamps with every term on gives 0.86-0.88x the real head's per-frame translation
  RPE (4.76 against 5.45 mm; docs/ACCURACY.md, sixth pass).
* ``correlated_px``: the 9x9 correlation window of the PrimeSense block matcher (Khoshelham and
  Elberink, ibid.; Smisek et al., "3D with Kinect", ICCV workshops 2011).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation, Slerp

from drivers.sim.config import SimError
from slam.types import CameraIntrinsics


@dataclass(frozen=True)
class SensorRealism:
    """The real sensor's effects beyond per-pixel noise; zeros turn a term off."""

    readout_s: float = 0.0
    exposure_s: float = 0.0
    blur_samples: int = 5
    disparity_step_px: float = 0.0
    focal_baseline_px_m: float = 580.0 * 0.075
    correlated_share: float = 0.0
    correlated_px: int = 9

    def __post_init__(self) -> None:
        if not (0.0 <= self.readout_s <= 0.1 and 0.0 <= self.exposure_s <= 0.1):
            raise SimError(f"read-out and exposure must be 0-100 ms, got {1e3 * self.readout_s:g} and {1e3 * self.exposure_s:g} ms")
        if self.blur_samples < 1 or self.correlated_px < 1 or not (0.0 <= self.correlated_share <= 1.0):
            raise SimError("blur_samples and correlated_px must be >= 1 and correlated_share within 0..1")

    def with_times(self, readout_s: float | None = None, exposure_s: float | None = None) -> "SensorRealism":
        """The same with the read-out and/or exposure time set (None keeps the default)."""
        return replace(self, readout_s=self.readout_s if readout_s is None else readout_s,
                       exposure_s=self.exposure_s if exposure_s is None else exposure_s)


NONE = SensorRealism()
KINECT1 = SensorRealism(readout_s=0.015, exposure_s=0.003, disparity_step_px=1.0 / 8.0, correlated_share=0.5)

_DEFAULTS = {"kinect1": KINECT1}


def realism_for(camera: str) -> SensorRealism:
    """The defaults of a camera model (Kinect v1's as documented above; the others' terms are off)."""
    return _DEFAULTS.get(camera, NONE)


class PoseTrack:
    """Camera poses interpolated in time (positions linearly, rotations by slerp), seconds."""

    def __init__(self, times_s: npt.NDArray[np.float64], poses: npt.NDArray[np.float64]) -> None:
        keep = np.append(np.diff(times_s) > 0, True)
        self.t, P = np.asarray(times_s)[keep], np.asarray(poses)[keep]
        if len(self.t) < 2:
            raise SimError("a hand-held trajectory needs at least two poses at different times")
        self.P = P
        self._slerp = Slerp(self.t, Rotation.from_matrix(P[:, :3, :3]))

    def at(self, times_s: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(N, 4, 4) poses at ``times_s`` (clipped to the track's span)."""
        ts = np.clip(np.atleast_1d(np.asarray(times_s, dtype=np.float64)), self.t[0], self.t[-1])
        out = np.tile(np.eye(4), (len(ts), 1, 1))
        out[:, :3, :3] = self._slerp(ts).as_matrix()
        for k in range(3):
            out[:, k, 3] = np.interp(ts, self.t, self.P[:, k, 3])
        return out


def row_poses(track_at, t_s: float, height: int, readout_s: float) -> npt.NDArray[np.float64]:
    """(H, 4, 4) the pose each row of a rolling-shutter image is exposed from (middle row at ``t_s``)."""
    if readout_s <= 0:
        return np.repeat(track_at([t_s]), height, axis=0)
    return track_at(t_s + (np.arange(height) / max(height - 1, 1) - 0.5) * readout_s)


def motion_blur(
    colour: npt.NDArray[np.float32], depth_m: npt.NDArray[np.float32], K: CameraIntrinsics,
    T_mid_sub: npt.NDArray[np.float64],
) -> npt.NDArray[np.float32]:
    """The mean of the views from the sub-exposure poses ``T_mid_sub`` (S, 4, 4, in time order;
    each the camera at a sub-exposure time in the frame of the rendered mid-exposure camera), each
    a warp of ``colour`` (H, W, 3) through ``depth_m`` (0 = no surface: treated as 3 m away). The
    warp is computed exactly for the first and the last pose and linearly in between (the
    motion over one exposure is a few pixels)."""
    h, w = depth_m.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    z = np.where(depth_m > 0, depth_m, np.float32(3.0))
    x, y = (u - np.float32(K.cx)) / np.float32(K.fx) * z, (v - np.float32(K.cy)) / np.float32(K.fy) * z

    def warp(T: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        qx = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
        qy = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
        qz = np.maximum(R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2], np.float32(1e-3))
        return np.float32(K.fx) * qx / qz + np.float32(K.cx) - u, np.float32(K.fy) * qy / qz + np.float32(K.cy) - v

    n = len(T_mid_sub)
    if n == 1:
        a_x, a_y = warp(T_mid_sub[0])
        return cv2.remap(colour, u + a_x, v + a_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    a_x, a_y = warp(T_mid_sub[0])
    b_x, b_y = warp(T_mid_sub[-1])
    acc = np.zeros_like(colour)
    for i in range(n):
        f = np.float32(i / (n - 1))
        mx, my = u + a_x + f * (b_x - a_x), v + a_y + f * (b_y - a_y)
        acc += cv2.remap(colour, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return acc / np.float32(n)


def quantise_disparity(depth_m: npt.NDArray[np.float32], r: SensorRealism) -> npt.NDArray[np.float32]:
    """Depth read back from disparity rounded to ``r.disparity_step_px`` (0 stays 0)."""
    if r.disparity_step_px <= 0:
        return depth_m
    fb = np.float32(r.focal_baseline_px_m)
    d = np.where(depth_m > 0, fb / np.maximum(depth_m, np.float32(1e-6)), np.float32(0.0))
    step = np.float32(r.disparity_step_px)
    dq = np.rint(d / step) * step
    return np.where((depth_m > 0) & (dq > 0), fb / np.maximum(dq, step), np.float32(0.0)).astype(np.float32)


def correlated_noise(shape: tuple[int, int], window_px: int, rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """Unit-variance Gaussian noise smooth over about ``window_px`` pixels (a coarse grid, cubic upsampled)."""
    h, w = shape
    gh, gw = h // window_px + 3, w // window_px + 3
    g = rng.standard_normal((gh, gw), dtype=np.float32)
    up = cv2.resize(g, ((gw - 1) * window_px, (gh - 1) * window_px), interpolation=cv2.INTER_CUBIC)
    oy, ox = int(rng.integers(0, window_px)), int(rng.integers(0, window_px))
    f = up[oy : oy + h, ox : ox + w]
    return (f / np.float32(max(float(f.std()), 1e-6))).astype(np.float32)
