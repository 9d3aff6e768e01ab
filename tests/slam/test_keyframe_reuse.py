"""A robot going round one room does not add keyframes without bound: a camera back where a
keyframe of the active submap was attaches to it. The simulated robot drives the lab tour there,
back and there again (3 passes, 3 mapped frames a second, as a busy live session maps it); with the
keyframes reused the later passes add few, and the trajectory is as good."""

import json

import pytest
from typer.testing import CliRunner

from app.cli import app


@pytest.fixture(scope="module")
def three_passes(tmp_path_factory):
    from drivers.sim.config import SimConfig
    from drivers.sim.dataset import write_dataset

    sim = tmp_path_factory.mktemp("lab3passes") / "lab"
    write_dataset(SimConfig(world="lab", laps=3, fps=3, scale=0.5, seed=5), sim, workers=2)
    return sim


def _map(sim, out, monkeypatch, reuse: bool):
    monkeypatch.setenv("FUSEMAP_LOOP_CLOSURE__REUSE_KEYFRAMES", "true" if reuse else "false")
    r = CliRunner().invoke(app, ["map", str(sim), "--out", str(out), "--no-mesh"])
    assert r.exit_code == 0, r.output
    return json.loads((out / "summary.json").read_text())


def test_revisited_places_reuse_their_keyframes(three_passes, tmp_path, monkeypatch):
    reused = _map(three_passes, tmp_path / "reused", monkeypatch, True)
    added = _map(three_passes, tmp_path / "added", monkeypatch, False)
    k_reused, k_added = reused["loop_closures"]["keyframes"], added["loop_closures"]["keyframes"]
    assert added["loop_closures"]["keyframe_revisits"] == 0
    assert reused["loop_closures"]["keyframe_revisits"] > 0
    # three passes over one path: without reuse about three passes' worth of keyframes
    assert k_reused <= 0.6 * k_added, (k_reused, k_added)
    assert reused["lost_frames"] <= added["lost_frames"]
    assert reused["ate_rmse_m"] <= added["ate_rmse_m"] * 1.2 + 0.0005, (reused["ate_rmse_m"], added["ate_rmse_m"])
