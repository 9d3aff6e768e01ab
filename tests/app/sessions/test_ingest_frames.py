"""Frame messages of the ingest protocol decoded on the reader thread: good images, wrong sizes,
and images whose header claims far more pixels than the message carries (a decompression bomb)."""

from __future__ import annotations

import json
import struct
import zlib

import cv2
import numpy as np
import pytest

from app.sessions.ingest import CameraAnnouncement, IngestError, decode_frame, parse_binary
from slam.rig import HANDHELD
from slam.types import CameraIntrinsics

K = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
CAMERA = CameraAnnouncement(K, 1000.0, HANDHELD)


def message(depth: bytes, colour: bytes, size=(64, 48), depth_enc="png", colour_enc="jpeg") -> bytes:
    w, h = size
    header = json.dumps({"stamp_ns": 7, "depth": {"encoding": depth_enc, "width": w, "height": h, "size": len(depth)},
                         "colour": {"encoding": colour_enc, "width": w, "height": h, "size": len(colour)}}).encode()
    return b"FMF1" + struct.pack("<I", len(header)) + header + depth + colour


def png_claiming(width: int, height: int, bit_depth: int = 16, colour_type: int = 0) -> bytes:
    """A valid PNG signature and IHDR for a width x height image, with a tiny IDAT (a few rows' worth)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1024)) + chunk(b"IEND", b"")


def images(size=(64, 48)) -> tuple[bytes, bytes]:
    w, h = size
    depth = (np.arange(w * h, dtype=np.uint16).reshape(h, w) % 4000 + 500).astype(np.uint16)
    colour = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return cv2.imencode(".png", depth)[1].tobytes(), cv2.imencode(".jpg", colour)[1].tobytes()


def test_a_good_frame_decodes_at_the_cameras_size():
    d, c = images()
    f = decode_frame(parse_binary(message(d, c), 1 << 20), CAMERA)
    assert f.depth.shape == (48, 64) and f.colour.shape == (48, 64, 3) and f.stamp_ns == 7
    assert int(f.depth[0, 1]) == 501


def test_an_image_of_another_size_than_its_header_says_is_refused_before_decoding(monkeypatch):
    d, c = images((80, 60))  # the message header says 64x48, the PNG holds 80x60
    calls = []
    monkeypatch.setattr(cv2, "imdecode", lambda *a: calls.append(a))
    with pytest.raises(IngestError, match=r"depth PNG holds a 80x60 image but the camera is 64x48"):
        decode_frame(parse_binary(message(d, c), 1 << 20), CAMERA)
    assert not calls


def test_a_decompression_bomb_is_refused_without_decoding(monkeypatch):
    """A 2 kB PNG claiming 40000x40000 16-bit pixels (3.2 GB once decoded) is refused from its header."""
    bomb = png_claiming(40000, 40000)
    assert len(bomb) < 4096
    _, c = images()
    calls = []
    monkeypatch.setattr(cv2, "imdecode", lambda *a: calls.append(a))
    with pytest.raises(IngestError) as e:
        decode_frame(parse_binary(message(bomb, c), 1 << 20), CAMERA)
    assert not calls, "the bomb reached the decoder"
    assert "depth" in str(e.value) and "\n" not in str(e.value)


def test_a_modest_lie_in_the_png_header_is_named_with_both_sizes():
    lie = png_claiming(640, 480)
    _, c = images()
    with pytest.raises(IngestError, match=r"holds a 640x480 image but the camera is 64x48"):
        decode_frame(parse_binary(message(lie, c), 1 << 20), CAMERA)


def test_bytes_that_are_no_image_get_one_line():
    _, c = images()
    with pytest.raises(IngestError, match=r"depth image is not a readable PNG") as e:
        decode_frame(parse_binary(message(b"not a png at all", c), 1 << 20), CAMERA)
    assert "\n" not in str(e.value)

