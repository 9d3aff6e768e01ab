"""Submaps: a facade with the TSDF map's methods, rigid placement, meshing once per surface, spilling to disk."""

from __future__ import annotations

import os
import socket

import numpy as np
import open3d as o3d
import open3d.core as o3c

from slam.geometry import se3_exp
from slam.mapping import TsdfMap
from slam.submaps import SubmapMap, voxel_values
from slam.types import CameraIntrinsics

K = CameraIntrinsics(160, 120, 120.0, 120.0, 79.5, 59.5)


def _wall(distance_m: float = 1.5) -> tuple[o3d.t.geometry.Image, o3d.t.geometry.Image]:
    """A slanted wall in front of the camera, with a checker texture."""
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    x = (u - K.cx) / K.fx
    z = distance_m / (1.0 - 0.3 * x)
    colour = np.where(((u // 10 + v // 10) % 2)[..., None] == 0, 200, 60).astype(np.uint8).repeat(3, axis=2)
    return o3d.t.geometry.Image(o3c.Tensor((z * 5000).astype(np.uint16))), o3d.t.geometry.Image(o3c.Tensor(colour))


def _make() -> TsdfMap:
    return TsdfMap(0.02, 8, 2000, 4.0, 3.0)


def test_voxel_values_read_the_surface_where_the_grid_has_it():
    m = _make()
    d, c = _wall()
    for _ in range(3):
        m.integrate(d, c, K, np.eye(4), 5000.0)
    surface = m.point_cloud(1.0).point.positions.numpy().astype(np.float64)
    tsdf, w = voxel_values(m, surface)
    assert np.all(w > 0) and np.median(np.abs(tsdf)) < 0.3
    _, w_far = voxel_values(m, surface + np.array([0.0, 0.0, 10.0]))
    assert np.all(w_far == 0)


def test_a_placed_submap_meshes_where_its_placement_puts_it():
    sm = SubmapMap(_make)
    d, c = _wall()
    for _ in range(3):
        sm.integrate(d, c, K, np.eye(4), 5000.0)
    assert not sm.empty and sm.grid.hashmap().size() > 0
    before = sm.mesh(1.0).vertex.positions.numpy().mean(axis=0)
    T = se3_exp([0.5, -0.2, 0.1, 0.0, 0.05, 0.0])
    sm.place({0: T})
    after = sm.mesh(1.0).vertex.positions.numpy().mean(axis=0)
    assert np.allclose(after, T[:3, :3] @ before + T[:3, 3], atol=0.01)
    assert sm.generation == 1


def test_a_surface_seen_by_two_submaps_is_meshed_once():
    sm = SubmapMap(_make)
    d, c = _wall()
    for _ in range(3):
        sm.integrate(d, c, K, np.eye(4), 5000.0)
    one = len(sm.mesh(1.0).triangle.indices)
    sm.start_submap(1, np.eye(4))
    assert sm.empty  # the new submap starts empty; the pipeline seeds it
    for _ in range(2):
        sm.integrate(d, c, K, np.eye(4), 5000.0)
    both = len(sm.mesh(1.0).triangle.indices)
    naive = sum(len(sm.submap_mesh(s, 1.0).triangle.indices) for s in sm.submaps)
    assert naive > 1.8 * one
    assert both < 1.2 * one, (one, both, naive)


def test_submaps_beyond_the_budget_go_to_disk_and_the_mesh_still_has_them(tmp_path):
    sm = SubmapMap(_make, memory_budget_mb=0.001, spill_dir=tmp_path)
    d, c = _wall()
    for k in range(3):
        if k:
            sm.start_submap(k, se3_exp([3.0 * k, 0, 0, 0, 0, 0]))
        for _ in range(2):
            sm.integrate(d, c, K, np.eye(4), 5000.0)
        sm.active.add_camera(np.zeros(3))
        sm.enforce_budget(np.zeros(3))
    assert [s.in_memory for s in sm.submaps] == [False, False, True]
    assert sm.spilled == 2 and len(list(tmp_path.glob("submap_*.npz"))) == 2
    mesh = sm.mesh(1.0)
    x = mesh.vertex.positions.numpy()[:, 0]
    assert x.min() < 0.5 and x.max() > 6.0  # all three walls, 3 m apart
    saved = sm.save(tmp_path / "out" / "map.npz")
    assert saved.is_file() and (tmp_path / "out" / "map_submaps" / "submaps.json").is_file()
    assert TsdfMap.load(saved).grid.hashmap().size() > 0


def test_meshing_many_overlapping_spilled_submaps_reads_each_grid_at_most_twice(tmp_path):
    """Six submaps of one wall (a camera relocalized again and again in one room), five on disk:
    the merged mesh has the wall once, and each spilled grid is read for its own mesh and once to
    judge the others' triangles (not once per pair)."""
    sm = SubmapMap(_make, memory_budget_mb=0.001, spill_dir=tmp_path)
    d, c = _wall()
    for k in range(6):
        if k:
            sm.start_submap(k, np.eye(4))
        for _ in range(2):
            sm.integrate(d, c, K, np.eye(4), 5000.0)
        sm.active.add_camera(np.zeros(3))
        sm.enforce_budget(np.zeros(3))
    assert sm.spilled == 5
    single = SubmapMap(_make)
    for _ in range(2):
        single.integrate(d, c, K, np.eye(4), 5000.0)
    sm.loaded = 0
    mesh = sm.mesh(1.0)
    assert sm.loaded <= 2 * 5, sm.loaded
    assert abs(len(mesh.triangle.indices) - len(single.mesh(1.0).triangle.indices)) <= 0.05 * len(single.mesh(1.0).triangle.indices)


def test_a_live_view_tracking_the_facade_sees_every_submap_integrate():
    from slam.map_delta import MapChangeTracker

    sm = SubmapMap(_make)
    tracker = MapChangeTracker(sm, weight_threshold=0.5)  # type: ignore[arg-type]  (the facade has TsdfMap's members)
    d, c = _wall()
    sm.integrate(d, c, K, np.eye(4), 5000.0)
    first = tracker.delta()
    assert first is not None and len(first.points) > 100
    sm.start_submap(1, np.eye(4))
    sm.integrate(d, c, K, np.eye(4), 5000.0)
    sm.integrate(d, c, K, np.eye(4), 5000.0)
    second = tracker.delta()
    assert second is not None and len(second.points) > 100
    # the second submap's surface, where the first's was
    assert np.abs(np.median(second.points, axis=0) - np.median(first.points, axis=0)).max() < 0.05


def _spill_one(sm: SubmapMap) -> None:
    d, c = _wall()
    sm.integrate(d, c, K, np.eye(4), 5000.0)
    sm.start_submap(1, se3_exp([3.0, 0, 0, 0, 0, 0]))
    sm.integrate(d, c, K, np.eye(4), 5000.0)
    sm.enforce_budget(np.zeros(3))
    assert sm.spilled == 1


def test_a_maps_own_spill_folder_goes_when_it_is_closed_or_collected(tmp_path, monkeypatch):
    import gc
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    sm = SubmapMap(_make, memory_budget_mb=0.001)
    _spill_one(sm)
    (folder,) = tmp_path.iterdir()
    assert folder.name.startswith(f"fusemap-submaps-{socket.gethostname()}-{os.getpid()}-")
    assert any(folder.glob("submap_*.npz"))
    sm.close()
    assert not folder.exists()
    sm.close()  # twice is fine

    sm = SubmapMap(_make, memory_budget_mb=0.001)
    _spill_one(sm)
    (folder,) = tmp_path.iterdir()
    del sm
    gc.collect()
    assert not folder.exists()


def test_a_folder_given_to_the_map_stays(tmp_path):
    sm = SubmapMap(_make, memory_budget_mb=0.001, spill_dir=tmp_path / "keep")
    _spill_one(sm)
    sm.close()
    assert any((tmp_path / "keep").glob("submap_*.npz"))


def test_spill_folders_of_processes_that_died_are_removed_by_the_next_map(tmp_path, monkeypatch):
    import subprocess
    import sys
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    host = socket.gethostname()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    stale = tmp_path / f"fusemap-submaps-{host}-{int(dead.stdout)}-abc"
    stale.mkdir()
    (stale / "submap_0000.npz").write_bytes(b"x" * 1000)
    keep = [
        tmp_path / f"fusemap-submaps-{host}-{os.getppid()}-def",  # a process that still runs
        tmp_path / f"fusemap-submaps-another-host-{int(dead.stdout)}-ghi",  # another machine's (a container on the volume)
        tmp_path / "fusemap-submaps-notapid",  # not named by a map of ours
    ]
    for k in keep:
        k.mkdir()
    sm = SubmapMap(_make, memory_budget_mb=0.001)
    _spill_one(sm)
    assert not stale.exists() and all(k.exists() for k in keep)
    sm.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(k.name for k in keep)
