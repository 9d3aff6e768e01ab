"""Incremental map updates: the surface of the voxel blocks that changed since the last look.

A live view cannot resend the whole map every second (a corridor's TSDF surface is millions of
points); it replaces the blocks integration touched. ``MapChangeTracker`` listens to
``TsdfMap.integrate`` (``TsdfMap.block_listeners``: the (K, 3) block coordinates each frame
wrote) and, when asked, samples the TSDF's zero crossing in those blocks only:

  1. take the block keys written since the last ``delta()`` (deduplicated), and the blocks just
     before them in x, y or z (their crossings with a written block moved too);
  2. read those blocks' TSDF, weight and colour every ``point_stride`` voxels (NumPy views of
     the grid's buffers), plus one face of samples from each +x, +y, +z neighbour;
  3. place a point at the interpolated zero crossing between each two neighbouring samples
     that were both observed more than ``weight_threshold`` times (as Open3D's extraction);
  4. return the points grouped by block as a frozen ``MapDelta``.

Sampling the zero crossing on a lattice of every second voxel costs a fraction of Open3D's
full-resolution ``extract_point_cloud`` (which a viewer would then have to thin) and lands on
the same surface (within 1.5 mm of Open3D's points on TUM fr1_desk, test_viewer_map_delta).

Threading: the tracker belongs to the thread that owns the Open3D objects (a session's
mapping worker). That thread integrates frames and calls ``delta()`` about once a second;
``full_snapshot()`` (a newly connected viewer, or the naive full resend) reads the same map
and must be called from that thread too. ``MapDelta`` holds only NumPy arrays and may be
handed to any other thread.

With loop closure the pipeline's map is a ``slam.submaps.SubmapMap``: integration writes the
active submap, whose grid a delta reads, its points placed in the world by ``T_world_active``
(block keys stay in the shared odometry frame); a block that older submaps in memory also hold
carries their surface too (placed by their own ``T_world_odom``), as a full snapshot does. When a loop closure moves the submaps (their
``generation`` changes), the next ``delta()`` is a full snapshot of every submap in memory,
each placed by its own ``T_world_odom``, for the viewer to redraw everything.

A block whose surface vanished (free space carved through it, or a block of free space that
never had one) is listed with a count of 0: a viewer removes what it drew for it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import open3d as o3d
import open3d.core as o3c

from slam.mapping import TsdfMap
from slam.submaps import SubmapMap
from slam.types import InputError

# a block's crossings also read one face of its +x, +y and +z neighbours
_FACE_NEIGHBOURS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.int64)


def pack_keys(keys: npt.NDArray[np.integer]) -> npt.NDArray[np.int64]:
    """One int64 per (N, 3) block coordinate (each within +-2^20 blocks), for set operations."""
    k = np.asarray(keys, dtype=np.int64).reshape(-1, 3) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def unpack_keys(packed: npt.NDArray[np.int64]) -> npt.NDArray[np.int32]:
    """The (N, 3) block coordinates of ``pack_keys``."""
    p = np.asarray(packed, dtype=np.int64)
    m = (1 << 21) - 1
    return (np.stack([(p >> 42) & m, (p >> 21) & m, p & m], axis=1) - (1 << 20)).astype(np.int32)


@dataclass(frozen=True)
class MapDelta:
    """The surface of some voxel blocks, to replace what a viewer drew for them.

    Points are sorted by block: block ``i``'s points are rows ``offsets[i]:offsets[i + 1]``.
    """

    seq: int  # 1, 2, ... per tracker (a full snapshot carries the seq of the last delta)
    block_keys: npt.NDArray[np.int32]  # (K, 3) block coordinates (block i spans key * block_size_m .. + block_size_m)
    points: npt.NDArray[np.float32]  # (N, 3) metres, world frame
    colours: npt.NDArray[np.uint8]  # (N, 3) RGB
    normals: npt.NDArray[np.float32]  # (N, 3) unit, world frame
    block_index: npt.NDArray[np.int32]  # (N,) which row of block_keys each point belongs to
    counts: npt.NDArray[np.int32]  # (K,) points per block; 0: the block has no surface now
    seconds: float  # time the extraction took
    block_size_m: float
    full: bool = False  # True: every block of the map (a snapshot), not only the changed ones
    map_blocks: int = 0  # blocks allocated in the whole map when this was taken

    @property
    def offsets(self) -> npt.NDArray[np.int64]:
        """(K + 1,) start of each block's points, and the end."""
        return np.concatenate([[0], np.cumsum(self.counts, dtype=np.int64)])

    @property
    def nbytes(self) -> int:
        """Geometry payload a viewer receives for it: positions, colours and block keys."""
        return int(self.points.nbytes + self.colours.nbytes + self.block_keys.nbytes)

    def blocks(self) -> Iterator[tuple[tuple[int, int, int], npt.NDArray[np.float32], npt.NDArray[np.uint8]]]:
        """(key, points (n, 3), colours (n, 3)) per block, empty arrays for a block without surface."""
        o = self.offsets
        for i, k in enumerate(self.block_keys):
            yield (int(k[0]), int(k[1]), int(k[2])), self.points[o[i]:o[i + 1]], self.colours[o[i]:o[i + 1]]


class MapChangeTracker:
    """Which voxel blocks of a ``TsdfMap`` changed, and their surface; see the module docstring."""

    def __init__(self, tsdf: TsdfMap | SubmapMap, weight_threshold: float = 3.0, point_stride: int = 2) -> None:
        if point_stride < 1 or tsdf.block_resolution % point_stride:
            raise InputError(
                f"point_stride must divide the block resolution ({tsdf.block_resolution}), got {point_stride}"
            )
        self.tsdf = tsdf
        self.weight_threshold = weight_threshold
        self.point_stride = point_stride
        self._lock = threading.Lock()
        self._dirty: list[npt.NDArray[np.int64]] = []
        self._seq = 0
        self._generation = getattr(tsdf, "generation", 0)
        tsdf.block_listeners.append(self._on_integrate)

    @property
    def block_size_m(self) -> float:
        return self.tsdf.voxel_size_m * self.tsdf.block_resolution

    def close(self) -> None:
        """Stop listening to the map."""
        if self._on_integrate in self.tsdf.block_listeners:
            self.tsdf.block_listeners.remove(self._on_integrate)

    def _on_integrate(self, blocks: o3c.Tensor) -> None:
        keys = pack_keys(blocks.cpu().numpy())
        with self._lock:
            self._dirty.append(keys)

    @property
    def pending_blocks(self) -> int:
        """Distinct blocks written since the last ``delta()``."""
        with self._lock:
            return len(np.unique(np.concatenate(self._dirty))) if self._dirty else 0

    def delta(self) -> MapDelta | None:
        """The surface of the blocks written since the last call; None when nothing was.

        When the map's submaps moved since the last call (a loop closure: ``generation`` of a
        ``slam.submaps.SubmapMap`` changed), the whole map is returned instead (``full``).
        """
        with self._lock:
            dirty, self._dirty = self._dirty, []
        generation = getattr(self.tsdf, "generation", 0)
        if generation != self._generation:
            self._generation = generation
            self._seq += 1
            return self._snapshot(self._seq)
        if not dirty:
            return None
        t0 = time.perf_counter()
        grid = self.tsdf.grid  # the active submap's, where integration writes
        written = unpack_keys(np.unique(np.concatenate(dirty)))
        _, exists = self._buf_indices(grid, written)  # free-space blocks that were never allocated drop out
        written = written[exists].astype(np.int64)
        # a block's crossings read its positive neighbours: the blocks just before a written one changed too
        around = np.unique(pack_keys((written[:, None, :] - _FACE_NEIGHBOURS[None]).reshape(-1, 3)))
        _, found = self._buf_indices(grid, unpack_keys(around))
        changed = np.union1d(pack_keys(written), around[found])
        self._seq += 1
        T = np.asarray(getattr(self.tsdf, "T_world_active", np.eye(4)), dtype=np.float64)
        parts = [(grid, T, changed)]
        # where older submaps hold the same blocks (the overlap with the previous stretch), their
        # surface joins the active one's: a block is not emptied by a submap that has just begun
        for g, Tg in self._grids():
            if g is grid:
                continue
            _, there = self._buf_indices(g, unpack_keys(changed))
            if there.any():
                parts.append((g, Tg, changed[there]))
        return self._extract(changed, parts, self._seq, t0, full=False)

    def full_snapshot(self) -> MapDelta:
        """The surface of every block of the map, every submap in memory included (for a viewer
        that just connected)."""
        return self._snapshot(self._seq)

    def _snapshot(self, seq: int) -> MapDelta:
        t0 = time.perf_counter()
        parts = []
        for grid, T in self._grids():
            h = grid.hashmap()
            if h.size() == 0:
                continue
            idx = h.active_buf_indices().to(o3c.int64)
            parts.append((grid, T, np.sort(pack_keys(h.key_tensor()[idx].cpu().numpy()))))
        keys = np.unique(np.concatenate([p[2] for p in parts])) if parts else np.zeros(0, np.int64)
        return self._extract(keys, parts, seq, t0, full=True)

    def _grids(self) -> list[tuple[o3d.t.geometry.VoxelBlockGrid, npt.NDArray[np.float64]]]:
        """(grid, T_world_grid) of each part of the map in memory: its submaps, or the map itself."""
        submaps = getattr(self.tsdf, "submaps", None)
        if submaps is None:
            return [(self.tsdf.grid, np.eye(4))]
        return [(sm.tsdf.grid, np.asarray(sm.T_world_odom, dtype=np.float64)) for sm in submaps if sm.tsdf is not None]

    # -- extraction ------------------------------------------------------------------------
    def _lattice(self, grid: o3d.t.geometry.VoxelBlockGrid, name: str, buf: npt.NDArray[np.int64]) -> np.ndarray:
        """Every ``point_stride``-th voxel of attribute ``name`` in the blocks at buffer rows ``buf``:
        (len(buf), n, n, n) or (len(buf), n, n, n, 3), indexed [z, y, x] inside a block. On the CPU
        it reads a NumPy view of the grid's buffer; on a GPU it gathers the blocks there first."""
        r, st = self.tsdf.block_resolution, self.point_stride
        a = grid.attribute(name)
        ch = (3,) if name == "color" else ()
        if self.tsdf.device.get_type() == o3c.Device.DeviceType.CPU:
            return a.numpy().reshape((-1, r, r, r) + ch)[:, ::st, ::st, ::st][buf]
        if len(buf) == 0:
            return np.zeros((0, r // st, r // st, r // st) + ch, np.float32)
        picked = a[o3c.Tensor(np.ascontiguousarray(buf, np.int64), device=self.tsdf.device)].cpu().numpy()
        return picked.reshape((-1, r, r, r) + ch)[:, ::st, ::st, ::st]

    def _buf_indices(
        self, grid: o3d.t.geometry.VoxelBlockGrid, keys: npt.NDArray[np.int32]
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        if len(keys) == 0:
            return np.zeros(0, np.int64), np.zeros(0, bool)
        buf, found = grid.hashmap().find(o3c.Tensor(np.ascontiguousarray(keys, np.int32), device=self.tsdf.device))
        return buf.cpu().numpy().astype(np.int64).reshape(-1), found.cpu().numpy().astype(bool).reshape(-1)

    def _extract(
        self, changed: npt.NDArray[np.int64], parts: list, seq: int, t0: float, full: bool,
    ) -> MapDelta:
        """Surface points of the blocks ``changed`` (packed keys, sorted, unique), gathered from
        ``parts``: (grid, T_world_grid, its packed keys among ``changed``) each."""
        map_blocks = int(sum(g.hashmap().size() for g, _ in self._grids()))
        keys = unpack_keys(changed)
        Ps, Cs, Ns, bis = [np.zeros((0, 3), np.float32)], [np.zeros((0, 3), np.uint8)], [np.zeros((0, 3), np.float32)], [np.zeros(0, np.int64)]
        for grid, T, sub in parts:
            if len(sub) == 0:
                continue
            P, C, N, bi = self._surface(grid, unpack_keys(sub))
            if not np.allclose(T, np.eye(4)):
                R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
                P, N = P @ R.T + t, N @ R.T
            Ps.append(P)
            Cs.append(C)
            Ns.append(N)
            bis.append(np.searchsorted(changed, sub[bi]))
        P, C, N, bi = np.concatenate(Ps), np.concatenate(Cs), np.concatenate(Ns), np.concatenate(bis)
        order = np.lexsort((P[:, 2], P[:, 1], P[:, 0], bi))  # by block, then position
        bi = bi[order].astype(np.int32)
        return MapDelta(
            seq=seq,
            block_keys=keys,
            points=np.ascontiguousarray(P[order], dtype=np.float32),
            colours=np.ascontiguousarray(C[order]),
            normals=np.ascontiguousarray(N[order], dtype=np.float32),
            block_index=bi,
            counts=np.bincount(bi, minlength=len(keys)).astype(np.int32),
            seconds=time.perf_counter() - t0,
            block_size_m=self.block_size_m,
            full=full,
            map_blocks=map_blocks,
        )

    def _surface(
        self, grid: o3d.t.geometry.VoxelBlockGrid, keys: npt.NDArray[np.int32]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Zero crossings of the TSDF sampled every ``point_stride`` voxels in the blocks ``keys``.

        Per block, an (n+1)^3 lattice of samples (n = R / stride): its own n^3 and one face of
        samples from each of its +x, +y, +z neighbours. Between two neighbouring samples both
        observed more than ``weight_threshold`` times and of opposite sign, the surface lies at the
        linear interpolation of the TSDF; the point takes the colour of the nearer sample and the
        normal of the lattice's forward-difference gradient. Returns points, colours, normals and
        each point's row in ``keys``.
        """
        r, st = self.tsdf.block_resolution, self.point_stride
        n = r // st
        buf, ok = self._buf_indices(grid, keys)
        K = len(keys)
        F = np.zeros((K, n + 1, n + 1, n + 1), np.float32)
        V = np.zeros((K, n + 1, n + 1, n + 1), bool)  # observed often enough
        Cs = np.zeros((K, n, n, n, 3), np.uint16)
        b = buf[ok]
        F[ok, :n, :n, :n] = self._lattice(grid, "tsdf", b)
        V[ok, :n, :n, :n] = self._lattice(grid, "weight", b) > self.weight_threshold
        Cs[ok] = self._lattice(grid, "color", b)
        # one face from each positive neighbour: lattice index [z, y, x]
        for axis, e in ((2, (1, 0, 0)), (1, (0, 1, 0)), (0, (0, 0, 1))):
            nb, found = self._buf_indices(grid, (keys.astype(np.int64) + np.array(e)).astype(np.int32))
            rows = np.nonzero(ok & found)[0]
            src = nb[rows]
            face_dst: list = [slice(0, n)] * 3
            face_dst[axis] = n
            face_src: list = [slice(0, n)] * 3
            face_src[axis] = 0
            fd = (rows, *face_dst)
            F[fd] = self._lattice(grid, "tsdf", src)[(slice(None), *face_src)]
            V[fd] = self._lattice(grid, "weight", src)[(slice(None), *face_src)] > self.weight_threshold
        V[:, :, :, :] &= np.abs(F) < 1.0  # +-1: truncated (free space or unobserved beyond the band)
        f0 = F[:, :n, :n, :n]
        v0 = V[:, :n, :n, :n]
        grad = np.stack([F[:, :n, :n, 1:] - f0, F[:, :n, 1:, :n] - f0, F[:, 1:, :n, :n] - f0], axis=-1)  # x, y, z
        origin = keys.astype(np.float64) * r  # voxel coordinates of each block's corner
        zz, yy, xx = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
        pts, cols, nors, rows_out = [], [], [], []
        for ax, (f1, v1) in enumerate(((F[:, :n, :n, 1:], V[:, :n, :n, 1:]), (F[:, :n, 1:, :n], V[:, :n, 1:, :n]),
                                       (F[:, 1:, :n, :n], V[:, 1:, :n, :n]))):
            hit = v0 & v1 & ((f0 > 0) != (f1 > 0))
            k, z, y, x = np.nonzero(hit)
            if len(k) == 0:
                continue
            a0, a1 = f0[k, z, y, x], f1[k, z, y, x]
            t = a0 / (a0 - a1)
            loc = np.stack([xx[z, y, x], yy[z, y, x], zz[z, y, x]], axis=1).astype(np.float64)
            loc[:, ax] += t
            pts.append((origin[k] + st * loc) * self.tsdf.voxel_size_m)
            # colour of the nearer sample (the far one may sit in a neighbour block)
            near = t < 0.5
            c = Cs[k, z, y, x].astype(np.float32)
            far = np.array([z, y, x]).T.copy()
            far[:, 2 - ax] = np.minimum(far[:, 2 - ax] + 1, n - 1)
            c_far = Cs[k, far[:, 0], far[:, 1], far[:, 2]].astype(np.float32)
            cols.append(np.where(near[:, None], c, c_far))
            g = grad[k, z, y, x]
            nors.append(g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-9))
            rows_out.append(k)
        if not pts:
            return (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros((0, 3), np.float32),
                    np.zeros(0, np.int64))
        return (np.concatenate(pts).astype(np.float32), np.clip(np.concatenate(cols), 0, 255).astype(np.uint8),
                np.concatenate(nors).astype(np.float32), np.concatenate(rows_out))
