"""An upload streamed to disk as it arrives: never held whole in memory, limited in size, and
removed when it fails half-way (a client gone mid-upload leaves no partial file).
Then an archive is unpacked with every entry checked to stay inside the folder."""

from __future__ import annotations

import os
import re
import shutil
import stat
import struct
import zipfile
import zlib
from collections.abc import AsyncIterator
from pathlib import Path

from python_multipart.multipart import MultipartParser, parse_options_header


class UploadError(Exception):
    status = 400


class UploadTooLarge(UploadError):
    status = 413


class UploadRefused(UploadError):
    status = 422


SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(name: str) -> str:
    """A server-chosen file name keeping only the client's base name's safe characters and suffix."""
    base = SAFE.sub("_", Path(name.replace("\\", "/")).name).strip("._") or "upload"
    return base[-100:]


async def receive_multipart(stream: AsyncIterator[bytes], content_type: str, folder: Path, max_bytes: int) -> tuple[Path, int]:
    """The multipart field ``file`` of a request written under ``folder``; (path, bytes)."""
    ctype, params = parse_options_header(content_type)
    if ctype != b"multipart/form-data" or b"boundary" not in params:
        raise UploadError("send the recording as multipart/form-data with the field 'file' (curl -F file=@rec.zip)")
    state: dict = {"headers": {}, "field": b"", "value": b"", "out": None, "path": None, "bytes": 0, "done": False}

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["field"] += data[start:end]

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["value"] += data[start:end]

    def on_header_end() -> None:
        state["headers"][state["field"].lower()] = state["value"]
        state["field"], state["value"] = b"", b""

    def on_headers_finished() -> None:
        _, p = parse_options_header(state["headers"].get(b"content-disposition", b""))
        if p.get(b"name") == b"file" and state["path"] is None:
            name = safe_name(p.get(b"filename", b"upload").decode("utf-8", "replace"))
            folder.mkdir(parents=True, exist_ok=True)
            state["path"] = folder / name
            state["out"] = open(state["path"], "wb")

    def on_part_data(data: bytes, start: int, end: int) -> None:
        if state["out"] is not None:
            state["bytes"] += end - start
            if state["bytes"] > max_bytes:
                raise UploadTooLarge(f"upload is over the limit of {max_bytes / 1e6:.0f} MB (service.max_upload_mb)")
            state["out"].write(data[start:end])

    def on_part_end() -> None:
        if state["out"] is not None:
            state["out"].close()
            state["out"] = None
            state["done"] = True
        state["headers"] = {}

    parser = MultipartParser(params[b"boundary"], {
        "on_header_field": on_header_field, "on_header_value": on_header_value, "on_header_end": on_header_end,
        "on_headers_finished": on_headers_finished, "on_part_data": on_part_data, "on_part_end": on_part_end,
    })
    try:
        async for chunk in stream:
            parser.write(chunk)
        parser.finalize()
    except UploadError:
        _discard(state, folder)
        raise
    except Exception as e:  # noqa: BLE001 - a client gone mid-upload, or a body that is not multipart
        _discard(state, folder)
        raise UploadError(f"the upload did not arrive whole ({type(e).__name__}); nothing was kept, send it again") from None
    if not state["done"] or state["path"] is None:
        _discard(state, folder)
        raise UploadError("the upload has no complete field named 'file' (curl -F file=@recording.zip)")
    return state["path"], state["bytes"]


def _discard(state: dict, folder: Path) -> None:
    if state.get("out") is not None:
        state["out"].close()
    shutil.rmtree(folder, ignore_errors=True)


# what Python's zipfile raises on a damaged archive: besides BadZipFile, an extra field cut short
# (IndexError, struct.error), an entry "made by" a version it does not know (NotImplementedError),
# a name that is not UTF-8 or CP437 (UnicodeDecodeError), a bad deflate stream (zlib.error)
_DAMAGED = (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError, ValueError, IndexError, KeyError,
            struct.error, zlib.error)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:200] or type(e).__name__


def unpack(archive: Path, dest: Path, max_bytes: int) -> Path:
    """A zip's entries under ``dest`` (an entry that escapes it, a link or a bomb is refused);
    other files stay as they are. Returns the folder or file to open."""
    if not zipfile.is_zipfile(archive):
        return archive
    try:
        opened = zipfile.ZipFile(archive)
    except _DAMAGED as e:  # is_zipfile only looks at the end record
        raise UploadRefused(f"the zip is damaged: {_one_line(e)}") from None
    with opened as z:
        total = 0
        root = dest.resolve()
        for info in z.infolist():
            name = info.filename
            if not name:
                raise UploadRefused("the zip is damaged: an entry has an empty name")
            if name.startswith(("/", "\\")) or ".." in Path(name.replace("\\", "/")).parts or ":" in name.split("/")[0]:
                raise UploadRefused(f"zip entry {name!r} escapes the upload folder; refused")
            if stat.S_ISLNK(info.external_attr >> 16):
                raise UploadRefused(f"zip entry {name!r} is a symbolic link; refused")
            if not (root / name).resolve().is_relative_to(root):
                raise UploadRefused(f"zip entry {name!r} escapes the upload folder; refused")
            total += info.file_size
            if total > max_bytes:
                raise UploadTooLarge(f"the zip unpacks to over {max_bytes / 1e6:.0f} MB; refused")
        try:
            z.extractall(dest)
        except _DAMAGED as e:
            raise UploadRefused(f"the zip is damaged: {_one_line(e)}") from None
    archive.unlink()
    return dataset_root(dest)


def dataset_root(folder: Path) -> Path:
    """The folder inside an unpacked archive that holds the recording: the archive's single top
    folder when it has one (``desk/rgb.txt``), else the folder itself."""
    entries = [p for p in folder.iterdir() if not p.name.startswith(("__MACOSX", "."))]
    while len(entries) == 1 and entries[0].is_dir():
        folder = entries[0]
        entries = [p for p in folder.iterdir() if not p.name.startswith(("__MACOSX", "."))]
    if len(entries) == 1 and entries[0].is_file():
        return entries[0]
    return folder


def free_name(parent: Path, stem: str) -> Path:
    os.makedirs(parent, exist_ok=True)
    for i in range(10000):
        p = parent / (stem if i == 0 else f"{stem}-{i}")
        if not p.exists():
            return p
    raise UploadError("too many uploads of that name")
