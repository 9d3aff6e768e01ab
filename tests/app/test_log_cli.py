"""``fusemap log`` and ``LOG#TOPIC`` trajectories through the command line; ATE on bag topics
checked against evo's own bag readers (API for ROS 2 bags, the ``evo_ape`` command for ROS 1)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import app
from drivers.tum import TumFolderSource
from slam.trajectory_io import read_tum
from tests.conftest import dataset
from tests.drivers import _bags

runner = CliRunner()
VENV_BIN = Path(sys.executable).parent


def _run(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def desk():
    return TumFolderSource.open(dataset("tum_fr1_desk_9"))


@pytest.fixture(scope="module")
def bags(tmp_path_factory, desk):
    d = tmp_path_factory.mktemp("cli_bags")
    content = _bags.content_from_tum(desk, odom_noise_m=0.01, seed=4)
    return {
        "mcap": _bags.write_mcap(content, d / "desk.mcap"),
        "sqlite3": _bags.write_sqlite3(content, d / "desk_sqlite3"),
        "ros1": _bags.write_ros1(content, d / "desk.bag"),
    }


def _our_ate(bag: Path) -> float:
    r = _run("eval", "ate", f"{bag}#/groundtruth/pose", f"{bag}#/odom", "--json")
    assert r.exit_code == 0, r.output
    return float(json.loads(r.output)["rmse"])


def _evo_api_ate(reader_cls, bag: Path) -> float:
    from evo import main_ape
    from evo.core import sync
    from evo.core.metrics import PoseRelation
    from evo.tools import file_interface

    with reader_cls(bag) as reader:
        ref = file_interface.read_bag_trajectory(reader, "/groundtruth/pose")
        est = file_interface.read_bag_trajectory(reader, "/odom")
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    return float(main_ape.ape(ref, est, PoseRelation.translation_part, align=True).stats["rmse"])


def test_ate_on_ros2_bag_topics_equals_evos(bags):
    from rosbags.rosbag2 import Reader

    ref = _evo_api_ate(Reader, bags["sqlite3"])
    assert ref > 0.003  # the odometry is noisy: a real comparison, not 0 = 0
    assert abs(_our_ate(bags["sqlite3"]) - ref) < 1e-6
    assert abs(_our_ate(bags["mcap"]) - ref) < 1e-6  # the same messages in an MCAP file


def test_ate_on_ros1_bag_topics_equals_evo_ape_bag(bags):
    from rosbags.rosbag1 import Reader

    evo = subprocess.run([str(VENV_BIN / "evo_ape"), "bag", str(bags["ros1"]), "/groundtruth/pose", "/odom", "-a"],
                         capture_output=True, text=True, timeout=120)
    assert evo.returncode == 0, evo.stderr
    ref = float(re.search(r"rmse\s+([0-9.eE+-]+)", evo.stdout).group(1))
    assert abs(_evo_api_ate(Reader, bags["ros1"]) - ref) < 1e-6
    assert abs(_our_ate(bags["ros1"]) - ref) < 1e-6


def test_export_a_topic_and_a_tf_chain(bags, tmp_path, desk):
    out = tmp_path / "odom.tum"
    r = _run("log", "export", f"{bags['mcap']}#/groundtruth/pose", "--out", str(out))
    assert r.exit_code == 0, r.output
    t = read_tum(out)
    gt = desk.groundtruth()
    for k in range(len(t)):
        j = int(np.searchsorted(gt.stamps_ns, t.stamps_ns[k]))
        assert gt.stamps_ns[j] == t.stamps_ns[k]
        assert np.allclose(t.poses[k][:3, 3], gt.poses[j][:3, 3], atol=1e-9)
    tf = tmp_path / "tf.tum"
    r = _run("log", "export", f"{bags['mcap']}#/tf:world.{_bags.CAMERA}", "--out", str(tf))
    assert r.exit_code == 0, r.output
    assert np.allclose(read_tum(tf).poses[:, :3, 3], t.poses[:, :3, 3], atol=1e-6)
    # base_link in the world: the tf chain goes through tf_static's mount
    r = _run("log", "export", f"{bags['mcap']}#/tf:world.base_link", "--out", str(tmp_path / "b.tum"))
    assert r.exit_code == 0, r.output
    b = read_tum(tmp_path / "b.tum")
    k = int(np.searchsorted(t.stamps_ns, b.stamps_ns[0]))
    assert t.stamps_ns[k] == b.stamps_ns[0] and len(b) >= len(t) - 1
    assert np.allclose(b.poses[0], t.poses[k] @ np.linalg.inv(_bags.T_BASE_CAMERA), atol=1e-6)


def test_export_errors_name_the_topic(bags, tmp_path):
    r = _run("log", "export", f"{bags['mcap']}#/imu/data", "--out", str(tmp_path / "x.tum"))
    assert r.exit_code != 0 and "sensor_msgs/msg/Imu is not a trajectory" in r.output
    r = _run("log", "export", f"{bags['mcap']}#/nope", "--out", str(tmp_path / "x.tum"))
    assert r.exit_code != 0 and "/odom" in r.output  # lists the pose topics it has


def test_log_info_lists_topics_types_counts(bags):
    r = _run("log", "info", str(bags["mcap"]))
    assert r.exit_code == 0, r.output
    assert "read from the summary" in r.output
    line = next(ln for ln in r.output.splitlines() if ln.startswith("/camera/rgb/image_color"))
    assert "sensor_msgs/msg/Image" in line and " 9 " in line
    r = _run("log", "info", str(bags["ros1"]))
    assert r.exit_code == 0 and "rosbag1" in r.output


def test_log_info_on_a_cut_recording_warns_with_the_offset(tmp_path, bags):
    data = bags["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    r = runner.invoke(app, ["log", "info", str(cut)])
    assert r.exit_code == 0
    assert "truncated at offset" in r.output and "read from the scan" in r.output
    r = runner.invoke(app, ["log", "recover", str(cut), str(tmp_path / "whole.mcap")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["log", "info", str(tmp_path / "whole.mcap")])
    assert "read from the summary" in r.output


def test_convert_to_ros2_and_back(tmp_path, desk):
    out = tmp_path / "ros2.mcap"
    r = _run("log", "convert", str(desk.root), str(out), "--ros2", "--max-frames", "3")
    assert r.exit_code == 0, r.output
    from drivers.registry import open_source

    src = open_source(out)
    assert src.intrinsics == desk.intrinsics and len(src) == 3
    a = next(iter(src))
    b = next(iter(desk))
    assert np.array_equal(a.colour, b.colour)
    assert np.allclose(a.depth_m(), b.depth_m(), atol=1e-6)  # TUM's 1/5000 m kept as 32FC1 metres
    gt = src.log.channels()
    assert "/groundtruth" in {c.topic for c in gt}


def test_map_refuses_a_bag_without_camera_topics(tmp_path):
    f = dataset("mcap/rosbag2") / "rosbag2_py_test_resources_mcap_talker_talker.mcap"
    r = runner.invoke(app, ["map", str(f), "--out", str(tmp_path / "m")])
    assert r.exit_code == 2
    assert "no RGB-D topics found" in r.output and "/rosout" in r.output


def test_unknown_source_lists_what_is_accepted(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    r = runner.invoke(app, ["map", str(tmp_path / "notes.txt"), "--out", str(tmp_path / "m")])
    assert r.exit_code == 2 and ".mcap" in r.output and "azure://" in r.output
