"""Choose a source for a path or URL from an explicit registry."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from drivers import DriverError
from drivers.base import DatasetSource
from drivers.threedmatch import ThreeDMatchSource
from drivers.tum import TumFolderSource


def _is_tum(p: Path) -> bool:
    return p.is_dir() and (p / "rgb.txt").is_file() and (p / "depth.txt").is_file()


def _is_3dmatch(p: Path) -> bool:
    return p.is_dir() and any(p.glob("frame-*.color.*"))


# name -> (detector, opener)
SOURCES: dict[str, tuple[Callable[[Path], bool], Callable[..., DatasetSource]]] = {
    "tum": (_is_tum, TumFolderSource.open),
    "3dmatch": (_is_3dmatch, ThreeDMatchSource.open),
}


def open_dataset(path: str | Path, kind: str | None = None, **kwargs: object) -> DatasetSource:
    """Open a recorded dataset; ``kind`` forces a source, else it is detected from the folder's files."""
    p = Path(path)
    if not p.exists():
        raise DriverError(f"{p} does not exist; give a TUM RGB-D folder or a 3DMatch sequence folder")
    if kind is not None:
        if kind not in SOURCES:
            raise DriverError(f"unknown source kind {kind!r}; known: {', '.join(SOURCES)}")
        return SOURCES[kind][1](p, **kwargs)
    for name, (detect, opener) in SOURCES.items():
        if detect(p):
            return opener(p, **kwargs) if name == "tum" else opener(p)
    raise DriverError(
        f"{p} is not a dataset fusemap can read: a TUM folder needs rgb.txt and depth.txt, "
        "a 3DMatch folder frame-NNNNNN.color.png files"
    )
