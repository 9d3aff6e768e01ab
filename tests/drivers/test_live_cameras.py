"""Live camera URLs where no camera (or SDK) is present give one clear DriverError, not a crash."""

from __future__ import annotations

import pytest

from drivers import DriverError
from drivers.registry import detect, open_source


def test_realsense_without_a_camera():
    assert detect("realsense://") == "realsense"
    try:
        cam = open_source("realsense://")
    except DriverError as e:
        assert "realsense://" in str(e) and "\n" not in str(e)
    else:  # a machine with a camera plugged in
        assert cam.intrinsics.width > 0


def test_azure_kinect_without_the_sdk_or_device():
    try:
        cam = open_source("azure://0")
    except DriverError as e:
        assert "azure://0" in str(e) and ("SDK" in str(e) or "Azure Kinect" in str(e))
    else:
        cam.close()
    with pytest.raises(DriverError, match="index must be a number"):
        open_source("azure://front")


def test_unknown_scheme_lists_what_is_accepted():
    with pytest.raises(DriverError, match="realsense://") as e:
        open_source("kinect2://0")
    assert ".mcap" in str(e.value)
