"""Building world meshes from axis-aligned boxes, quads and walls with door openings."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import numpy.typing as npt

from drivers.sim.texture import Material

Vec3 = Sequence[float]


class MeshBuilder:
    """Accumulates triangles with per-vertex colours and a material per triangle."""

    def __init__(self) -> None:
        self._vertices: list[npt.NDArray[np.float64]] = []
        self._colours: list[npt.NDArray[np.float64]] = []
        self._triangles: list[npt.NDArray[np.int64]] = []
        self._tri_material: list[npt.NDArray[np.int64]] = []
        self.materials: list[Material] = []
        self._n = 0

    def material(self, m: Material) -> int:
        """Index of ``m`` in the material table (added if new)."""
        if m not in self.materials:
            self.materials.append(m)
        return self.materials.index(m)

    def quad(self, corners: npt.ArrayLike, colour: Vec3, material: Material = Material()) -> None:
        """A planar quad from 4 corners in order around its edge."""
        c = np.asarray(corners, dtype=np.float64).reshape(4, 3)
        self._add(c, np.array([[0, 1, 2], [0, 2, 3]]), colour, material)

    def quad_colours(self, corners: npt.ArrayLike, colours: npt.ArrayLike, material: Material = Material()) -> None:
        """A quad with its own colour at each corner (interpolated across it)."""
        c = np.asarray(corners, dtype=np.float64).reshape(4, 3)
        self._add(c, np.array([[0, 1, 2], [0, 2, 3]]), np.asarray(colours, dtype=np.float64).reshape(4, 3), material)

    def box(self, lo: Vec3, hi: Vec3, colour: Vec3, material: Material = Material()) -> None:
        """An axis-aligned box between corners ``lo`` and ``hi``."""
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        v = np.array(
            [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]
        )
        faces = np.array(
            [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
             [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
        )
        self._add(v, faces, colour, material)

    def wall(
        self,
        origin: Vec3,
        u_axis: Vec3,
        length_m: float,
        height_m: float,
        colour: Vec3,
        material: Material = Material(),
        openings: Sequence[tuple[float, float, float, float]] = (),
        recess_m: float = 0.15,
        door_colour: Vec3 = (0.45, 0.28, 0.15),
        door_material: Material = Material(),
        jamb_colour: Vec3 | None = None,
        floor_colour: Vec3 | None = None,
        floor_material: Material = Material(),
    ) -> None:
        """A vertical wall from ``origin`` along horizontal ``u_axis`` with door openings.

        openings: (u0, u1, v0, v1) rectangles in wall coordinates (metres along the wall, metres up).
        Each opening is closed by a door set back ``recess_m`` behind the wall: the door lies at
        ``origin + u*.. - n*recess`` where ``n = (-u_y, u_x, 0)`` is the wall's front normal (the
        side the room is on). Jambs, lintel and the recess's floor (``floor_colour``) close the gap.
        """
        o = np.asarray(origin, dtype=np.float64)
        u = np.asarray(u_axis, dtype=np.float64)
        u = u / np.linalg.norm(u)
        v = np.array([0.0, 0.0, 1.0])
        n = np.array([-u[1], u[0], 0.0])
        jamb = door_colour if jamb_colour is None else jamb_colour

        def P(a: float, b: float, depth: float = 0.0) -> npt.NDArray[np.float64]:
            return o + a * u + b * v - depth * n

        ops = sorted(openings)
        cursor = 0.0
        for u0, u1, v0, v1 in ops:
            if u0 > cursor:
                self.quad([P(cursor, 0), P(u0, 0), P(u0, height_m), P(cursor, height_m)], colour, material)
            if v1 < height_m:
                self.quad([P(u0, v1), P(u1, v1), P(u1, height_m), P(u0, height_m)], colour, material)
            if v0 > 0:
                self.quad([P(u0, 0), P(u1, 0), P(u1, v0), P(u0, v0)], colour, material)
            d = recess_m
            self.quad([P(u0, v0, d), P(u1, v0, d), P(u1, v1, d), P(u0, v1, d)], door_colour, door_material)
            self.quad([P(u0, v0), P(u0, v0, d), P(u0, v1, d), P(u0, v1)], jamb)
            self.quad([P(u1, v0), P(u1, v0, d), P(u1, v1, d), P(u1, v1)], jamb)
            self.quad([P(u0, v1), P(u1, v1), P(u1, v1, d), P(u0, v1, d)], jamb)
            # the recess's floor (door down to the floor) or sill
            self.quad([P(u0, v0), P(u1, v0), P(u1, v0, d), P(u0, v0, d)],
                      floor_colour if (v0 <= 0 and floor_colour is not None) else jamb,
                      floor_material if v0 <= 0 else Material())
            cursor = u1
        if cursor < length_m:
            self.quad([P(cursor, 0), P(length_m, 0), P(length_m, height_m), P(cursor, height_m)], colour, material)

    def _add(self, vertices: npt.NDArray[np.float64], faces: npt.NDArray[np.int64], colour: npt.ArrayLike, material: Material) -> None:
        col = np.asarray(colour, dtype=np.float64)
        if col.ndim == 1:
            col = np.broadcast_to(col, vertices.shape)
        self._vertices.append(vertices)
        self._colours.append(np.asarray(col, dtype=np.float64))
        self._triangles.append(faces + self._n)
        self._tri_material.append(np.full(len(faces), self.material(material)))
        self._n += len(vertices)

    def arrays(self) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32], npt.NDArray[np.float32], npt.NDArray[np.int32]]:
        """(vertices (V,3) f32, triangles (T,3) i32, vertex colours (V,3) f32 in [0,1], triangle materials (T,) i32)."""
        return (
            np.concatenate(self._vertices).astype(np.float32),
            np.concatenate(self._triangles).astype(np.int32),
            np.clip(np.concatenate(self._colours), 0, 1).astype(np.float32),
            np.concatenate(self._tri_material).astype(np.int32),
        )
