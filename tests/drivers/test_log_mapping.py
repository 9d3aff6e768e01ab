"""Logs through the normal mapping path: a ROS 2 bag the tests write maps with fusion (its IMU
levelled through tf_static's mounts), the same messages as sqlite3 and ROS 1 map the same, and a
TUM folder converted to MCAP maps like the folder."""

from __future__ import annotations

import numpy as np
import pytest

from app.mapping_job import run_mapping
from app.settings import load_settings
from drivers.logs.convert import convert
from drivers.registry import open_source
from drivers.tum import TumFolderSource
from tests.conftest import dataset
from tests.drivers import _bags

FRAMES = 5


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    desk = TumFolderSource.open(dataset("tum_fr1_desk_9"), max_frames=FRAMES)
    content = _bags.content_from_tum(desk, odom_noise_m=0.005)
    d = tmp_path_factory.mktemp("map_bags")
    return {
        "mcap": _bags.write_mcap(content, d / "desk.mcap"),
        "sqlite3": _bags.write_sqlite3(content, d / "desk_sqlite3"),
        "ros1": _bags.write_ros1(content, d / "desk.bag"),
    }


def test_a_ros2_bag_maps_with_fusion_and_its_sqlite3_and_ros1_copies_map_the_same(bags, tmp_path):
    settings = load_settings(None, {"tracking": {"feature_matcher": "flow", "feature_count": 300}})
    runs = {}
    for kind, path in bags.items():
        src = open_source(path)
        assert src.rig().R_camera_imu is not None and len(src.imu()) > 0 and len(src.poses()) > 0
        runs[kind] = run_mapping(src, tmp_path / kind, settings, "fused", write_mesh=False, write_map=False)
    ref = runs["mcap"]
    assert ref.summary["fusion"] == "fused" and ref.summary["frames"] == FRAMES and ref.summary["lost_frames"] == 0
    assert ref.summary["prior"]["gravity_intervals_used"] > 0  # the bag's accelerometer levelled vision
    for kind in ("sqlite3", "ros1"):
        assert np.array_equal(runs[kind].trajectory.stamps_ns, ref.trajectory.stamps_ns)
        assert np.abs(runs[kind].trajectory.poses - ref.trajectory.poses).max() < 1e-5, kind  # Open3D's threaded sums: 1e-7 run to run


def test_tum_folder_converted_to_mcap_maps_like_the_folder(tmp_path):
    folder = TumFolderSource.open(dataset("tum_fr1_desk_9"), max_frames=FRAMES)
    report = convert(folder, tmp_path / "desk.mcap")
    assert report.frames == FRAMES
    log = open_source(tmp_path / "desk.mcap")
    assert log.intrinsics == folder.intrinsics and log.depth_scale == folder.depth_scale
    gt_a, gt_b = folder.groundtruth(), log.groundtruth()
    assert np.array_equal(gt_a.stamps_ns, gt_b.stamps_ns) and np.allclose(gt_a.poses, gt_b.poses, atol=1e-12)
    settings = load_settings(None, {"tracking": {"feature_matcher": "flow", "feature_count": 300}})
    a = run_mapping(folder, tmp_path / "a", settings, write_mesh=False, write_map=False)
    b = run_mapping(log, tmp_path / "b", settings, write_mesh=False, write_map=False)
    assert np.array_equal(a.trajectory.stamps_ns, b.trajectory.stamps_ns)
    assert np.abs(a.trajectory.poses - b.trajectory.poses).max() < 1e-5
    assert b.summary["ate_rmse_m"] == pytest.approx(a.summary["ate_rmse_m"], abs=1e-6)
