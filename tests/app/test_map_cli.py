import json

import numpy as np
from typer.testing import CliRunner

from app.cli import app
from slam.trajectory_io import read_tum


def test_map_writes_trajectory_mesh_summary_and_config(fr1_desk9, tmp_path):
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["map", str(fr1_desk9), "--out", str(out), "--fast"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 9 and s["lost_frames"] == 0
    assert s["fps"] > 0 and s["seconds"] > 0
    # against what a camera that never moves scores on these frames (0.036 m, 14 mm / 1.25 deg per frame)
    still = s["still_camera"]
    assert still["ate_rmse_m"] > 0.03
    assert 0 < s["ate_rmse_m"] < 0.35 * still["ate_rmse_m"], (s["ate_rmse_m"], still)
    assert s["rpe_frame"]["rmse"] < 0.5 * still["rpe_frame_m"]
    assert "rpe_frame" in s and s["rpe_frame"]["n"] == 8
    assert s["settings"]["mapping"]["voxel_size_m"] == 0.015
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == 9 and np.allclose(traj.poses[0], np.eye(4))
    assert (out / "mesh.ply").stat().st_size > 100000
    assert (out / "config.yaml").read_text().count("tracking") == 1
    assert (out / "map.npz").is_file()


def test_a_run_over_its_memory_budget_spills_submaps_and_leaves_no_folder_behind(fr1_desk9, tmp_path, monkeypatch):
    """A submap every two keyframes and almost no voxel memory: the inactive submaps go to disk, the
    map and grid are made from them, and the folder they went to is gone once the run has ended."""
    import tempfile

    spill_root = tmp_path / "tmp"
    spill_root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spill_root))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("loop_closure:\n  submap_keyframes: 2\n  submap_distance_m: 0.0\n  keyframe_frames: 2\n"
                   "  memory_budget_mb: 0.001\n")
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["map", str(fr1_desk9), "--out", str(out), "--fast", "--config", str(cfg)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["loop_closures"]["submaps"] >= 2 and s["loop_closures"]["submaps_on_disk"] >= 1, s["loop_closures"]
    assert (out / "mesh.ply").stat().st_size > 100000 and (out / "map.npz").is_file()
    assert list(spill_root.iterdir()) == []


def test_config_file_and_bad_settings(fr1_desk9, tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("tracking:\n  method: nonsense\n")
    r = CliRunner().invoke(app, ["map", str(fr1_desk9), "--out", str(tmp_path / "o"), "--config", str(cfg)])
    assert r.exit_code == 2
    assert "method" in r.output


def test_missing_source_is_a_clear_error(tmp_path):
    r = CliRunner().invoke(app, ["map", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "does not exist" in " ".join(r.output.split())


def test_a_run_that_fails_midway_keeps_what_it_mapped(fr1_desk9, tmp_path):
    out = tmp_path / "o"
    cfg = tmp_path / "c.yaml"
    cfg.write_text("mapping:\n  max_blocks: 320\n  block_count: 100\n")  # the desk outgrows it after a few frames
    r = CliRunner().invoke(app, ["map", str(fr1_desk9), "--out", str(out), "--config", str(cfg)])
    assert r.exit_code == 2
    assert "budget" in " ".join(r.output.split())
    s = json.loads((out / "summary.json").read_text())
    assert "budget" in s["error"]
    assert 1 <= s["frames"] < 9  # the frames before the one that broke the budget are kept
    assert len(read_tum(out / "trajectory.tum")) == s["frames"]


def test_starting_in_a_saved_map_says_what_is_wrong(fr1_desk9, tmp_path):
    """--map names a folder an earlier run wrote; --mode needs it; neither mistake starts a run."""
    run = CliRunner()
    r = run.invoke(app, ["map", str(fr1_desk9), "--out", str(tmp_path / "a"), "--map", str(tmp_path / "none")])
    assert r.exit_code == 2
    assert "no saved map at" in " ".join(r.output.split()) and "--out folder of an earlier" in " ".join(r.output.split())
    r = run.invoke(app, ["map", str(fr1_desk9), "--out", str(tmp_path / "b"), "--mode", "extend"])
    assert r.exit_code == 2 and "--mode needs --map" in r.output
    assert not (tmp_path / "b" / "summary.json").exists()
