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


_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
              "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def ply_complete(path: Path) -> bool:
    """Whether a binary PLY holds every byte its header announces (a triangle list per face).

    Open3D's writer can report success for a file cut short by a full disk or a file-size limit;
    this reads the header only and compares the announced size with the file's."""
    try:
        with open(path, "rb") as f:
            head = f.read(64 * 1024)
        end = head.index(b"end_header\n") + len(b"end_header\n")
        lines = head[:end].decode("ascii").splitlines()
        if not any(line.startswith("format binary") for line in lines):
            return True  # an ASCII PLY: no byte count to compare
        size, count, row = 0, 0, 0
        for line in lines:
            w = line.split()
            if w[:1] == ["element"]:
                size += count * row
                count, row = int(w[2]), 0
            elif w[:2] == ["property", "list"]:
                row += _PLY_SIZES[w[2]] + 3 * _PLY_SIZES[w[3]]
            elif w[:1] == ["property"]:
                row += _PLY_SIZES[w[1]]
        size += count * row
        return os.path.getsize(path) >= end + size
    except (OSError, ValueError, KeyError, IndexError, UnicodeDecodeError):
        return False
