import numpy as np
import pytest

from drivers.threedmatch import ThreeDMatchSource
from slam.camera import CameraModel
from slam.mapping import MapError, TsdfMap
from slam.pipeline import MappingPipeline


def _integrated_map(threedmatch5) -> tuple[TsdfMap, ThreeDMatchSource]:
    src = ThreeDMatchSource.open(threedmatch5)
    gt = src.groundtruth()
    cam = CameraModel(src.intrinsics, depth_max_m=3.0)
    m = TsdfMap(voxel_size_m=0.01, block_count=20000, raycast_weight_threshold=1.0)
    helper = MappingPipeline(cam, None, m)  # only its image conversion is used here
    for frame, T in zip(src, gt.poses):
        f = cam.prepare(frame)
        d, c = helper._images(f.depth, f.colour)
        m.integrate(d, c, f.intrinsics, T, f.depth_scale)
    return m, src


def test_known_poses_give_a_coloured_mesh_that_reprojects(threedmatch5):
    m, src = _integrated_map(threedmatch5)
    mesh = m.mesh()
    v = mesh.vertex.positions.numpy()
    assert len(v) > 10000 and len(mesh.triangle.indices) > 10000
    assert "colors" in mesh.vertex
    # the model rendered from the last pose matches that frame's measured depth
    frames = list(src)
    T = src.groundtruth().poses[-1]
    f = CameraModel(src.intrinsics, depth_max_m=3.0).prepare(frames[-1])
    ray = m.raycast(f.intrinsics, T, f.depth_scale, colour=True)
    rd = ray.depth.as_tensor().numpy().squeeze() / f.depth_scale
    md = f.depth.astype(np.float32) / f.depth_scale
    both = (rd > 0) & (md > 0)
    assert both.sum() > 0.8 * (md > 0).sum()
    assert np.median(np.abs(rd[both] - md[both])) < 0.02  # two voxels


def test_map_save_and_load_round_trip(threedmatch5, tmp_path):
    m, _ = _integrated_map(threedmatch5)
    path = m.save(tmp_path / "map")
    loaded = TsdfMap.load(path)
    a = m.mesh().vertex.positions.numpy()
    b = loaded.mesh().vertex.positions.numpy()
    assert a.shape == b.shape and np.allclose(np.sort(a, axis=0), np.sort(b, axis=0))
    assert loaded.voxel_size_m == pytest.approx(0.01)


def test_loading_garbage_says_what_is_wrong(tmp_path):
    bad = tmp_path / "map.npz"
    bad.write_bytes(b"not a map")
    with pytest.raises(MapError, match="not a fusemap"):
        TsdfMap.load(bad)
    with pytest.raises(MapError, match="no map file"):
        TsdfMap.load(tmp_path / "missing.npz")


def test_empty_map_cannot_be_raycast():
    from slam.types import CameraIntrinsics

    with pytest.raises(MapError, match="empty"):
        TsdfMap().raycast(CameraIntrinsics(8, 6, 5, 5, 4, 3), np.eye(4), 1000.0)


def test_a_map_over_its_block_budget_stops_with_a_clear_error(threedmatch5):
    src = ThreeDMatchSource.open(threedmatch5)
    cam = CameraModel(src.intrinsics, depth_max_m=3.0)
    m = TsdfMap(voxel_size_m=0.01, block_count=1000, max_blocks=200)
    helper = MappingPipeline(cam, None, m)
    f = cam.prepare(next(iter(src)))
    d, c = helper._images(f.depth, f.colour)
    with pytest.raises(MapError, match="budget"):
        m.integrate(d, c, f.intrinsics, src.groundtruth().poses[0], f.depth_scale)


def test_a_large_map_is_meshed_in_slabs_to_the_same_surface(threedmatch5, monkeypatch):
    tsdf, _ = _integrated_map(threedmatch5)
    whole = tsdf.mesh(3.0)
    n_blocks = tsdf.grid.hashmap().size()
    monkeypatch.setattr(TsdfMap, "MESH_CHUNK_BLOCKS", max(8, n_blocks // 5))  # force several slabs
    slabs = tsdf.mesh(3.0)
    assert len(slabs.triangle.indices) == len(whole.triangle.indices)
    assert len(slabs.vertex.positions) == len(whole.vertex.positions)  # halo copies dropped
    a = np.sort(whole.vertex.positions.numpy(), axis=0)
    b = np.sort(slabs.vertex.positions.numpy(), axis=0)
    assert np.allclose(a, b, atol=1e-6)
    assert "colors" in slabs.vertex
