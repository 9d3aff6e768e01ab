"""`fusemap map` uses a recording's wheels by default, and vision alone where there are none."""

import json

from typer.testing import CliRunner

from app.cli import app


def test_a_recording_with_wheels_is_mapped_fused_by_default(tmp_path):
    sim = tmp_path / "lab"
    r = CliRunner().invoke(app, ["simulate", "lab", "--out", str(sim), "--seed", "3", "--scale", "0.25", "--duration", "1.0"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "map"
    r = CliRunner().invoke(app, ["map", str(sim), "--out", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["fusion"] == "fused" and (out / "trajectory_fused.tum").is_file()
    assert s["lost_frames"] == 0 and "wheel_scale" in s["prior"]
    assert s["ate_rmse_m"] < 0.02


def test_a_recording_without_wheels_is_mapped_with_vision_alone_by_default(fr1_desk9, tmp_path):
    out = tmp_path / "map"
    r = CliRunner().invoke(app, ["map", str(fr1_desk9), "--out", str(out), "--fast"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "summary.json").read_text())["fusion"] == "visual"


def test_an_unknown_fusion_mode_names_the_choices(fr1_desk9, tmp_path):
    r = CliRunner().invoke(app, ["map", str(fr1_desk9), "--out", str(tmp_path / "m"), "--fusion", "magic"])
    assert r.exit_code == 2 and "auto" in r.output and "fused" in r.output
