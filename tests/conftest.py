"""Shared fixtures: the real recorded data lives outside the repository."""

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


@pytest.fixture
def fr1_desk9() -> Path:
    return dataset("tum_fr1_desk_9")


@pytest.fixture
def fr1_rpy_head() -> Path:
    return dataset("tum_fr1_rpy_head")


@pytest.fixture
def threedmatch5() -> Path:
    return dataset("3dmatch_5/seq-01")
