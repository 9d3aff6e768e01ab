"""The ray-cast model is where the surfaces are: no half-voxel, half-pixel or block-jump bias.

A synthetic corridor (floor, two side walls and an end wall, all planes) is rendered
analytically, integrated at known poses and ray cast from a pose between them; the model's
depth is compared with the analytic depth of the same view. Open3D's own ray caster is
biased here by about half a voxel along each ray and by centimetres where a ray jumps over
unallocated space onto a surface; tracking against such a model tilts and shifts the pose.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest

from slam.mapping import TsdfMap
from slam.types import CameraIntrinsics

K = CameraIntrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)
SCALE = 5000.0


PLANES = ((2, 0.0), (1, 1.0), (1, -1.0), (0, 6.0))  # (axis, value): floor z = 0, walls y = +-1, end wall x = 6


def _rays(T_world_camera: np.ndarray) -> np.ndarray:
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], -1)
    return d_cam @ T_world_camera[:3, :3].T  # world ray per metre of depth


def _corridor_depth(T_world_camera: np.ndarray, with_plane: bool = False):
    """Depth (m) of a corridor along +x seen from T (and which plane each pixel sees)."""
    d = _rays(T_world_camera)
    o = T_world_camera[:3, 3]
    t = np.full(d.shape[:2], np.inf)
    plane = np.full(d.shape[:2], -1)
    for i, (axis, value) in enumerate(PLANES):
        with np.errstate(divide="ignore", invalid="ignore"):
            ti = (value - o[axis]) / d[..., axis]
        closer = (ti > 0) & (ti < t)
        t, plane = np.where(closer, ti, t), np.where(closer, i, plane)
    depth = np.where(np.isfinite(t) & (t < 5.0), t, 0.0)
    return (depth, plane) if with_plane else depth


def _pose(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    """Camera looking along +x (optical z = world x), at height 0.4 m."""
    a = np.radians(yaw_deg)
    R_world_base = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    R_base_cam = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    T = np.eye(4)
    T[:3, :3] = R_world_base @ R_base_cam
    T[:3, 3] = [x, 0.13, 0.4]
    return T


def _images(depth_m: np.ndarray) -> tuple[o3d.t.geometry.Image, o3d.t.geometry.Image]:
    d = o3d.t.geometry.Image(o3c.Tensor(np.round(depth_m * SCALE).astype(np.uint16)))
    c = o3d.t.geometry.Image(o3c.Tensor(np.full(depth_m.shape + (3,), 128, np.uint8)))
    return d, c


def _map(corrected: bool = True) -> TsdfMap:
    """The corridor integrated at seven poses; ``corrected=False``: Open3D's own conventions."""
    m = TsdfMap(voxel_size_m=0.02, block_count=4000, trunc_voxels=5.0, depth_max_m=5.0, raycast_weight_threshold=1.0,
                free_space_blocks=corrected, refine_raycast=corrected, nearest_pixel=corrected, nearest_voxel=corrected)
    for i, x in enumerate(np.linspace(0.5, 2.0, 7)):
        d, c = _images(_corridor_depth(_pose(x, 2.0 * (i % 3 - 1))))
        m.integrate(d, c, K, _pose(x, 2.0 * (i % 3 - 1)), SCALE)
    return m


@pytest.fixture(scope="module")
def corridor_map() -> TsdfMap:
    return _map()


@pytest.fixture(scope="module")
def open3d_map() -> TsdfMap:
    return _map(corrected=False)


def _errors(m: TsdfMap, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's distance from the true surface along its normal (m) at each pixel seeing both."""
    truth, plane = _corridor_depth(T, with_plane=True)
    model = m.raycast(K, T, SCALE, colour=False).depth.as_tensor().numpy().squeeze() / SCALE
    both = (truth > 0) & (model > 0)
    axis = np.array([a for a, _ in PLANES])[plane[both]]
    along_normal = np.abs(_rays(T)[both][np.arange(both.sum()), axis])  # metres along the normal per metre of depth
    return (model[both] - truth[both]) * along_normal, both


def test_the_model_is_where_the_surfaces_are(corridor_map, open3d_map):
    err, both = _errors(corridor_map, _pose(1.6, 0.7))
    assert both.mean() > 0.9  # nearly every pixel sees the model
    # along the surface normal, 2 cm voxels
    assert abs(np.mean(err)) < 0.0025
    assert np.median(np.abs(err)) < 0.004
    # with Open3D's own conventions the same scene is off by about half a voxel
    raw, _ = _errors(open3d_map, _pose(1.6, 0.7))
    assert np.median(np.abs(raw)) > 1.5 * np.median(np.abs(err))


def test_numpy_and_tensor_refinements_agree(corridor_map):
    from slam.mapping import intrinsic_tensor, extrinsic_tensor, range_down_factor

    m, T = corridor_map, _pose(1.6, 0.7)
    out = m.grid.ray_cast(m._frustum_blocks, intrinsic_tensor(K), extrinsic_tensor(T), K.width, K.height,
                          ["depth", "index", "mask", "interp_ratio"], SCALE, 0.1, 5.0, 1.0, m.trunc_voxels,
                          range_down_factor(K.width))
    a = m._refined_depth_numpy(out, SCALE, K, T).numpy()
    b = m._refined_depth_tensor(out, SCALE, K, T).numpy()
    assert np.allclose(a, b, atol=0.5)  # depth units: 0.1 mm


def test_far_surfaces_seen_across_empty_space_are_not_pulled_forward(corridor_map, open3d_map):
    # the end wall, 4 m ahead across the empty corridor
    T = _pose(2.0)
    truth = _corridor_depth(T)
    err, both = _errors(corridor_map, T)
    far = truth[both] > 3.9
    assert far.sum() > 100
    assert abs(np.mean(err[far])) < 0.001 and np.median(np.abs(err[far])) < 0.001
    raw, raw_both = _errors(open3d_map, T)
    raw_far = truth[raw_both] > 3.9
    assert np.median(np.abs(raw[raw_far])) > 0.01  # Open3D's conventions: centimetres short
