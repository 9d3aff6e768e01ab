"""Every parser of outside input, fuzzed for 60 cases on each run (bench/fuzz.py runs 10^5).

A case passes when the parser returns a value that passes its checks or raises our own error type
with a one-line message; see tests/fuzz/targets.py.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from tests.fuzz.targets import TARGETS, Target, one_case


@pytest.mark.parametrize("target", TARGETS, ids=[t.name for t in TARGETS])
def test_parser_returns_a_value_or_our_error(target: Target) -> None:
    @settings(max_examples=60, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(target.strategy)
    def case(value) -> None:
        one_case(target, value)

    case()


# -- inputs the 10^5-case runs of bench/fuzz.py found, kept as cases of their own ---------------------


def _zip(entries: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in entries.items():
            z.writestr(zipfile.ZipInfo(name), data)
    return buf.getvalue()


@pytest.mark.parametrize("case", ["empty entry name", "unknown zip version"])
def test_a_damaged_zip_is_refused_with_one_line(tmp_path, case: str) -> None:
    from app.service.upload_receiver import UploadRefused, unpack

    if case == "empty entry name":  # zipfile's ZipInfo.is_dir() indexes the name: IndexError
        data = _zip({"rec/rgb.txt": b"# colour\n", "": b"x"})
    else:  # "version needed to extract" 14.8 in the central directory: NotImplementedError
        data = bytearray(_zip({"rec/rgb.txt": b"# colour\n"}))
        at = data.index(b"PK\x01\x02")
        data[at + 6 : at + 8] = (148).to_bytes(2, "little")
        data = bytes(data)
    archive = tmp_path / "upload.zip"
    archive.write_bytes(data)
    with pytest.raises(UploadRefused) as e:
        unpack(archive, tmp_path / "out", 1 << 20)
    msg = str(e.value)
    assert msg.startswith("the zip is damaged") and "\n" not in msg, msg


def test_a_rig_with_an_unknown_wheel_field_names_it_on_one_line() -> None:
    from app.sessions.ingest import IngestError, camera_from_json

    bad = {"type": "camera", "width": 64, "height": 48, "fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0, "depth_scale": 1000.0,
           "rig": {"wheel": {"radius_m\n": 0.1}}}
    with pytest.raises(IngestError) as e:
        camera_from_json(bad)
    msg = str(e.value)
    assert "\n" not in msg and "'radius_m\\n'" in msg and "track_width_m" in msg, msg
