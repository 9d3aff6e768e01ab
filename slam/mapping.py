"""TSDF map on Open3D's VoxelBlockGrid: integrate, ray cast, extract, save and load."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import open3d as o3d
import open3d.core as o3c

from slam.config import MappingConfig
from slam.device import check_device
from slam.types import CameraIntrinsics, SlamError


class MapError(SlamError):
    """The map could not be saved, loaded or extracted."""


def intrinsic_tensor(K: CameraIntrinsics) -> o3c.Tensor:
    return o3c.Tensor(K.matrix, dtype=o3c.float64)


def extrinsic_tensor(T_world_camera: npt.NDArray[np.float64]) -> o3c.Tensor:
    """Open3D's extrinsic is world-to-camera."""
    return o3c.Tensor(np.linalg.inv(T_world_camera), dtype=o3c.float64)


def _pack(keys: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """One int64 per (N, 3) block coordinate (each within +-2^20 blocks), for set operations."""
    k = keys + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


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
        free_space_blocks: bool = True,
        refine_raycast: bool = True,
        nearest_pixel: bool = True,
        nearest_voxel: bool = True,
    ) -> None:
        self.device = o3c.Device(check_device(device))  # one clear line for a device this machine lacks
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
        self.free_space_blocks = free_space_blocks
        self.refine_raycast = refine_raycast
        self.nearest_pixel = nearest_pixel
        self.nearest_voxel = nearest_voxel
        self.frames_integrated = 0
        self._frustum_blocks: o3c.Tensor | None = None
        self._ray_cache: dict = {}  # per intrinsics (and device): each pixel's ray, for the ray-cast refinement
        # called with the (K, 3) block coordinates each integration wrote (slam.map_delta tracks changes)
        self.block_listeners: list[Callable[[o3c.Tensor], None]] = []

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
            free_space_blocks=cfg.free_space_blocks,
            refine_raycast=cfg.refine_raycast,
            nearest_pixel=cfg.nearest_pixel,
            nearest_voxel=cfg.raycast_nearest_voxel,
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
        frustum = blocks
        if self.free_space_blocks:
            blocks, frustum = self._with_free_space(blocks, depth, K, T_world_camera, depth_scale)
        # Open3D's integration reads pixel int(u) for a voxel projecting to u, so pixel i (the ray
        # through u = i) serves voxels from u = i to i + 1: every surface at an angle to the view
        # lands half a pixel off (5 mm at 2 m on a Kinect v2 at half resolution), while ray casting
        # and odometry put pixel i at u = i. Moving the principal point by half a pixel makes the
        # read the nearest pixel.
        half = 0.5 if self.nearest_pixel else 0.0
        K_read = o3c.Tensor(intrinsics.matrix + np.array([[0, 0, half], [0, 0, half], [0, 0, 0]]), dtype=o3c.float64)
        try:
            self.grid.integrate(blocks, depth, colour, K_read, E, depth_scale, self.depth_max_m, self.trunc_voxels)
        except RuntimeError as e:
            raise MapError(
                f"TSDF integration failed ({e}); if the voxel-block budget ran out, raise mapping.block_count "
                "or coarsen mapping.voxel_size_m"
            ) from e
        self._frustum_blocks = frustum
        self.frames_integrated += 1
        for listener in self.block_listeners:
            listener(blocks)
        n = self.grid.hashmap().size()
        if n > self.max_blocks:
            raise MapError(
                f"the map holds {n} voxel blocks, over its budget of {self.max_blocks} "
                f"(about {n * self.block_resolution**3 * 12 / 1e9:.1f} GB): tracking may have diverged (see the lost "
                "frames) or the scene is larger than the budget; raise mapping.max_blocks or coarsen mapping.voxel_size_m"
            )

    # Pixels whose rays allocate the free-space layer: every FREE_SPACE_STRIDE-th in each direction
    # (neighbouring rays fall in the same 16^3 blocks, so the layer stays contiguous).
    FREE_SPACE_STRIDE = 4

    def _with_free_space(
        self, blocks: o3c.Tensor, depth: o3d.t.geometry.Image, K: o3c.Tensor, T_world_camera: npt.NDArray[np.float64],
        depth_scale: float,
    ) -> tuple[o3c.Tensor, o3c.Tensor]:
        """(blocks to integrate, frustum blocks): the frame's surface blocks plus a layer of observed
        free space one block deep in front of them; free-space blocks already in the map are not
        integrated again (their voxels hold +1 from the frame that allocated them, which is all a
        ray needs to cross them at sphere-tracing steps).

        Open3D's ray caster crosses unallocated space a whole block at a time and, when such a jump
        lands behind a surface, places the surface by interpolating across the jump: up to half a
        block in front of where the TSDF has it (measured: 5-6 cm with 2 cm voxels, on the
        end wall of a corridor, with the map integrated at the true poses). With the block before
        the truncation band allocated (and integrated, as free space), a ray always enters the band
        from observed free space at sphere-tracing steps, which cannot overshoot the surface.
        """
        pcd = o3d.t.geometry.PointCloud.create_from_depth_image(
            depth, K, o3c.Tensor(np.eye(4), dtype=o3c.float64), depth_scale, self.depth_max_m, self.FREE_SPACE_STRIDE
        )
        pts = pcd.point.positions.cpu().numpy().astype(np.float64)
        if len(pts) == 0:
            return blocks, blocks
        block_m = self.voxel_size_m * self.block_resolution
        band_m = self.voxel_size_m * self.trunc_voxels
        z = pts[:, 2:3]
        pulled = [pts * np.clip((z - band_m - k * block_m) / z, 0.0, None) for k in (0.5, 1.0)]
        p = np.concatenate(pulled)
        p = p[p[:, 2] > self.raycast_depth_min_m]
        p = p @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]
        have = blocks.cpu().numpy().reshape(-1, 3).astype(np.int64)
        extra = np.floor(p / block_m).astype(np.int64)
        extra = extra[np.unique(_pack(extra), return_index=True)[1]]
        extra = extra[~np.isin(_pack(extra), _pack(have))]
        if len(extra) == 0:
            return blocks, blocks
        extra_t = o3c.Tensor(extra.astype(np.int32), dtype=blocks.dtype, device=blocks.device)
        _, found = self.grid.hashmap().find(extra_t)
        new = extra[~found.cpu().numpy().astype(bool)]
        integrate = np.concatenate([have, new]).astype(np.int32)
        frustum = np.concatenate([have, extra]).astype(np.int32)
        return (o3c.Tensor(integrate, dtype=blocks.dtype, device=blocks.device),
                o3c.Tensor(frustum, dtype=blocks.dtype, device=blocks.device))

    def raycast(
        self, intrinsics: CameraIntrinsics, T_world_camera: npt.NDArray[np.float64], depth_scale: float, colour: bool = True
    ) -> RaycastImages:
        """Render the model's depth (and colour) as seen from a pose, within the last frustum's blocks."""
        if self._frustum_blocks is None:
            raise MapError("the map is empty: integrate a frame before ray casting")
        attrs = (["depth", "index", "mask", "interp_ratio"] if self.refine_raycast else ["depth"]) + (["color"] if colour else [])
        weight = self.raycast_weight_threshold
        if weight < 0:
            weight = float(min(self.frames_integrated, 3))
        T_cast = np.asarray(T_world_camera, dtype=np.float64)
        if self.nearest_voxel and not self.refine_raycast:
            # Open3D reads the voxel at floor(x / voxel) for a point x, whose value belongs to that
            # voxel's lower corner: on average half a voxel behind x along each axis. A caster
            # placed half a voxel further along every axis reads the nearest voxel instead (the
            # depth along each ray does not change with the caster's position): the bias goes,
            # the rounding stays. The Newton step (``refine_raycast``) removes both, at a cost.
            T_cast = T_cast.copy()
            T_cast[:3, 3] += 0.5 * self.voxel_size_m
        out = self.grid.ray_cast(
            self._frustum_blocks,
            intrinsic_tensor(intrinsics),
            extrinsic_tensor(T_cast),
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
        d = self._refined_depth(out, depth_scale, intrinsics, T_world_camera) if self.refine_raycast else out["depth"]
        depth = o3d.t.geometry.Image(d)
        col = o3d.t.geometry.Image(out["color"]) if colour else depth
        return RaycastImages(depth, col, intrinsics)

    def _refined_depth(
        self, out: dict, depth_scale: float, intrinsics: CameraIntrinsics, T_world_camera: npt.NDArray[np.float64]
    ) -> o3c.Tensor:
        """The ray caster's depth moved onto the zero crossing of the trilinearly interpolated TSDF.

        Open3D marches on the voxel at floor(x / voxel) in each axis, while a voxel's value
        belongs to its corner, and places the surface by interpolating between two such reads: a
        bias of up to one voxel along the ray (half a voxel on average; 1 cm with 2 cm voxels,
        measured against a map integrated at the true poses) and stripes on surfaces seen at
        grazing angles, which tilt the tracked pose by tenths of a degree. One Newton step along
        the ray on the trilinear TSDF of the hit's eight voxels, t - tsdf / (d tsdf / d t), lands on
        the interpolated surface. The slope along the ray is taken from the TSDF's gradient, not
        assumed to be one truncation per metre of depth: the TSDF is a projective distance of the
        cameras that integrated it, which saw floors and walls at other angles.
        """
        if self.device.get_type() == o3c.Device.DeviceType.CPU:
            return self._refined_depth_numpy(out, depth_scale, intrinsics, T_world_camera)
        return self._refined_depth_tensor(out, depth_scale, intrinsics, T_world_camera)

    def _refined_depth_tensor(
        self, out: dict, depth_scale: float, intrinsics: CameraIntrinsics, T_world_camera: npt.NDArray[np.float64]
    ) -> o3c.Tensor:
        """``_refined_depth`` in Open3D tensor operations, on the map's device (CUDA)."""
        # (Open3D 0.20 converts a boolean tensor's true to 255, so masks are applied by indexing)
        mask = out["mask"]
        idx = out["index"].clone()
        idx[mask.logical_not()] = 0  # unused neighbours may hold any index
        r = out["interp_ratio"].clone()
        r[mask.logical_not()] = 0.0
        tsdf = self.grid.attribute("tsdf").reshape((-1,))
        vals = tsdf[idx.reshape((-1,))].reshape(idx.shape)
        h, w = out["depth"].shape[0], out["depth"].shape[1]
        # trilinear weights of the hit inside its cell: ratio_k = rx * ry * rz, bit 0/1/2 of k = +x/+y/+z
        fx = r[:, :, 1] + r[:, :, 3] + r[:, :, 5] + r[:, :, 7]
        fy = r[:, :, 2] + r[:, :, 3] + r[:, :, 6] + r[:, :, 7]
        fz = r[:, :, 4] + r[:, :, 5] + r[:, :, 6] + r[:, :, 7]
        phi = o3c.Tensor.zeros((h, w), o3c.float32, r.device)
        grad = [o3c.Tensor.zeros((h, w), o3c.float32, r.device) for _ in range(3)]
        for k in range(8):
            bx, by, bz = k & 1, (k >> 1) & 1, (k >> 2) & 1
            wx = fx if bx else 1.0 - fx
            wy = fy if by else 1.0 - fy
            wz = fz if bz else 1.0 - fz
            v = vals[:, :, k]
            phi += v * r[:, :, k]
            grad[0] += v * (wy * wz) * (1.0 if bx else -1.0)
            grad[1] += v * (wx * wz) * (1.0 if by else -1.0)
            grad[2] += v * (wx * wy) * (1.0 if bz else -1.0)
        d = self._ray_directions(intrinsics, T_world_camera, r.device)  # world, per metre of depth
        slope = (grad[0] * d[:, :, 0] + grad[1] * d[:, :, 1] + grad[2] * d[:, :, 2]) / float(self.voxel_size_m)
        depth = out["depth"].reshape((h, w)).clone()
        observed = o3c.Tensor.zeros(r.shape, o3c.float32, r.device)
        observed[mask] = 1.0
        all8 = observed.sum([2]) > 7.5  # every neighbour observed
        ok = (depth > 0).logical_and(all8).logical_and(slope < -1e-3)
        step = phi[ok] / slope[ok]  # metres of depth (minus the Newton step's -tsdf / slope)
        limit = float(2.0 * self.voxel_size_m)
        step = step.clip(-limit, limit)
        depth[ok] = depth[ok] - step * float(depth_scale)
        return depth.reshape(out["depth"].shape).contiguous()

    def _refined_depth_numpy(
        self, out: dict, depth_scale: float, intrinsics: CameraIntrinsics, T_world_camera: npt.NDArray[np.float64]
    ) -> o3c.Tensor:
        """``_refined_depth`` on the CPU, in NumPy on the hit pixels only (the same arithmetic).

        Column arithmetic instead of small matrix products: BLAS on (n, 8) x (8, 3) operands
        costs more than the gathers it serves, and fights the ray caster for the cores.
        """
        depth = out["depth"].numpy().copy()
        d = depth.reshape(-1)
        mask = out["mask"].numpy()
        # all eight neighbours observed: the (H, W, 8) bools read as one 64-bit word per pixel
        all8 = mask.reshape(-1, 8).view(np.uint64)[:, 0] == np.uint64(0x0101010101010101)
        pix = np.flatnonzero((d > 0) & all8)
        if len(pix) == 0:
            return o3c.Tensor(depth)
        r = out["interp_ratio"].numpy().reshape(-1, 8).take(pix, axis=0)  # (n, 8), k = x + 2 y + 4 z
        idx = out["index"].numpy().reshape(-1, 8).take(pix, axis=0)
        V = self.grid.attribute("tsdf").numpy().reshape(-1).take(idx)  # (n, 8)
        # the hit's position inside its cell, per axis (the ratios are products of per-axis weights)
        fx = r[:, 1] + r[:, 3] + r[:, 5] + r[:, 7]
        fy = r[:, 2] + r[:, 3] + r[:, 6] + r[:, 7]
        fz = r[:, 4] + r[:, 5] + r[:, 6] + r[:, 7]
        # along x for each (y, z) corner pair: values and differences
        dx00, dx10, dx01, dx11 = V[:, 1] - V[:, 0], V[:, 3] - V[:, 2], V[:, 5] - V[:, 4], V[:, 7] - V[:, 6]
        a00, a10, a01, a11 = V[:, 0] + fx * dx00, V[:, 2] + fx * dx10, V[:, 4] + fx * dx01, V[:, 6] + fx * dx11
        ay0, ay1 = a00 + fy * (a10 - a00), a01 + fy * (a11 - a01)  # interpolated along x and y, at z = 0, 1
        phi = ay0 + fz * (ay1 - ay0)
        gx0, gx1 = dx00 + fy * (dx10 - dx00), dx01 + fy * (dx11 - dx01)
        gx = gx0 + fz * (gx1 - gx0)
        b0, b1 = a00 + fz * (a01 - a00), a10 + fz * (a11 - a10)  # along x and z, at y = 0, 1
        gy = b1 - b0
        gz = ay1 - ay0
        # slope along the ray: grad . (R ray_cam) = (R^T grad) . ray_cam, with ray_cam = (x, y, 1)
        R = np.asarray(T_world_camera, dtype=np.float64)[:3, :3]
        rx, ry = self._camera_ray_xy(intrinsics)
        gc = [np.float32(R[0, j]) * gx + np.float32(R[1, j]) * gy + np.float32(R[2, j]) * gz for j in range(3)]
        slope = (rx.take(pix) * gc[0] + ry.take(pix) * gc[1] + gc[2]) / np.float32(self.voxel_size_m)
        ok = slope < -1e-3
        limit = 2.0 * self.voxel_size_m
        step = np.clip(phi[ok] / slope[ok], -limit, limit)
        sel = pix[ok]
        d[sel] -= (step * depth_scale).astype(np.float32)
        return o3c.Tensor(depth)

    def _camera_ray_xy(self, intrinsics: CameraIntrinsics) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """Flat (H * W,) x and y of each pixel's camera-frame ray at unit depth (cached per intrinsics)."""
        key = ("xy", intrinsics)
        if key not in self._ray_cache:
            rays = self._camera_rays(intrinsics).reshape(-1, 3)
            self._ray_cache[key] = (np.ascontiguousarray(rays[:, 0]), np.ascontiguousarray(rays[:, 1]))
        return self._ray_cache[key]

    def _camera_rays(self, intrinsics: CameraIntrinsics) -> npt.NDArray[np.float32]:
        """(H, W, 3) each pixel's ray in the camera frame, per metre of depth (cached per intrinsics)."""
        if intrinsics not in self._ray_cache:
            u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))
            self._ray_cache[intrinsics] = np.stack(
                [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones(u.shape)], -1
            ).astype(np.float32)
        return self._ray_cache[intrinsics]

    def _ray_directions(self, intrinsics: CameraIntrinsics, T_world_camera: npt.NDArray[np.float64], device: o3c.Device) -> o3c.Tensor:
        """(H, W, 3) world direction of each pixel's ray, per metre of depth, on ``device``."""
        key = (intrinsics, str(device))
        if key not in self._ray_cache:
            self._ray_cache[key] = o3c.Tensor(self._camera_rays(intrinsics).reshape(-1, 3), device=device)
        R = o3c.Tensor(np.asarray(T_world_camera, dtype=np.float32)[:3, :3].T.copy(), device=device)
        return (self._ray_cache[key] @ R).reshape((intrinsics.height, intrinsics.width, 3))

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
