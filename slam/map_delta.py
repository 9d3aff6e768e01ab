"""Incremental map updates: the surface of the voxel blocks that changed since the last look.

A live view cannot resend the whole map every second (a corridor's TSDF surface is millions of
points); it replaces the blocks integration touched. ``MapChangeTracker`` listens to
``TsdfMap.integrate`` (``TsdfMap.block_listeners``: the (K, 3) block coordinates each frame
wrote) and, when asked, samples the TSDF's zero crossing in those blocks only:

  1. take the block keys written since the last ``delta()`` (deduplicated), and the blocks just
     before them in x, y or z (their crossings with a written block moved too);
  2. copy those blocks and their positive neighbours (a crossing between a block's last voxel
     and the next block's first is found from both) into a small voxel-block grid;
  3. extract that grid's surface points (positions, normals, colours) with Open3D (when more
     than half the map changed, extract the whole map instead: cheaper than the copy);
  4. keep the points that fall in a changed block, thinned to one per ``point_stride`` voxels;
  5. return them grouped by block as a frozen ``MapDelta``.

Threading: the tracker belongs to the thread that owns the Open3D objects (a session's
mapping worker). That thread integrates frames and calls ``delta()`` about once a second;
``full_snapshot()`` (a newly connected viewer, or the naive full resend) reads the same map
and must be called from that thread too. ``MapDelta`` holds only NumPy arrays and may be
handed to any other thread.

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
from slam.types import InputError

# the 8 blocks whose voxels a block's crossings read: itself and its +x/+y/+z neighbours
_POSITIVE_NEIGHBOURS = np.array([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)], dtype=np.int64)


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

    # a delta of more than 1 / FULL_GRID_SHARE of the map's blocks is cut out of a full extraction
    FULL_GRID_SHARE = 2

    def __init__(self, tsdf: TsdfMap, weight_threshold: float = 3.0, point_stride: int = 2) -> None:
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
        """The surface of the blocks written since the last call; None when nothing was."""
        with self._lock:
            dirty, self._dirty = self._dirty, []
        if not dirty:
            return None
        t0 = time.perf_counter()
        written = unpack_keys(np.unique(np.concatenate(dirty))).astype(np.int64)
        # a block's crossings read its positive neighbours: the blocks just before a written one changed too
        around = np.unique(pack_keys((written[:, None, :] - _POSITIVE_NEIGHBOURS[None]).reshape(-1, 3)))
        _, found = self.tsdf.grid.hashmap().find(o3c.Tensor(unpack_keys(around), dtype=o3c.int32, device=self.tsdf.device))
        changed = np.union1d(pack_keys(written), around[found.cpu().numpy().astype(bool)])
        self._seq += 1
        return self._extract(changed, self._seq, t0, full=False)

    def full_snapshot(self) -> MapDelta:
        """The surface of every block of the map (for a viewer that just connected)."""
        t0 = time.perf_counter()
        h = self.tsdf.grid.hashmap()
        if h.size() == 0:
            keys = np.zeros(0, dtype=np.int64)
        else:
            idx = h.active_buf_indices().to(o3c.int64)
            keys = np.sort(pack_keys(h.key_tensor()[idx].cpu().numpy()))
        return self._extract(keys, self._seq, t0, full=True)

    # -- extraction ------------------------------------------------------------------------
    def _extract(self, changed: npt.NDArray[np.int64], seq: int, t0: float, full: bool) -> MapDelta:
        """Surface points of the blocks ``changed`` (packed keys, sorted, unique)."""
        tsdf = self.tsdf
        h = tsdf.grid.hashmap()
        map_blocks = int(h.size())
        P = np.zeros((0, 3), np.float32)
        C = np.zeros((0, 3), np.uint8)
        N = np.zeros((0, 3), np.float32)
        if len(changed) and map_blocks:
            if full or len(changed) * self.FULL_GRID_SHARE > map_blocks:
                # most of the map changed: extracting all of it costs less than copying it first
                pcd = tsdf.grid.extract_point_cloud(self.weight_threshold).cpu()
            else:
                pcd = self._extract_subgrid(changed)
            if pcd is not None and "positions" in pcd.point and len(pcd.point.positions) > 0:
                P = pcd.point.positions.numpy().astype(np.float32, copy=False)
                N = pcd.point.normals.numpy().astype(np.float32, copy=False) if "normals" in pcd.point else np.zeros_like(P)
                if "colors" in pcd.point:
                    c = pcd.point.colors.numpy()
                    C = np.clip(c * 255.0 + 0.5, 0, 255).astype(np.uint8) if c.dtype.kind == "f" else c.astype(np.uint8)
                else:
                    C = np.full(P.shape, 200, np.uint8)
        # each point belongs to the block its voxel lies in; thin to one per point_stride^3 voxels
        vox = np.floor(P / tsdf.voxel_size_m).astype(np.int64)
        block = pack_keys(np.floor_divide(vox, tsdf.block_resolution))
        pos = np.searchsorted(changed, block)
        pos_c = np.minimum(pos, max(len(changed) - 1, 0))
        keep = (pos < len(changed)) & (changed[pos_c] == block) if len(changed) else np.zeros(len(P), bool)
        if self.point_stride > 1 and len(P):
            # one point per cell, the same whichever extraction found it: the lowest in (x, y, z)
            cell = pack_keys(np.floor_divide(vox, self.point_stride))
            order = np.lexsort((P[:, 2], P[:, 1], P[:, 0], cell))
            lead = np.ones(len(order), bool)
            lead[1:] = cell[order][1:] != cell[order][:-1]
            first = np.zeros(len(P), bool)
            first[order[lead]] = True
            keep &= first
        P, C, N, pos = P[keep], C[keep], N[keep], pos[keep]
        order = np.lexsort((P[:, 2], P[:, 1], P[:, 0], pos))  # by block, then position: the same for any extraction
        bi = pos[order].astype(np.int32)
        counts = np.bincount(bi, minlength=len(changed)).astype(np.int32)
        return MapDelta(
            seq=seq,
            block_keys=unpack_keys(changed),
            points=np.ascontiguousarray(P[order]),
            colours=np.ascontiguousarray(C[order]),
            normals=np.ascontiguousarray(N[order]),
            block_index=bi,
            counts=counts,
            seconds=time.perf_counter() - t0,
            block_size_m=self.block_size_m,
            full=full,
            map_blocks=map_blocks,
        )

    def _extract_subgrid(self, changed: npt.NDArray[np.int64]) -> o3d.t.geometry.PointCloud | None:
        """Open3D's surface points of a grid holding the ``changed`` blocks and their positive neighbours."""
        tsdf = self.tsdf
        h = tsdf.grid.hashmap()
        keys = unpack_keys(changed).astype(np.int64)
        cand = np.unique(pack_keys((keys[:, None, :] + _POSITIVE_NEIGHBOURS[None]).reshape(-1, 3)))
        cand_keys = unpack_keys(cand)
        buf, found = h.find(o3c.Tensor(cand_keys, dtype=o3c.int32, device=tsdf.device))
        found_np = found.cpu().numpy().astype(bool)
        if not found_np.any():
            return None
        cand_keys = cand_keys[found_np]
        src = buf.cpu().numpy()[found_np].astype(np.int64)
        sub = o3d.t.geometry.VoxelBlockGrid(
            list(TsdfMap.ATTRS), [o3c.float32, o3c.uint16, o3c.uint16], [[1], [1], [3]],
            tsdf.voxel_size_m, tsdf.block_resolution, len(cand_keys) + 16, tsdf.device,
        )
        dst, _ = sub.hashmap().activate(o3c.Tensor(cand_keys, dtype=o3c.int32, device=tsdf.device))
        if tsdf.device.get_type() == o3c.Device.DeviceType.CPU:
            # NumPy views of the CPU buffers: Open3D's own indexed copy is ~100x slower here
            dst_np = dst.numpy().astype(np.int64)
            for name in TsdfMap.ATTRS:
                sub.attribute(name).numpy()[dst_np] = tsdf.grid.attribute(name).numpy()[src]
        else:
            src_t = o3c.Tensor(src, device=tsdf.device)
            dst = dst.to(o3c.int64)
            for name in TsdfMap.ATTRS:
                sub.attribute(name)[dst] = tsdf.grid.attribute(name)[src_t]
        return sub.extract_point_cloud(self.weight_threshold).cpu()
