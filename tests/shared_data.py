"""Where the real recorded data is (outside the repository); importable from any test folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    return Path(os.environ.get("FUSEMAP_DATA", ROOT.parent / "shared" / "data"))


def dataset(name: str) -> Path:
    """Path to a dataset folder, or skip the test with a message saying where it was looked for."""
    p = data_root() / name
    if not p.exists():
        pytest.skip(f"real data {name} not found at {p}; set FUSEMAP_DATA to the shared data folder")
    return p
