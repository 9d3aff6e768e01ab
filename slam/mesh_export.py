"""A map's mesh in the formats users open: PLY (as written), OBJ, binary glTF (GLB), a point cloud.

Conversions read the PLY Open3D wrote and are cached beside it until it changes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def convert_cached(ply: Path, fmt: str) -> Path:
    """``ply`` as ``obj``, ``glb`` or ``points.ply`` (vertices and colours only), cached beside it."""
    out = ply.with_suffix("." + fmt)
    if out.is_file() and out.stat().st_mtime_ns >= ply.stat().st_mtime_ns:
        return out
    import trimesh

    mesh = trimesh.load(ply, process=False, force="mesh")
    tmp = out.with_name(out.name + ".tmp")
    if fmt == "points.ply":
        colours = getattr(mesh.visual, "vertex_colors", None)
        cloud = trimesh.PointCloud(np.asarray(mesh.vertices), colors=colours)
        data = cloud.export(file_type="ply")
    elif fmt in ("glb", "obj"):
        data = mesh.export(file_type=fmt)
    else:
        raise ValueError(f"unknown mesh format {fmt!r}; ply, obj, glb or points.ply")
    tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
    os.replace(tmp, out)
    return out
