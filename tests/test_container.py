"""The image's and compose's commands name commands, options and routes that exist."""

from __future__ import annotations

import json
import re
from pathlib import Path

import typer
import yaml

from app.cli import app as cli_app

ROOT = Path(__file__).resolve().parents[1]


def _json_instruction(name: str) -> list[str]:
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    m = re.findall(rf"^{name}\s+(\[.*\])\s*$", text, re.M)
    assert m, f"Dockerfile has no exec-form {name}"
    return json.loads(m[-1])


def _parses(argv: list[str]) -> None:
    """argv (after 'fusemap') parses as a command of the CLI, without running it."""
    group = typer.main.get_command(cli_app)
    name, cmd, rest = group.resolve_command(group.make_context("fusemap", list(argv), resilient_parsing=True), list(argv))
    assert cmd is not None, argv
    cmd.make_context(name, rest)  # raises click.UsageError on an unknown option or a bad value


def test_the_image_runs_the_service_with_options_that_exist():
    assert _json_instruction("ENTRYPOINT") == ["fusemap"]
    cmd = _json_instruction("CMD")
    assert cmd[0] == "serve"
    _parses(cmd)


def test_the_healthcheck_asks_a_route_the_service_has():
    text = (ROOT / "Dockerfile").read_text()
    m = re.search(r"HEALTHCHECK.*?http://127\.0\.0\.1:(\d+)(/\w+)", text, re.S)
    assert m, "the Dockerfile has no HEALTHCHECK on the service's port"
    port, route = m.groups()
    assert port in _json_instruction("CMD")
    from app.service.main import create_app
    from app.service.state import ServiceConfig

    routes = set(create_app(ServiceConfig(data_dir=ROOT, token="t")).openapi()["paths"])
    assert route in routes


def test_compose_commands_are_commands_of_the_cli():
    doc = yaml.safe_load((ROOT / "compose.yaml").read_text())
    services = doc["services"]
    assert {"fusemap", "demo"} <= set(services)
    assert services["demo"]["profiles"] == ["demo"]
    for name, svc in services.items():
        _parses(svc["command"])
    ports = {p.split(":")[0] for p in services["fusemap"]["ports"]}
    cmd = services["fusemap"]["command"]
    assert cmd[cmd.index("--port") + 1] in ports and cmd[cmd.index("--viewer-port") + 1] in ports
    assert any("ttyUSB" in d for d in services["fusemap"]["devices"])
