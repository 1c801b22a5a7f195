"""Fixtures of the simulator tests: shipped scenarios and small variants that run fast."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from ap_agent.sources.scenario import Scenario, load_scenario, override
from ap_agent.sources.simulator import RoadSimulator

SMALL: dict[str, Any] = {
    "road.subgrids": 3,
    "vehicles.count": 6,
    "run.duration_s": 120.0,
}
"""A 60 m road with 6 vehicles for 2 minutes: enough of everything, quick to build."""


@pytest.fixture(scope="session")
def default_scenario() -> Scenario:
    return load_scenario("default")


@pytest.fixture(scope="session")
def small_scenario(default_scenario: Scenario) -> Scenario:
    return override(default_scenario, SMALL)


@pytest.fixture(scope="session")
def make_small(default_scenario: Scenario) -> Callable[..., Scenario]:
    """``make_small({"channel.sigma_db": 0.0})``: the small scenario with changes."""

    def make(changes: dict[str, Any] | None = None) -> Scenario:
        return override(default_scenario, {**SMALL, **(changes or {})})

    return make


@pytest.fixture(scope="module")
def default_sim(default_scenario: Scenario) -> RoadSimulator:
    """The default scenario's simulator; tests must only read from it (observations, truth)."""
    return RoadSimulator(default_scenario)
