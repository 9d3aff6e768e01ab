"""The simulated worlds: corridor, lab and loop, as coloured triangle meshes.

World frame: z up, floor at z = 0. Geometry is fixed (it does not depend on the run's seed),
so every dataset of one world sees the same scene.

* ``corridor``: the long corridor of the thesis experiment. White, nearly textureless walls,
  2 m wide, 3 m high; a door recess at each end. ``door_centres`` are the centres of the two
  end doors' surfaces, 43.47 m apart along +x (door 0 at x = 0, door 1 at x = 43.47).
* ``lab``: a 8 x 6 m room full of furniture with strong texture, where vision does well.
* ``loop``: a rectangular corridor loop around a 10 x 6 m block (centreline 12 x 8 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import numpy.typing as npt

from drivers.sim.config import SimError, WorldName
from drivers.sim.mesh import MeshBuilder
from drivers.sim.texture import Material

CORRIDOR_DOOR_DISTANCE_M = 43.47


@dataclass(frozen=True)
class World:
    """A static scene.

    vertices (V, 3) float32 metres; triangles (T, 3) int32; vertex_colours (V, 3) float32 RGB in [0, 1];
    triangle_materials (T,) int32 into ``materials``.
    """

    name: str
    description: str
    vertices: npt.NDArray[np.float32]
    triangles: npt.NDArray[np.int32]
    vertex_colours: npt.NDArray[np.float32]
    triangle_materials: npt.NDArray[np.int32]
    materials: tuple[Material, ...]
    bounds_m: tuple[tuple[float, float, float], tuple[float, float, float]]
    door_centres: tuple[tuple[float, float, float], ...] = ()
    facts: dict[str, float] = field(default_factory=dict)

    def to_open3d(self):  # -> open3d.t.geometry.TriangleMesh
        """The mesh as an Open3D tensor TriangleMesh with per-vertex colours."""
        import open3d as o3d

        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(self.vertices)
        mesh.vertex.colors = o3d.core.Tensor(self.vertex_colours)
        mesh.triangle.indices = o3d.core.Tensor(self.triangles)
        return mesh

    @property
    def door_distance_m(self) -> float:
        """Distance between the first two door centres (the corridor's measured length)."""
        if len(self.door_centres) < 2:
            raise SimError(f"world {self.name!r} has no pair of end doors; only 'corridor' defines door_centres")
        return float(np.linalg.norm(np.subtract(self.door_centres[1], self.door_centres[0])))


def _finish(b: MeshBuilder, name: str, description: str, **kw) -> World:
    v, t, c, m = b.arrays()
    bounds = (tuple(float(x) for x in v.min(0)), tuple(float(x) for x in v.max(0)))
    return World(name, description, v, t, c, m, tuple(b.materials), bounds, **kw)


WHITE = (0.88, 0.88, 0.86)


def corridor() -> World:
    """Straight corridor, 43.47 m between the centres of the end doors."""
    L = CORRIDOR_DOOR_DISTANCE_M
    end_recess = 0.15
    half_w, H = 1.0, 3.0
    x0, x1 = end_recess, L - end_recess  # faces of the end walls
    b = MeshBuilder()
    wall_mat = Material("noise", cell_m=0.25, amplitude=0.012, fine_cell_m=0.04, fine_amplitude=0.006, salt=1)
    floor_mat = Material("noise", cell_m=0.08, amplitude=0.035, fine_cell_m=0.02, fine_amplitude=0.02, salt=2)
    ceil_mat = Material("noise", cell_m=0.3, amplitude=0.01, salt=3)
    door_mat = Material("noise", cell_m=0.05, amplitude=0.05, salt=4)
    floor_col, end_door_col, side_door_col = (0.56, 0.54, 0.50), (0.30, 0.40, 0.56), (0.50, 0.33, 0.18)
    door_half_w, door_h = 0.45, 2.0

    # floor and ceiling (the door recesses carry their own floor)
    b.quad([(x0, -half_w, 0), (x1, -half_w, 0), (x1, half_w, 0), (x0, half_w, 0)], floor_col, floor_mat)
    b.quad([(x0, -half_w, H), (x0, half_w, H), (x1, half_w, H), (x1, -half_w, H)], (0.93, 0.93, 0.92), ceil_mat)
    # ceiling lights: flush panels of a slightly different shade every 4 m
    for xc in np.arange(2.5, x1 - 1.0, 4.0):
        b.quad([(xc - 0.6, -0.15, H - 0.002), (xc + 0.6, -0.15, H - 0.002), (xc + 0.6, 0.15, H - 0.002), (xc - 0.6, 0.15, H - 0.002)],
               (0.99, 0.99, 0.95))

    # side walls with a few door recesses; wall coordinates run from the wall's origin
    side_doors_right = [(9.0, 10.0), (33.0, 34.0)]  # y = -half_w, x ranges
    side_doors_left = [(21.5, 22.5)]  # y = +half_w
    b.wall((x0, -half_w, 0), (1, 0, 0), x1 - x0, H, WHITE, wall_mat,
           openings=[(a - x0, c - x0, 0.0, 2.05) for a, c in side_doors_right], recess_m=0.12,
           door_colour=side_door_col, door_material=door_mat, jamb_colour=(0.80, 0.80, 0.78),
           floor_colour=floor_col, floor_material=floor_mat)
    b.wall((x1, half_w, 0), (-1, 0, 0), x1 - x0, H, WHITE, wall_mat,
           openings=[(x1 - c, x1 - a, 0.0, 2.05) for a, c in side_doors_left], recess_m=0.12,
           door_colour=side_door_col, door_material=door_mat, jamb_colour=(0.80, 0.80, 0.78),
           floor_colour=floor_col, floor_material=floor_mat)
    # skirting boards (10 cm high, 1.5 cm proud), broken at the side doors
    skirt_col, sk_h, sk_d = (0.72, 0.72, 0.70), 0.10, 0.015
    for y_wall, sign, doors in ((-half_w, 1.0, side_doors_right), (half_w, -1.0, side_doors_left)):
        edges = [x0] + [e for d in doors for e in d] + [x1]
        for xa, xb in zip(edges[0::2], edges[1::2]):
            ya, yb = sorted((y_wall, y_wall + sign * sk_d))
            b.box((xa, ya, 0.0), (xb, yb, sk_h), skirt_col)
    # two radiators under windows-less walls: the only other relief along the corridor
    b.box((15.0, -half_w, 0.15), (16.2, -half_w + 0.09, 0.75), (0.84, 0.84, 0.82))
    b.box((28.0, half_w - 0.09, 0.15), (29.2, half_w, 0.75), (0.84, 0.84, 0.82))

    # end walls with the recessed doors; door surfaces at x = 0 and x = L
    b.wall((x0, half_w, 0), (0, -1, 0), 2 * half_w, H, WHITE, wall_mat,
           openings=[(half_w - door_half_w, half_w + door_half_w, 0.0, door_h)], recess_m=end_recess,
           door_colour=end_door_col, door_material=door_mat, jamb_colour=(0.78, 0.78, 0.76),
           floor_colour=floor_col, floor_material=floor_mat)
    b.wall((x1, -half_w, 0), (0, 1, 0), 2 * half_w, H, WHITE, wall_mat,
           openings=[(half_w - door_half_w, half_w + door_half_w, 0.0, door_h)], recess_m=end_recess,
           door_colour=end_door_col, door_material=door_mat, jamb_colour=(0.78, 0.78, 0.76),
           floor_colour=floor_col, floor_material=floor_mat)
    # door handles
    b.box((0.0, -0.38, 0.98), (0.06, -0.26, 1.02), (0.75, 0.75, 0.78))
    b.box((L - 0.06, 0.26, 0.98), (L, 0.38, 1.02), (0.75, 0.75, 0.78))

    centres = ((0.0, 0.0, door_h / 2), (L, 0.0, door_h / 2))
    return _finish(
        b, "corridor",
        "straight white corridor, 2 m wide, 3 m high, 43.47 m between the centres of the two end doors",
        door_centres=centres,
        facts={"door_distance_m": L, "width_m": 2 * half_w, "height_m": H, "end_recess_m": end_recess},
    )


def _table(b: MeshBuilder, x: float, y: float, w: float, d: float, colour, mat: Material, h: float = 0.75) -> None:
    b.box((x, y, h - 0.04), (x + w, y + d, h), colour, mat)
    leg = 0.05
    for lx, ly in ((x, y), (x + w - leg, y), (x, y + d - leg), (x + w - leg, y + d - leg)):
        b.box((lx, ly, 0.0), (lx + leg, ly + leg, h - 0.04), (0.25, 0.25, 0.27))


def _shelf(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, w: float, d: float, h: float, along_x: bool) -> None:
    """Open shelf unit with items; ``along_x``: the unit's width runs along x (back against a y wall)."""
    wood, wood_mat = (0.62, 0.48, 0.32), Material("noise", cell_m=0.03, amplitude=0.12, salt=11)

    def B(u0, v0, z0, u1, v1, z1, col, mat=Material()):
        if along_x:
            b.box((x + u0, y + v0, z0), (x + u1, y + v1, z1), col, mat)
        else:
            b.box((x + v0, y + u0, z0), (x + v1, y + u1, z1), col, mat)

    t = 0.02
    B(0, 0, 0, t, d, h, wood, wood_mat)
    B(w - t, 0, 0, w, d, h, wood, wood_mat)
    levels = np.linspace(0.05, h - t, 5)
    for z in levels:
        B(t, 0, z, w - t, d, z + t, wood, wood_mat)
    for z in levels[:-1]:
        u = t + 0.02
        while u < w - 0.15:
            bw = float(rng.uniform(0.06, 0.25))
            bh = float(rng.uniform(0.10, 0.30))
            bd = float(rng.uniform(0.15, d - 0.03))
            col = tuple(float(c) for c in rng.uniform(0.1, 0.95, 3))
            mat = Material("mosaic", cell_m=0.03, amplitude=0.35, salt=int(rng.integers(100, 10000)))
            B(u, 0.01, z + t, min(u + bw, w - t - 0.01), 0.01 + bd, z + t + min(bh, levels[1] - levels[0] - 0.05), col, mat)
            u += bw + float(rng.uniform(0.01, 0.08))


def lab() -> World:
    """A 8 x 6 m laboratory with furniture and strongly textured surfaces."""
    rng = np.random.default_rng(20240607)  # fixed layout, independent of the run's seed
    X, Y, H = 8.0, 6.0, 2.8
    b = MeshBuilder()
    floor_mat = Material("checker", cell_m=0.3, amplitude=0.18, salt=21)
    floor_fine = Material("noise", cell_m=0.05, amplitude=0.12, fine_cell_m=0.015, fine_amplitude=0.08, salt=22)
    wall_mat = Material("noise", cell_m=0.06, amplitude=0.22, fine_cell_m=0.02, fine_amplitude=0.1, salt=23)
    b.quad([(0, 0, 0), (X, 0, 0), (X, Y, 0), (0, Y, 0)], (0.55, 0.5, 0.45), floor_mat)
    b.quad([(0.5, 0.5, 0.001), (X - 0.5, 0.5, 0.001), (X - 0.5, Y - 0.5, 0.001), (0.5, Y - 0.5, 0.001)], (0.45, 0.5, 0.55), floor_fine)
    b.quad([(0, 0, H), (0, Y, H), (X, Y, H), (X, 0, H)], (0.9, 0.9, 0.88), Material("noise", cell_m=0.6, amplitude=0.05, salt=24))
    wall_cols = [(0.80, 0.75, 0.62), (0.62, 0.72, 0.80), (0.78, 0.66, 0.66), (0.68, 0.78, 0.64)]
    b.wall((0, 0, 0), (1, 0, 0), X, H, wall_cols[0], wall_mat, openings=[(6.2, 7.2, 0.0, 2.05)], recess_m=0.12,
           floor_colour=(0.55, 0.5, 0.45), floor_material=floor_mat)
    b.wall((X, 0, 0), (0, 1, 0), Y, H, wall_cols[1], wall_mat)
    b.wall((X, Y, 0), (-1, 0, 0), X, H, wall_cols[2], wall_mat)
    b.wall((0, Y, 0), (0, -1, 0), Y, H, wall_cols[3], wall_mat)
    # posters and a whiteboard: thin textured boxes on the walls
    for i, (lo, hi) in enumerate([
        ((1.0, 0.0, 1.0), (2.2, 0.01, 1.9)), ((3.0, 0.0, 1.2), (3.8, 0.01, 2.0)),
        ((X - 0.01, 1.0, 0.9), (X, 2.8, 2.0)), ((2.0, Y - 0.01, 1.0), (3.5, Y, 2.1)),
        ((0.0, 3.5, 1.1), (0.01, 4.5, 1.9)), ((5.0, Y - 0.01, 1.3), (5.7, Y, 2.2)),
    ]):
        b.box(lo, hi, tuple(float(c) for c in rng.uniform(0.3, 0.9, 3)), Material("mosaic", cell_m=0.05, amplitude=0.6, salt=30 + i))
    # furniture around the walls, the middle (x 1.5-6, y 2-4) left free for the robot
    for i, (x, y, w, d) in enumerate([(1.2, 4.4, 1.6, 0.8), (3.4, 0.45, 1.6, 0.8), (6.3, 1.9, 0.8, 1.3)]):
        _table(b, x, y, w, d, (0.70, 0.62, 0.50), Material("noise", cell_m=0.04, amplitude=0.15, salt=40 + i))
        for _ in range(4):
            bw, bd, bh = rng.uniform(0.1, 0.4), rng.uniform(0.1, 0.35), rng.uniform(0.05, 0.35)
            px, py = x + rng.uniform(0.05, w - 0.05 - bw), y + rng.uniform(0.05, d - 0.05 - bd)
            b.box((px, py, 0.75), (px + bw, py + bd, 0.75 + bh), tuple(float(c) for c in rng.uniform(0.1, 0.95, 3)),
                  Material("mosaic", cell_m=0.025, amplitude=0.4, salt=int(rng.integers(100, 10000))))
    # shelves along the walls
    _shelf(b, rng, 0.3, Y - 0.45, 2.0, 0.4, 2.0, along_x=True)
    _shelf(b, rng, 3.6, Y - 0.45, 1.2, 0.4, 1.8, along_x=True)
    _shelf(b, rng, X - 0.45, 3.5, 1.8, 0.4, 2.0, along_x=False)
    # cabinets and boxes on the floor
    b.box((0.02, 0.5, 0.0), (0.6, 1.7, 1.1), (0.35, 0.45, 0.6), Material("noise", cell_m=0.05, amplitude=0.2, salt=50))
    b.box((X - 0.7, 0.3, 0.0), (X - 0.02, 0.9, 0.9), (0.6, 0.3, 0.25), Material("noise", cell_m=0.05, amplitude=0.2, salt=51))
    for i, (px, py) in enumerate([(1.0, 0.6), (2.0, 0.9), (5.3, 0.5), (5.2, 4.8), (6.0, 4.6), (0.5, 2.6), (0.7, 3.4), (3.0, 4.5)]):
        w, d, h = rng.uniform(0.3, 0.6, 3)
        b.box((px, py, 0.0), (px + w, py + d, h), tuple(float(c) for c in rng.uniform(0.2, 0.9, 3)),
              Material("mosaic", cell_m=0.05, amplitude=0.5, salt=60 + i))
    return _finish(b, "lab", "8 x 6 m laboratory with tables, shelves and strong texture", facts={"size_x_m": X, "size_y_m": Y, "height_m": H})


def loop() -> World:
    """A corridor loop around a block: centreline a 12 x 8 m rectangle from (0, 0) to (12, 8)."""
    CX, CY, half_w, H = 12.0, 8.0, 1.0, 2.6
    b = MeshBuilder()
    wall_mat = Material("noise", cell_m=0.1, amplitude=0.12, fine_cell_m=0.03, fine_amplitude=0.05, salt=71)
    floor_mat = Material("noise", cell_m=0.06, amplitude=0.15, fine_cell_m=0.02, fine_amplitude=0.06, salt=72)
    ox0, oy0, ox1, oy1 = -half_w, -half_w, CX + half_w, CY + half_w
    ix0, iy0, ix1, iy1 = half_w, half_w, CX - half_w, CY - half_w
    b.quad([(ox0, oy0, 0), (ox1, oy0, 0), (ox1, oy1, 0), (ox0, oy1, 0)], (0.5, 0.52, 0.55), floor_mat)
    b.quad([(ox0, oy0, H), (ox0, oy1, H), (ox1, oy1, H), (ox1, oy0, H)], (0.9, 0.9, 0.9))
    cols = [(0.85, 0.82, 0.72), (0.72, 0.80, 0.85), (0.85, 0.74, 0.74), (0.75, 0.84, 0.72)]
    # outer walls face inwards, the block's walls face outwards
    b.wall((ox0, oy0, 0), (1, 0, 0), ox1 - ox0, H, cols[0], wall_mat)
    b.wall((ox1, oy0, 0), (0, 1, 0), oy1 - oy0, H, cols[1], wall_mat)
    b.wall((ox1, oy1, 0), (-1, 0, 0), ox1 - ox0, H, cols[2], wall_mat)
    b.wall((ox0, oy1, 0), (0, -1, 0), oy1 - oy0, H, cols[3], wall_mat)
    b.box((ix0, iy0, 0.0), (ix1, iy1, H), (0.8, 0.8, 0.78), wall_mat)
    rng = np.random.default_rng(777)
    # posters on both sides of every leg, a light panel every 3 m
    for i in range(24):
        side = i % 4
        w, h = rng.uniform(0.5, 1.2), rng.uniform(0.5, 0.9)
        z0 = rng.uniform(0.8, 1.4)
        col = tuple(float(c) for c in rng.uniform(0.2, 0.9, 3))
        mat = Material("mosaic", cell_m=0.06, amplitude=0.55, salt=100 + i)
        if side == 0:  # along the bottom leg, alternating outer/inner wall
            x = rng.uniform(ox0 + 0.5, ox1 - 2)
            lo, hi = ((x, oy0, z0), (x + w, oy0 + 0.01, z0 + h)) if i % 8 < 4 else ((x, iy0 - 0.01, z0), (x + w, iy0, z0 + h))
        elif side == 1:
            y = rng.uniform(oy0 + 0.5, oy1 - 2)
            lo, hi = ((ox1 - 0.01, y, z0), (ox1, y + w, z0 + h)) if i % 8 < 4 else ((ix1, y, z0), (ix1 + 0.01, y + w, z0 + h))
        elif side == 2:
            x = rng.uniform(ox0 + 0.5, ox1 - 2)
            lo, hi = ((x, oy1 - 0.01, z0), (x + w, oy1, z0 + h)) if i % 8 < 4 else ((x, iy1, z0), (x + w, iy1 + 0.01, z0 + h))
        else:
            y = rng.uniform(oy0 + 0.5, oy1 - 2)
            lo, hi = ((ox0, y, z0), (ox0 + 0.01, y + w, z0 + h)) if i % 8 < 4 else ((ix0 - 0.01, y, z0), (ix0, y + w, z0 + h))
        b.box(lo, hi, col, mat)
    # a few boxes along the walls as geometric landmarks
    for x, y in [(4.0, oy0 + 0.05), (ox1 - 0.55, 3.0), (8.0, oy1 - 0.55), (ox0 + 0.05, 5.0), (9.0, iy0 - 0.45)]:
        b.box((x, y, 0.0), (x + 0.5, y + 0.4, 0.7), tuple(float(c) for c in rng.uniform(0.2, 0.8, 3)),
              Material("noise", cell_m=0.04, amplitude=0.3, salt=int(rng.integers(200, 900))))
    return _finish(b, "loop", "rectangular corridor loop, centreline 12 x 8 m, moderate texture",
                   facts={"centreline_x_m": CX, "centreline_y_m": CY, "width_m": 2 * half_w, "height_m": H})


WORLDS: dict[str, Callable[[], World]] = {"corridor": corridor, "lab": lab, "loop": loop}


def make_world(name: WorldName | str) -> World:
    try:
        return WORLDS[name]()
    except KeyError:
        raise SimError(f"unknown world {name!r}; choose one of {', '.join(WORLDS)}") from None
