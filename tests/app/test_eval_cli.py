"""``fusemap eval ate|rpe`` through the command line, checked against evo."""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from app.commands import eval as eval_command

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")


def data_dir() -> Path:
    """The shared sensor data: ``$FUSEMAP_DATA`` or ``../shared/data`` next to the repository."""
    root = Path(os.environ.get("FUSEMAP_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"shared data folder not found at {root}; set FUSEMAP_DATA to run this test")
    return root


@pytest.fixture(scope="module")
def paths() -> tuple[str, str]:
    d = data_dir() / "trajectories"
    gt, est = d / "freiburg1_xyz-groundtruth.txt", d / "freiburg1_xyz-rgbdslam.txt"
    if not (gt.is_file() and est.is_file()):
        pytest.skip(f"{d} lacks the freiburg1_xyz trajectories; set FUSEMAP_DATA to the full data folder")
    return str(gt), str(est)


@pytest.fixture(scope="module")
def cli() -> typer.Typer:
    app = typer.Typer()
    eval_command.register(app)
    return app


def run(cli: typer.Typer, *args: str):
    return CliRunner().invoke(cli, ["eval", *args])


def evo_pair(paths: tuple[str, str]):
    file_interface = pytest.importorskip("evo.tools.file_interface", reason="evo is a test extra: pip install -e .[test]")
    sync = pytest.importorskip("evo.core.sync")
    ref = file_interface.read_tum_trajectory_file(paths[0])
    est = file_interface.read_tum_trajectory_file(paths[1])
    return sync.associate_trajectories(ref, est, max_diff=0.01)


def test_ate_json_matches_evo_with_alignment(cli: typer.Typer, paths: tuple[str, str]) -> None:
    metrics = pytest.importorskip("evo.core.metrics")
    evo_ref, evo_est = evo_pair(paths)
    aligned = copy.deepcopy(evo_est)
    aligned.align(evo_ref)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((evo_ref, aligned))
    theirs = ape.get_all_statistics()

    result = run(cli, "ate", *paths, "--json")
    assert result.exit_code == 0, result.output
    ours = json.loads(result.stdout)
    assert ours["n"] == evo_ref.num_poses
    for key in STAT_KEYS:
        assert ours[key] == pytest.approx(theirs[key], abs=1e-6), key


def test_rpe_json_matches_evo_per_frame(cli: typer.Typer, paths: tuple[str, str]) -> None:
    metrics = pytest.importorskip("evo.core.metrics")
    evo_ref, evo_est = evo_pair(paths)
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames)
    rpe.process_data((evo_ref, evo_est))
    theirs = rpe.get_all_statistics()

    result = run(cli, "rpe", *paths, "--json", "--delta", "1", "--delta-unit", "frames")
    assert result.exit_code == 0, result.output
    ours = json.loads(result.stdout)
    assert ours["n"] == len(rpe.error)
    assert ours["delta_unit"] == "frames"
    for key in STAT_KEYS:
        assert ours[key] == pytest.approx(theirs[key], abs=1e-6), key


def test_no_align_gives_a_larger_error_and_tables_print(cli: typer.Typer, paths: tuple[str, str]) -> None:
    aligned = json.loads(run(cli, "ate", *paths, "--json").stdout)
    raw = run(cli, "ate", *paths, "--json", "--no-align")
    assert raw.exit_code == 0, raw.output
    assert json.loads(raw.stdout)["rmse"] > aligned["rmse"]
    table = run(cli, "ate", *paths)
    assert table.exit_code == 0
    assert "rmse" in table.stdout and f"{aligned['rmse']:.6f}" in table.stdout
    per_second = run(cli, "rpe", *paths, "--delta-unit", "seconds")
    assert per_second.exit_code == 0, per_second.output
    assert "rotation (deg)" in per_second.stdout and "1 seconds apart" in per_second.stdout


def test_bad_file_exits_with_a_clear_message(cli: typer.Typer, paths: tuple[str, str], tmp_path: Path) -> None:
    bad = tmp_path / "est.txt"
    bad.write_text("# estimate\n1305031102.16 1 2 3 0 0 0\n")
    result = run(cli, "ate", paths[0], str(bad), "--json")
    assert result.exit_code == 1
    assert f"line 2 of {bad}: TUM trajectory lines need 8 numbers" in result.stderr
    assert result.stdout == ""
    far = tmp_path / "late.txt"
    far.write_text("5 0 0 0 0 0 0 1\n6 1 0 0 0 0 0 1\n7 2 1 0 0 0 0 1\n")
    result = run(cli, "rpe", paths[0], str(far))
    assert result.exit_code == 1
    assert "no stamps of the estimate" in result.stderr
