"""Shared helpers for mission-level tests: small real missions on real Zenoh sessions."""

from __future__ import annotations

import pytest

from scenarios import load_scenario
from swarm.mission import MissionSpec
from transport.faults import FaultConfig


def make_spec(name: str = "case2", faults: list[str] | None = None, **overrides) -> MissionSpec:
    scenario = load_scenario(name).with_overrides(**overrides)
    return MissionSpec(
        scenario=scenario,
        run=MissionSpec.new_run_id(scenario),
        faults=FaultConfig.from_args(faults or [], base=scenario.faults or None),
    )


@pytest.fixture
def spec_factory():
    return make_spec
