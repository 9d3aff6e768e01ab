"""Depth and colour noise applied to a rendered view.

Depth, in order:
1. flying pixels: where a pixel's depth differs from a 4-neighbour by more than
   ``flying_jump_m``, it takes (with ``flying_probability``) a value drawn uniformly between its
   own depth and that neighbour's, as time-of-flight and stereo sensors do at object edges;
2. Gaussian noise along the optical axis with ``sigma(z) = a + b * (z - z0)^2`` (the camera's law);
3. missing pixels: beyond the camera's range, at grazing incidence (drop probability ramps
   linearly from 0 at ``grazing_start_deg`` to 1 at ``grazing_full_deg``), and at random
   (``dropout_probability``). Missing pixels read 0.

Colour: a per-frame gain ``1 + N(0, gain_jitter)`` and Gaussian noise of ``sigma_dn`` 8-bit units.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from drivers.sim.camera import CameraModel
from drivers.sim.config import ColourNoiseConfig, DepthNoiseConfig


def _flying_pixels(depth: npt.NDArray[np.float32], jump_m: float, probability: float, rng: np.random.Generator) -> npt.NDArray[np.float32]:
    out = depth.copy()
    best = np.zeros_like(depth)  # the neighbour depth with the largest jump
    best_jump = np.zeros_like(depth)
    pad = np.pad(depth, 1, mode="edge")
    h, w = depth.shape
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dy : dy + h, dx : dx + w]
        jump = np.abs(nb - depth)
        better = (jump > best_jump) & (nb > 0) & (depth > 0)
        best = np.where(better, nb, best)
        best_jump = np.where(better, jump, best_jump)
    edge = np.nonzero((best_jump > jump_m).ravel() & (rng.random(depth.size) < probability))[0]
    if len(edge):
        f = rng.random(len(edge)).astype(np.float32)
        flat, nbs = out.ravel(), best.ravel()
        flat[edge] = flat[edge] + f * (nbs[edge] - flat[edge])
    return out


def apply_depth_noise(
    depth_m: npt.NDArray[np.float32],
    cos_incidence: npt.NDArray[np.float32],
    camera: CameraModel,
    cfg: DepthNoiseConfig,
    rng: np.random.Generator,
) -> npt.NDArray[np.float32]:
    """Noisy depth (H, W) float32 metres, 0 = no reading. With ``cfg.enabled`` false only the
    camera's range limits apply."""
    z = depth_m
    if cfg.enabled:
        if cfg.flying_probability > 0:
            z = _flying_pixels(z, cfg.flying_jump_m, cfg.flying_probability, rng)
        sigma = (camera.sigma_a_m + camera.sigma_b_per_m * (z - np.float32(camera.sigma_z0_m)) ** 2).astype(np.float32)
        z = z + sigma * rng.standard_normal(z.shape, dtype=np.float32)
    valid = (depth_m >= camera.min_range_m) & (depth_m <= camera.max_range_m)
    if cfg.enabled:
        c0 = math.cos(math.radians(cfg.grazing_start_deg))
        c1 = math.cos(math.radians(cfg.grazing_full_deg))
        p_drop = np.clip((c0 - cos_incidence) / max(c0 - c1, 1e-6), 0.0, 1.0) + cfg.dropout_probability
        valid &= rng.random(z.shape, dtype=np.float32) >= p_drop
    return np.where(valid & (z > 0), z, np.float32(0.0)).astype(np.float32)


def apply_colour_noise(colour: npt.NDArray[np.float32], cfg: ColourNoiseConfig, rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB from float colour in [0, 1]."""
    img = colour * np.float32(255.0)
    if cfg.enabled:
        gain = np.float32(1.0 + cfg.gain_jitter * rng.standard_normal())
        img = img * gain + np.float32(cfg.sigma_dn) * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
