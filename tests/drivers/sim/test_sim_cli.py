import typer
from typer.testing import CliRunner

from app.commands.simulate import register


def test_simulate_command_writes_a_dataset(tmp_path):
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def _noop() -> None:  # a second command keeps typer in sub-command mode
        pass

    out = tmp_path / "lab"
    res = CliRunner().invoke(app, ["simulate", "lab", "--out", str(out), "--seed", "2", "--scale", "0.25", "--duration", "0.5", "--noise", "none"])
    assert res.exit_code == 0, res.output
    assert (out / "rgb.txt").exists() and (out / "calibration.yaml").exists()
    assert len(list((out / "depth").glob("*.png"))) == 16
    again = CliRunner().invoke(app, ["simulate", "lab", "--out", str(out), "--duration", "0.5", "--scale", "0.25"])
    assert again.exit_code == 1 and "not empty" in again.output
