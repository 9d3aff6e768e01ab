"""A frame vision loses is integrated at the pose the wheels measured, so the map grows through
the stretch and tracking comes back at once. The simulated robot turns 90 degrees in place in the
lab seen at 3 frames a second (13 degrees between frames, as a busy live session maps it): vision
loses the turn, the wheels hold the pose. Before this, a lost frame was never integrated with a
global map, tracking stayed lost against a model that no longer covered the view (16 frames of
119 on the lab tour), and the map had a hole there."""

import json

import pytest
from typer.testing import CliRunner

from app.cli import app
from slam.priors import FusedPrior


@pytest.fixture(scope="module")
def slow_lab(tmp_path_factory):
    sim = tmp_path_factory.mktemp("lab3fps") / "lab"
    r = CliRunner().invoke(app, ["simulate", "lab", "--out", str(sim), "--seed", "2", "--scale", "0.5", "--duration", "9",
                                 "--fps", "3"])
    assert r.exit_code == 0, r.output
    return sim


def _map(sim, out):
    r = CliRunner().invoke(app, ["map", str(sim), "--out", str(out), "--fusion", "fused", "--no-mesh"])
    assert r.exit_code == 0, r.output
    return json.loads((out / "summary.json").read_text())


def test_frames_lost_in_a_fast_turn_are_integrated_at_the_wheels_pose(slow_lab, tmp_path, monkeypatch):
    bridged = _map(slow_lab, tmp_path / "bridged")
    monkeypatch.setattr(FusedPrior, "pose_measured", property(lambda self: False))
    unbridged = _map(slow_lab, tmp_path / "unbridged")
    assert unbridged["lost_frames"] >= 5, unbridged["lost_spans"]  # the effect exists on this run
    assert bridged["lost_frames"] <= unbridged["lost_frames"] // 2, (bridged["lost_spans"], unbridged["lost_spans"])
    # the wheels' pose is good enough to map at: the trajectory stays within a centimetre
    assert bridged["ate"]["rmse"] < 0.01, bridged["ate"]
    assert bridged["ate"]["rmse"] < unbridged["ate"]["rmse"] + 0.002
