"""Procedural surface textures and the fixed lighting of the simulated worlds.

A :class:`Material` modulates the interpolated vertex colour of a triangle as a function of
the 3-D hit point, so texture detail costs nothing in mesh size: a wall can carry 5 cm noise
cells without being subdivided. Cells are hashed from integer coordinates, so the pattern is
fixed in the world (it moves with the scene, not with the camera) and the same for every run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

TextureKind = Literal["plain", "noise", "checker", "mosaic"]
_KINDS: tuple[str, ...] = ("plain", "noise", "checker", "mosaic")

# Light: a fixed direction plus ambient, so brightness is constant for a surface across frames.
_LIGHT_DIR = (np.array([0.3, 0.5, 0.81]) / np.linalg.norm([0.3, 0.5, 0.81])).astype(np.float32)
_AMBIENT = np.float32(0.62)


@dataclass(frozen=True)
class Material:
    """How a surface modulates its vertex colour.

    plain:   the vertex colour.
    noise:   brightness x (1 + amplitude * u), u uniform in [-1, 1] per ``cell_m`` cube,
             plus a second octave (``fine_cell_m``, ``fine_amplitude``).
    checker: brightness x (1 +- amplitude) on ``cell_m`` squares.
    mosaic:  each cell mixes the vertex colour with a random colour by ``amplitude``.
    """

    kind: TextureKind = "plain"
    cell_m: float = 0.1
    amplitude: float = 0.0
    fine_cell_m: float = 0.02
    fine_amplitude: float = 0.0
    salt: int = 0


def _hash01(cells: npt.NDArray[np.int32], salt: npt.NDArray[np.uint32]) -> npt.NDArray[np.float32]:
    """Deterministic pseudo-random value in [0, 1) per integer cell (N, 3); uint32 arithmetic wraps."""
    c = cells.astype(np.uint32)
    h = (c[:, 0] * np.uint32(73856093)) ^ (c[:, 1] * np.uint32(19349663)) ^ (c[:, 2] * np.uint32(83492791)) ^ salt
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)


class TriangleShader:
    """Colours hit points of a mesh: per-triangle material fields are gathered once per frame.

    vertices (V, 3), triangles (T, 3), vertex_colours (V, 3) in [0, 1], triangle_materials (T,).
    """

    def __init__(
        self,
        vertices: npt.NDArray[np.float32],
        triangles: npt.NDArray[np.int32],
        vertex_colours: npt.NDArray[np.float32],
        triangle_materials: npt.NDArray[np.int32],
        materials: tuple[Material, ...],
    ) -> None:
        mats = [materials[int(i)] for i in triangle_materials]
        v = vertices[triangles].astype(np.float64)  # (T, 3, 3)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        self.normals = n.astype(np.float32)
        # Cell scale per axis, 0 along the face's dominant normal axis: the coordinate across the
        # surface is dropped, so a wall lying exactly on a cell boundary does not flicker.
        keep = np.ones((len(mats), 3), dtype=np.float32)
        keep[np.arange(len(mats)), np.argmax(np.abs(n), axis=1)] = 0.0
        self.kind = np.array([_KINDS.index(m.kind) for m in mats], dtype=np.int8)
        self.inv_cell = keep * np.array([1.0 / m.cell_m for m in mats], dtype=np.float32)[:, None]
        self.inv_fine = keep * np.array([1.0 / m.fine_cell_m for m in mats], dtype=np.float32)[:, None]
        self.amplitude = np.array([m.amplitude if m.kind != "plain" else 0.0 for m in mats], dtype=np.float32)
        self.fine_amplitude = np.array([m.fine_amplitude if m.kind == "noise" else 0.0 for m in mats], dtype=np.float32)
        self.salt = (np.array([m.salt for m in mats], dtype=np.uint64) * np.uint64(2654435761) % np.uint64(2**32)).astype(np.uint32)
        self.light = (_AMBIENT + (1.0 - _AMBIENT) * np.abs(n @ _LIGHT_DIR.astype(np.float64))).astype(np.float32)
        corners = vertex_colours[triangles]  # (T, 3 corners, 3)
        self.uniform = bool(np.all(np.abs(corners - corners[:, :1]).max(axis=(1, 2)) < 1e-6))
        self.corner_colours = np.ascontiguousarray(corners, dtype=np.float32)
        self.first_colour = np.ascontiguousarray(corners[:, 0], dtype=np.float32)
        self._has_fine = bool(self.fine_amplitude.any())
        self._has_checker = bool((self.kind == 2).any())
        self._has_mosaic = bool((self.kind == 3).any())

    def base_colour(self, pid: npt.NDArray[np.intp], uv: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """Vertex colours interpolated at barycentric (u, v): c0 (1 - u - v) + c1 u + c2 v."""
        if self.uniform:
            return self.first_colour[pid]
        c = self.corner_colours[pid]
        w1, w2 = uv[:, 0:1], uv[:, 1:2]
        return c[:, 0] * (np.float32(1.0) - w1 - w2) + c[:, 1] * w1 + c[:, 2] * w2

    def shade(self, points: npt.NDArray[np.float32], pid: npt.NDArray[np.intp], uv: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """Colour of the hit points (N, 3) float32 in [0, 1], world-frame ``points`` (N, 3) on triangles ``pid``.

        Noise, checker and plain surfaces are computed for all pixels at once (plain has amplitude
        0); only mosaic pixels are textured as a subset.
        """
        rgb = self.base_colour(pid, uv)
        one, two = np.float32(1.0), np.float32(2.0)
        cells = np.floor(points * self.inv_cell[pid]).astype(np.int32)
        salt = self.salt[pid]
        amp = self.amplitude[pid]
        kind = self.kind[pid]
        signed = two * _hash01(cells, salt) - one
        if self._has_checker:
            parity = (cells.sum(axis=1) & 1).astype(np.float32)
            signed = np.where(kind == 2, two * parity - one, signed)
        f = one + amp * signed
        if self._has_fine:
            famp = self.fine_amplitude[pid]
            fine = np.floor(points * self.inv_fine[pid]).astype(np.int32)
            f += famp * (two * _hash01(fine, salt + np.uint32(1)) - one)
        if self._has_mosaic:
            mosaic = kind == 3
            f[mosaic] = one
            sel = np.nonzero(mosaic)[0]
            c, sa, a = cells[sel], salt[sel], amp[sel][:, None]
            rand = np.stack([_hash01(c, sa + np.uint32(j)) for j in range(3)], axis=1)
            rgb[sel] = (one - a) * rgb[sel] + a * rand
        f *= self.light[pid]
        rgb *= f[:, None]
        np.clip(rgb, 0.0, 1.0, out=rgb)
        return rgb
