"""TSDF map on Open3D's VoxelBlockGrid: integrate, ray cast, extract, save and load."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import open3d as o3d
import open3d.core as o3c

from slam.config import MappingConfig
from slam.types import CameraIntrinsics, SlamError


class MapError(SlamError):
    """The map could not be saved, loaded or extracted."""


def intrinsic_tensor(K: CameraIntrinsics) -> o3c.Tensor:
    return o3c.Tensor(K.matrix, dtype=o3c.float64)


def extrinsic_tensor(T_world_camera: npt.NDArray[np.float64]) -> o3c.Tensor:
    """Open3D's extrinsic is world-to-camera."""
    return o3c.Tensor(np.linalg.inv(T_world_camera), dtype=o3c.float64)


def range_down_factor(width_px: int) -> int:
    """Down-sampling of Open3D's ray-cast range map: its default 8 for VGA-sized images, less for small ones.

    Open3D 0.20 on the CPU can stall inside the range estimation of ``ray_cast`` once a
    frustum needs more 16x16 range fragments than it pre-allocated, which happens with small
    images (256 px wide at factor 8, e.g. a half-resolution Kinect v2). A range map at least
    64 px wide keeps it out of that path.
    """
    return int(max(1, min(8, width_px // 64)))


@dataclass(frozen=True)
class RaycastImages:
    """Model images rendered from a pose: depth (H, W) float in depth units and colour (H, W, 3) float."""

    depth: o3d.t.geometry.Image
    colour: o3d.t.geometry.Image
    intrinsics: CameraIntrinsics


class TsdfMap:
    """A coloured TSDF on a sparse voxel-block grid; frames are uint16 depth (with its scale) + uint8 colour."""

    ATTRS = ("tsdf", "weight", "color")

    def __init__(
        self,
        voxel_size_m: float = 3.0 / 512,
        block_resolution: int = 16,
        block_count: int = 40000,
        trunc_voxels: float = 8.0,
        depth_max_m: float = 3.0,
        raycast_depth_min_m: float = 0.1,
        raycast_weight_threshold: float = -1.0,
        device: str = "CPU:0",
        grid: o3d.t.geometry.VoxelBlockGrid | None = None,
        max_blocks: int = 200000,
    ) -> None:
        self.device = o3c.Device(device)
        self.voxel_size_m = voxel_size_m
        self.block_resolution = block_resolution
        self.trunc_voxels = trunc_voxels
        self.depth_max_m = depth_max_m
        self.raycast_depth_min_m = raycast_depth_min_m
        self.raycast_weight_threshold = raycast_weight_threshold
        self.grid = grid or o3d.t.geometry.VoxelBlockGrid(
            list(self.ATTRS),
            [o3c.float32, o3c.uint16, o3c.uint16],
            [[1], [1], [3]],
            voxel_size_m,
            block_resolution,
            block_count,
            self.device,
        )
        self.max_blocks = max_blocks
        self.frames_integrated = 0
        self._frustum_blocks: o3c.Tensor | None = None

    @classmethod
    def from_config(cls, cfg: MappingConfig, device: str = "CPU:0") -> "TsdfMap":
        return cls(
            cfg.voxel_size_m,
            cfg.block_resolution,
            cfg.block_count,
            cfg.trunc_voxels,
            cfg.depth_max_m,
            cfg.raycast_depth_min_m,
            cfg.raycast_weight_threshold,
            device,
            max_blocks=cfg.max_blocks,
        )

    @property
    def empty(self) -> bool:
        return self.frames_integrated == 0

    def integrate(
        self,
        depth: o3d.t.geometry.Image,
        colour: o3d.t.geometry.Image,
        intrinsics: CameraIntrinsics,
        T_world_camera: npt.NDArray[np.float64],
        depth_scale: float,
    ) -> None:
        """Fuse one frame (uint16 depth at depth_scale units/m, uint8 RGB, both on the map's device)."""
        K = intrinsic_tensor(intrinsics)
        E = extrinsic_tensor(T_world_camera)
        blocks = self.grid.compute_unique_block_coordinates(depth, K, E, depth_scale, self.depth_max_m, self.trunc_voxels)
        try:
            self.grid.integrate(blocks, depth, colour, K, E, depth_scale, self.depth_max_m, self.trunc_voxels)
        except RuntimeError as e:
            raise MapError(
                f"TSDF integration failed ({e}); if the voxel-block budget ran out, raise mapping.block_count "
                "or coarsen mapping.voxel_size_m"
            ) from e
        self._frustum_blocks = blocks
        self.frames_integrated += 1
        n = self.grid.hashmap().size()
        if n > self.max_blocks:
            raise MapError(
                f"the map holds {n} voxel blocks, over its budget of {self.max_blocks} "
                f"(about {n * self.block_resolution**3 * 12 / 1e9:.1f} GB): tracking may have diverged (see the lost "
                "frames) or the scene is larger than the budget; raise mapping.max_blocks or coarsen mapping.voxel_size_m"
            )

    def raycast(
        self, intrinsics: CameraIntrinsics, T_world_camera: npt.NDArray[np.float64], depth_scale: float, colour: bool = True
    ) -> RaycastImages:
        """Render the model's depth (and colour) as seen from a pose, within the last frustum's blocks."""
        if self._frustum_blocks is None:
            raise MapError("the map is empty: integrate a frame before ray casting")
        attrs = ["depth", "color"] if colour else ["depth"]
        weight = self.raycast_weight_threshold
        if weight < 0:
            weight = float(min(self.frames_integrated, 3))
        out = self.grid.ray_cast(
            self._frustum_blocks,
            intrinsic_tensor(intrinsics),
            extrinsic_tensor(T_world_camera),
            intrinsics.width,
            intrinsics.height,
            attrs,
            depth_scale,
            self.raycast_depth_min_m,
            self.depth_max_m,
            weight,
            self.trunc_voxels,
            range_down_factor(intrinsics.width),
        )
        depth = o3d.t.geometry.Image(out["depth"])
        col = o3d.t.geometry.Image(out["color"]) if colour else o3d.t.geometry.Image(out["depth"])
        return RaycastImages(depth, col, intrinsics)

    # Open3D 0.20's marching cubes crashes the process (SIGSEGV, not an exception) on grids of
    # some tens of thousands of blocks (seen at 43k and 54k, 6 GB resident of 24); larger maps
    # are meshed in slabs of at most this many blocks.
    MESH_CHUNK_BLOCKS = 16384

    def mesh(self, weight_threshold: float = 3.0) -> o3d.t.geometry.TriangleMesh:
        try:
            if self.grid.hashmap().size() > self.MESH_CHUNK_BLOCKS:
                return self._mesh_in_slabs(weight_threshold)
            return self.grid.extract_triangle_mesh(weight_threshold).cpu()
        except RuntimeError as e:
            raise MapError(f"mesh extraction failed ({e}); is the map empty?") from e

    def _mesh_in_slabs(self, weight_threshold: float) -> o3d.t.geometry.TriangleMesh:
        """Mesh slabs of whole block columns along x, each with a one-block halo so the cells at
        its faces see their neighbours; a triangle belongs to the slab its centroid falls in."""
        h = self.grid.hashmap()
        idx = h.active_buf_indices().to(o3c.int64)
        keys = h.key_tensor()[idx].cpu().numpy()
        values = {n: self.grid.attribute(n)[idx] for n in self.ATTRS}
        order = np.argsort(keys[:, 0], kind="stable")
        xs = keys[order, 0]
        block_m = self.voxel_size_m * self.block_resolution
        positions, colours, normals, triangles = [], [], [], []
        offset, start = 0, 0
        while start < len(order):
            end = min(start + self.MESH_CHUNK_BLOCKS, len(order))
            while end < len(order) and xs[end] == xs[end - 1]:
                end += 1
            x0, x1 = int(xs[start]), int(xs[end - 1]) + 1
            sel = np.nonzero((keys[:, 0] >= x0 - 1) & (keys[:, 0] < x1 + 1))[0]
            sub = o3d.t.geometry.VoxelBlockGrid(
                list(self.ATTRS), [o3c.float32, o3c.uint16, o3c.uint16], [[1], [1], [3]],
                self.voxel_size_m, self.block_resolution, len(sel) + 16, self.device,
            )
            buf, _ = sub.hashmap().activate(o3c.Tensor(keys[sel].astype(np.int32), device=self.device))
            picked = o3c.Tensor(sel.astype(np.int64), device=self.device)
            for n, v in values.items():
                sub.attribute(n)[buf.to(o3c.int64)] = v[picked]
            m = sub.extract_triangle_mesh(weight_threshold).cpu()
            P = m.vertex.positions.numpy()
            T = m.triangle.indices.numpy()
            if len(T):
                c = P[T].mean(axis=1)[:, 0]
                T = T[(c >= x0 * block_m) & (c < x1 * block_m)]
                used, T = np.unique(T, return_inverse=True)
                T = T.reshape(-1, 3)
                positions.append(P[used])
                if "colors" in m.vertex:
                    colours.append(m.vertex.colors.numpy()[used])
                if "normals" in m.vertex:
                    normals.append(m.vertex.normals.numpy()[used])
                triangles.append(T + offset)
                offset += len(used)
            start = end
        out = o3d.t.geometry.TriangleMesh()
        if positions:
            # vertices on a slab face come out of both slabs at the same position: weld them
            P, first, inverse = np.unique(np.concatenate(positions), axis=0, return_index=True, return_inverse=True)
            out.vertex.positions = o3c.Tensor(P)
            out.triangle.indices = o3c.Tensor(inverse.reshape(-1)[np.concatenate(triangles)].astype(np.int32))
            if colours and len(colours) == len(positions):
                out.vertex.colors = o3c.Tensor(np.concatenate(colours)[first])
            if normals and len(normals) == len(positions):
                out.vertex.normals = o3c.Tensor(np.concatenate(normals)[first])
        return out

    def point_cloud(self, weight_threshold: float = 3.0) -> o3d.t.geometry.PointCloud:
        try:
            return self.grid.extract_point_cloud(weight_threshold).cpu()
        except RuntimeError as e:
            raise MapError(f"point-cloud extraction failed ({e}); is the map empty?") from e

    def save(self, path: str | Path) -> Path:
        """Save the voxel grid as .npz, with its geometry in a .json beside it."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        self.grid.save(str(path))
        meta = {"voxel_size_m": self.voxel_size_m, "block_resolution": self.block_resolution,
                "trunc_voxels": self.trunc_voxels, "frames_integrated": self.frames_integrated}
        path.with_suffix(".json").write_text(json.dumps(meta, indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path, cfg: MappingConfig | None = None, device: str = "CPU:0") -> "TsdfMap":
        path = Path(path)
        if not path.is_file():
            raise MapError(f"no map file at {path}; save one with TsdfMap.save or `fusemap map --out DIR`")
        try:
            grid = o3d.t.geometry.VoxelBlockGrid.load(str(path)).to(o3c.Device(device))
        except RuntimeError as e:
            raise MapError(f"{path} is not a fusemap/Open3D voxel-block-grid file ({e})") from e
        cfg = cfg or MappingConfig()
        meta_path = path.with_suffix(".json")
        try:
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        except ValueError as e:
            raise MapError(f"{meta_path} is not valid JSON ({e}); delete it to load with the config's geometry") from e
        m = cls(
            float(meta.get("voxel_size_m", cfg.voxel_size_m)),
            int(meta.get("block_resolution", cfg.block_resolution)),
            cfg.block_count,
            float(meta.get("trunc_voxels", cfg.trunc_voxels)),
            cfg.depth_max_m,
            cfg.raycast_depth_min_m,
            cfg.raycast_weight_threshold,
            device,
            grid=grid,
        )
        m.frames_integrated = int(meta.get("frames_integrated", 1)) if grid.hashmap().size() > 0 else 0
        if m.frames_integrated:
            m._frustum_blocks = grid.hashmap().key_tensor()
        return m
