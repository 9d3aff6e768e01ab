"""A PLY cut short (a full disk, a file-size limit) is told from a whole one by its header's counts."""

import open3d as o3d

from slam.mesh_export import ply_complete


def test_a_cut_ply_is_not_complete(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_sphere(0.5)
    mesh.compute_vertex_normals()
    path = tmp_path / "m.ply"
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    assert ply_complete(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[:-1])
    assert not ply_complete(cut)
    cut.write_bytes(data[:200])
    assert not ply_complete(cut)
    assert not ply_complete(tmp_path / "missing.ply")
