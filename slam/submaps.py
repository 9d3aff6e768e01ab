"""Submaps: one voxel-block grid per stretch of keyframes, placed in the world by the pose graph.

Each submap's grid is in the odometry frame the frames were integrated in; its placement
``T_world_odom`` follows its anchor keyframe through every pose-graph correction, so a loop
closure moves submaps rigidly and re-integrates nothing. Tracking and integration see only
the active submap. ``SubmapMap`` is a facade with the methods of ``slam.mapping.TsdfMap``
that the rest of the engine uses (``integrate``, ``raycast``, ``empty``, ``mesh``, ``save``,
``point_cloud``, ``grid``), so the pipeline's map works the same with or without submaps.

Memory: with a budget, the inactive submaps furthest from the camera are written to disk
(``TsdfMap.save``) and dropped from memory; they are read back, one at a time, to mesh the
whole map.

Meshing: each submap is meshed on its own and placed in the world; where submaps overlap, a
triangle is kept only from the submap that observed its place with the most weight, so a
surface seen by two submaps comes out once.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import tempfile
import weakref
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import open3d as o3d
import open3d.core as o3c

from slam.mapping import MapError, RaycastImages, TsdfMap
from slam.types import CameraIntrinsics

BYTES_PER_VOXEL = 4 + 2 + 6  # tsdf float32, weight uint16, colour 3 x uint16


def voxel_values(m: TsdfMap, points: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """(tsdf, weight) of the voxel nearest each (N, 3) point in the map's own frame; weight 0 where unallocated.

    A voxel (block b, local x, y, z) sits at (b * resolution + (x, y, z)) * voxel size; the
    attribute tensors are indexed [block, z, y, x].
    """
    res, vs = m.block_resolution, m.voxel_size_m
    n = len(points)
    tsdf = np.ones(n, np.float32)
    weight = np.zeros(n, np.float32)
    if n == 0 or m.grid.hashmap().size() == 0:
        return tsdf, weight
    lattice = np.floor(np.asarray(points) / vs + 0.5).astype(np.int64)
    block = np.floor_divide(lattice, res)
    local = lattice - block * res
    buf, found = m.grid.hashmap().find(o3c.Tensor(block.astype(np.int32), device=m.device))
    buf = buf.cpu().numpy().astype(np.int64)
    found = found.cpu().numpy().astype(bool)
    if not found.any():
        return tsdf, weight
    b, loc = buf[found], local[found]
    T = m.grid.attribute("tsdf").cpu().numpy().reshape(-1, res, res, res)
    W = m.grid.attribute("weight").cpu().numpy().reshape(-1, res, res, res)
    tsdf[found] = T[b, loc[:, 2], loc[:, 1], loc[:, 0]]
    weight[found] = W[b, loc[:, 2], loc[:, 1], loc[:, 0]]
    return tsdf, weight


class Submap:
    """One stretch of the map: a grid in its odometry frame and where that frame sits in the world."""

    def __init__(self, id: int, anchor_keyframe: int, tsdf: TsdfMap, T_world_odom: npt.NDArray[np.float64]) -> None:
        self.id = id
        self.anchor_keyframe = anchor_keyframe
        self.tsdf: TsdfMap | None = tsdf
        self.path: Path | None = None
        self.T_world_odom = np.array(T_world_odom, dtype=np.float64)
        self.blocks = 0
        self.capacity = 0  # blocks the grid has allocated memory for
        self.centre_odom = np.zeros(3)  # mean camera position of its keyframes, odometry frame
        self._centre_n = 0

    @property
    def in_memory(self) -> bool:
        return self.tsdf is not None

    def nbytes(self, block_resolution: int) -> int:
        return max(self.blocks, self.capacity) * block_resolution**3 * BYTES_PER_VOXEL

    def add_camera(self, p_odom: npt.NDArray[np.float64]) -> None:
        self._centre_n += 1
        self.centre_odom += (np.asarray(p_odom) - self.centre_odom) / self._centre_n

    def centre_world(self) -> npt.NDArray[np.float64]:
        return self.T_world_odom[:3, :3] @ self.centre_odom + self.T_world_odom[:3, 3]


_SPILL_PREFIX = "fusemap-submaps-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def own_spill_dir() -> Path:
    """A new folder for one map's spilled submaps in the temporary folder (``TMPDIR``), named for
    this machine and process. Folders there that this machine's processes left and that no longer
    run (an engine that crashed or was killed, or ended without its interpreter's teardown) are
    removed first: a submap is hundreds of MB. Another machine's folders (a container sharing the
    volume: its processes cannot be seen from here) are left alone."""
    root = Path(tempfile.gettempdir())
    mine = f"{_SPILL_PREFIX}{socket.gethostname()}-"
    named = re.compile(re.escape(mine) + r"(\d+)-")
    for old in root.glob(mine + "*"):
        m = named.match(old.name)
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            shutil.rmtree(old, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=f"{mine}{os.getpid()}-", dir=root))


class SubmapMap:
    """The pipeline's map as a set of submaps; the active one is tracked against and integrated."""

    def __init__(
        self,
        make_tsdf: Callable[[], TsdfMap],
        memory_budget_mb: float = 0.0,
        spill_dir: str | Path | None = None,
        mesh_weight_threshold: float = 3.0,
    ) -> None:
        self._make = make_tsdf
        self.memory_budget_mb = memory_budget_mb
        self._spill_dir = Path(spill_dir) if spill_dir else None
        self._remove_spill_dir: weakref.finalize | None = None  # set when this map made its own folder
        # called with the block keys of every integration into any submap (``TsdfMap.block_listeners``;
        # all submaps share the odometry frame, so a live view's block keys stay meaningful)
        self.block_listeners: list = []
        self.submaps: list[Submap] = [Submap(0, 0, self._new_tsdf(), np.eye(4))]
        self.generation = 0  # bumped whenever submaps move (a loop closure): a live view redraws
        self.spilled = 0
        self.loaded = 0
        self.mesh_weight_threshold = mesh_weight_threshold

    # -- the TsdfMap interface, on the active submap --------------------------------------------
    @property
    def active(self) -> Submap:
        return self.submaps[-1]

    @property
    def _tsdf(self) -> TsdfMap:
        t = self.active.tsdf
        assert t is not None  # the active submap never leaves memory
        return t

    @property
    def grid(self) -> o3d.t.geometry.VoxelBlockGrid:
        """The active submap's grid, in its odometry frame (placed in the world by ``T_world_active``)."""
        return self._tsdf.grid

    @property
    def T_world_active(self) -> npt.NDArray[np.float64]:
        return self.active.T_world_odom.copy()

    @property
    def voxel_size_m(self) -> float:
        return self._tsdf.voxel_size_m

    @property
    def block_resolution(self) -> int:
        return self._tsdf.block_resolution

    @property
    def device(self) -> o3c.Device:
        return self._tsdf.device

    @property
    def empty(self) -> bool:
        return self._tsdf.empty

    @property
    def frames_integrated(self) -> int:
        return sum(s.tsdf.frames_integrated for s in self.submaps if s.tsdf is not None)

    def integrate(
        self, depth: o3d.t.geometry.Image, colour: o3d.t.geometry.Image, intrinsics: CameraIntrinsics,
        T_odom_camera: npt.NDArray[np.float64], depth_scale: float,
    ) -> None:
        self._tsdf.integrate(depth, colour, intrinsics, T_odom_camera, depth_scale)
        h = self._tsdf.grid.hashmap()
        self.active.blocks, self.active.capacity = int(h.size()), int(h.capacity())

    def raycast(
        self, intrinsics: CameraIntrinsics, T_odom_camera: npt.NDArray[np.float64], depth_scale: float, colour: bool = True
    ) -> RaycastImages:
        return self._tsdf.raycast(intrinsics, T_odom_camera, depth_scale, colour)

    def _new_tsdf(self, tsdf: TsdfMap | None = None) -> TsdfMap:
        t = tsdf if tsdf is not None else self._make()
        t.block_listeners = self.block_listeners
        return t

    def use_first(self, tsdf: TsdfMap) -> None:
        """Make ``tsdf`` the first submap's grid (before anything was integrated)."""
        first = self.submaps[0]
        if len(self.submaps) == 1 and first.tsdf is not None and first.tsdf.empty:
            first.tsdf = self._new_tsdf(tsdf)

    # -- submaps --------------------------------------------------------------------------------
    def start_submap(self, anchor_keyframe: int, T_world_odom: npt.NDArray[np.float64]) -> Submap:
        """A new, empty active submap; the previous one stays as it is (and may go to disk)."""
        s = Submap(len(self.submaps), anchor_keyframe, self._new_tsdf(), T_world_odom)
        self.submaps.append(s)
        return s

    def place(self, placements: dict[int, npt.NDArray[np.float64]]) -> None:
        """New ``T_world_odom`` per submap id (after a pose-graph optimisation)."""
        for sid, T in placements.items():
            self.submaps[sid].T_world_odom = np.array(T, dtype=np.float64)
        self.generation += 1

    def memory_mb(self) -> float:
        return sum(s.nbytes(self.block_resolution) for s in self.submaps if s.in_memory) / 1e6

    def enforce_budget(self, camera_world: npt.NDArray[np.float64]) -> None:
        """Move the inactive submaps furthest from the camera to disk until the in-memory ones fit the budget."""
        if self.memory_budget_mb <= 0:
            return
        while self.memory_mb() > self.memory_budget_mb:
            inactive = [s for s in self.submaps[:-1] if s.in_memory]
            if not inactive:
                return
            far = max(inactive, key=lambda s: float(np.linalg.norm(s.centre_world() - camera_world)))
            self._spill(far)

    def _spill(self, s: Submap) -> None:
        if self._spill_dir is None:
            self._spill_dir = own_spill_dir()
            # removed by close(), when the map is collected, or at the interpreter's exit; a folder
            # left by a process that died is removed by the next map that spills (own_spill_dir)
            self._remove_spill_dir = weakref.finalize(self, shutil.rmtree, str(self._spill_dir), ignore_errors=True)
        self._spill_dir.mkdir(parents=True, exist_ok=True)
        assert s.tsdf is not None
        s.path = s.tsdf.save(self._spill_dir / f"submap_{s.id:04d}.npz")
        s.tsdf = None
        self.spilled += 1

    def _grid_of(self, s: Submap) -> TsdfMap:
        """The submap's grid, read back from disk when it was spilled (not kept in memory)."""
        if s.tsdf is not None:
            return s.tsdf
        if s.path is None:
            raise MapError(f"submap {s.id} is neither in memory nor on disk")
        self.loaded += 1
        return TsdfMap.load(s.path, device=str(self.device))

    def close(self) -> None:
        """Remove the spill folder this map created (a folder given to it stays)."""
        if self._remove_spill_dir is not None:
            self._remove_spill_dir()

    # -- whole-map outputs ------------------------------------------------------------------------
    def submap_mesh(self, s: Submap, weight_threshold: float = 3.0) -> o3d.t.geometry.TriangleMesh:
        """One submap's mesh, in the world."""
        m = self._grid_of(s)
        if m.grid.hashmap().size() == 0:
            return o3d.t.geometry.TriangleMesh()
        mesh = m.mesh(weight_threshold)
        return mesh.transform(o3c.Tensor(s.T_world_odom)) if len(mesh.vertex.positions) else mesh

    def mesh(self, weight_threshold: float = 3.0) -> o3d.t.geometry.TriangleMesh:
        """The whole map's mesh in the world: each place from the submap that saw it most.

        Each submap's grid is read once for its own mesh and once more (when it was spilled to
        disk) to judge the other submaps' triangles it overlaps: reads grow with the number of
        submaps, not with its square."""
        items = []
        for s in self.submaps:
            grid = self._grid_of(s)
            if grid.grid.hashmap().size() == 0:
                continue
            mesh = grid.mesh(weight_threshold)
            if len(mesh.vertex.positions) == 0 or len(mesh.triangle.indices) == 0:
                continue
            mesh = mesh.transform(o3c.Tensor(s.T_world_odom))
            P = mesh.vertex.positions.numpy().astype(np.float64)
            F = mesh.triangle.indices.numpy()
            centroids = P[F].mean(axis=1)
            items.append({"s": s, "mesh": mesh, "P": P, "F": F, "c": centroids, "lo": P.min(axis=0), "hi": P.max(axis=0),
                          "own": self._weight_in(s, centroids, grid), "keep": np.ones(len(F), dtype=bool)})
            del grid
        for other in items:
            t = other["s"]
            near = [it for it in items if it["s"] is not t
                    and not (np.any(other["hi"] < it["lo"]) or np.any(other["lo"] > it["hi"]))]
            if not near:
                continue
            grid = self._grid_of(t)
            for it in near:
                w = self._weight_in(t, it["c"], grid)
                own = it["own"]
                # the other submap wins where it saw the place more (ties: the older submap)
                it["keep"] &= ~((w > own) | ((w == own) & (w > 0) & (t.id < it["s"].id)))
            del grid
        parts: list[tuple[npt.NDArray, npt.NDArray, npt.NDArray | None, npt.NDArray | None]] = []
        for it in items:
            F = it["F"][it["keep"]]
            if len(F) == 0:
                continue
            mesh = it["mesh"]
            used, inv = np.unique(F, return_inverse=True)
            col = mesh.vertex.colors.numpy()[used] if "colors" in mesh.vertex else None
            nor = mesh.vertex.normals.numpy()[used] if "normals" in mesh.vertex else None
            parts.append((it["P"][used], inv.reshape(-1, 3), col, nor))
        out = o3d.t.geometry.TriangleMesh()
        if not parts:
            return out
        offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
        out.vertex.positions = o3c.Tensor(np.concatenate([p[0] for p in parts]).astype(np.float32))
        out.triangle.indices = o3c.Tensor(np.concatenate([p[1] + o for p, o in zip(parts, offsets)]).astype(np.int32))
        if all(p[2] is not None for p in parts):
            out.vertex.colors = o3c.Tensor(np.concatenate([p[2] for p in parts]).astype(np.float32))
        if all(p[3] is not None for p in parts):
            out.vertex.normals = o3c.Tensor(np.concatenate([p[3] for p in parts]).astype(np.float32))
        return out

    def _weight_in(self, s: Submap, points_world: npt.NDArray[np.float64], grid: TsdfMap | None = None) -> npt.NDArray[np.float32]:
        """Weight submap ``s`` holds near each world point (0 where it has none, or no surface there);
        ``grid``: its grid when already read."""
        Tinv = np.linalg.inv(s.T_world_odom)
        local = points_world @ Tinv[:3, :3].T + Tinv[:3, 3]
        tsdf, w = voxel_values(grid if grid is not None else self._grid_of(s), local)
        return np.where(np.abs(tsdf) < 0.999, w, 0.0).astype(np.float32)

    def point_cloud(self, weight_threshold: float = 3.0) -> o3d.t.geometry.PointCloud:
        pts, cols = [], []
        for s in self.submaps:
            m = self._grid_of(s)
            if m.grid.hashmap().size() == 0:
                continue
            pc = m.point_cloud(weight_threshold).transform(o3c.Tensor(s.T_world_odom))
            pts.append(pc.point.positions.numpy())
            if "colors" in pc.point:
                cols.append(pc.point.colors.numpy())
        out = o3d.t.geometry.PointCloud()
        if pts:
            out.point.positions = o3c.Tensor(np.concatenate(pts))
            if len(cols) == len(pts):
                out.point.colors = o3c.Tensor(np.concatenate(cols))
        return out

    def save(self, path: str | Path) -> Path:
        """Each submap's grid beside ``path`` (``<stem>_submaps/``) with its placement, and at ``path``
        the grid of the submap that holds the most blocks with the placements in ``submaps.json``."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        folder = path.with_name(path.stem + "_submaps")
        folder.mkdir(parents=True, exist_ok=True)
        index = []
        for s in self.submaps:
            p = self._grid_of(s).save(folder / f"submap_{s.id:04d}.npz")
            index.append({"id": s.id, "file": p.name, "anchor_keyframe": s.anchor_keyframe,
                          "T_world_odom": s.T_world_odom.tolist(), "blocks": s.blocks})
        (folder / "submaps.json").write_text(json.dumps({"submaps": index}, indent=2))
        biggest = max(self.submaps, key=lambda s: s.blocks)
        return self._grid_of(biggest).save(path)
