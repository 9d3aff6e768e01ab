"""Every parser of outside input, fuzzed for 60 cases on each run (bench/fuzz.py runs 10^5).

A case passes when the parser returns a value that passes its checks or raises our own error type
with a one-line message; see tests/fuzz/targets.py.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from tests.fuzz.targets import TARGETS, Target, one_case


@pytest.mark.parametrize("target", TARGETS, ids=[t.name for t in TARGETS])
def test_parser_returns_a_value_or_our_error(target: Target) -> None:
    @settings(max_examples=60, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(target.strategy)
    def case(value) -> None:
        one_case(target, value)

    case()
