"""Depth noise of a static scene: per-pixel mean and standard deviation over many frames, the
pixels that are mostly invalid, summary figures, and a fitted ``sigma(z) = a + b (z - z0)^2``
(the law the simulator and the fusion filter use).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from slam.types import InputError


@dataclass(frozen=True)
class DepthNoise:
    """mean_m, std_m: (H, W) float32 metres (NaN where invalid); invalid: (H, W) bool (a reading in
    fewer than ``min_valid`` of the frames); valid_fraction: (H, W) share of frames with a reading."""

    mean_m: npt.NDArray[np.float32]
    std_m: npt.NDArray[np.float32]
    invalid: npt.NDArray[np.bool_]
    valid_fraction: npt.NDArray[np.float32]
    frames: int

    def principal(self, share: float = 0.5) -> npt.NDArray[np.bool_]:
        """The centre ``share`` of the image (width and height), where the seed quoted its figure."""
        h, w = self.std_m.shape
        m = np.zeros((h, w), bool)
        dh, dw = int(h * (1 - share) / 2), int(w * (1 - share) / 2)
        m[dh : h - dh, dw : w - dw] = True
        return m & ~self.invalid

    def fit_sigma(self, bins: int = 20) -> tuple[float, float, float]:
        """(a, b, z0) of ``sigma = a + b (z - z0)^2`` fitted to the valid pixels' (mean, std),
        medians per depth bin, least squares on the quadratic."""
        ok = ~self.invalid & np.isfinite(self.std_m)
        z, s = self.mean_m[ok].astype(np.float64), self.std_m[ok].astype(np.float64)
        if z.size < 10:
            raise InputError("too few valid pixels to fit a noise model")
        edges = np.quantile(z, np.linspace(0, 1, bins + 1))
        zc, sc = [], []
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (z >= lo) & (z <= hi)
            if sel.sum() >= 10:
                zc.append(float(np.median(z[sel])))
                sc.append(float(np.median(s[sel])))
        if len(zc) < 3:
            raise InputError("the scene spans too few depths to fit sigma(z); show a slanted surface")
        c2, c1, c0 = np.polyfit(zc, sc, 2)
        if abs(c2) < 1e-12:
            return float(c0 + c1 * np.median(zc)), 0.0, float(np.median(zc))
        z0 = -c1 / (2 * c2)
        return float(c0 - c2 * z0**2), float(c2), float(z0)

    def summary(self) -> dict:
        p = self.principal()
        a, b, z0 = self.fit_sigma() if (~self.invalid).sum() >= 10 else (float("nan"),) * 3
        finite = self.std_m[p]
        return {
            "frames": self.frames,
            "invalid_fraction": float(self.invalid.mean()),
            "principal_std_median_m": float(np.nanmedian(finite)) if finite.size else float("nan"),
            "principal_std_p90_m": float(np.nanpercentile(finite, 90)) if finite.size else float("nan"),
            "principal_mean_median_m": float(np.nanmedian(self.mean_m[p])) if finite.size else float("nan"),
            "sigma_model": {"a_m": a, "b_per_m": b, "z0_m": z0, "law": "sigma = a + b (z - z0)^2"},
        }


def depth_noise(depths_m: Iterable[npt.NDArray[np.floating]], min_valid: float = 0.5) -> DepthNoise:
    """Statistics of a sequence of (H, W) depth images in metres (0 = no reading), one pass."""
    n = 0
    s1 = s2 = cnt = None
    for d in depths_m:
        d = np.asarray(d, dtype=np.float64)
        if s1 is None:
            s1, s2, cnt = np.zeros(d.shape), np.zeros(d.shape), np.zeros(d.shape)
            ref = d.mean() if d.size else 0.0  # shift for numerical stability
        if d.shape != s1.shape:
            raise InputError(f"frame {n} is {d.shape[1]}x{d.shape[0]}, the first was {s1.shape[1]}x{s1.shape[0]}")
        v = d > 0
        x = np.where(v, d - ref, 0.0)
        s1 += x
        s2 += x * x
        cnt += v
        n += 1
    if n < 2 or s1 is None:
        raise InputError(f"depth noise needs at least 2 frames of a static scene, got {n}")
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt
        var = (s2 - cnt * mean**2) / (cnt - 1)
    frac = (cnt / n).astype(np.float32)
    invalid = (frac < min_valid) | (cnt < 2)
    mean_m = np.where(invalid, np.nan, mean + ref).astype(np.float32)
    std_m = np.where(invalid, np.nan, np.sqrt(np.maximum(var, 0))).astype(np.float32)
    return DepthNoise(mean_m, std_m, invalid, frac, n)
