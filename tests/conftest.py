"""Test-wide configuration: hypothesis profiles, and the longest tests first.

``CI=true`` selects a derandomised profile, so a CI run explores the same examples every
time; locally hypothesis explores new ones on each run.
"""

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("dev", deadline=None)
settings.register_profile(
    "ci",
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")


LONGEST_FIRST = (
    "tests/integration/recording/test_record_live.py",
    "tests/integration/recording/test_record_process.py",
    "tests/integration/centre/test_two_way_live.py",
    "tests/integration/evaluation/test_tracker.py",
    "tests/unit/engine/test_engine_columnar_scenarios.py",
    "tests/integration/evaluation/test_evaluation.py",
    "tests/unit/engine/test_engine_drafts.py",
    "tests/unit/positioning/test_columnar.py",
    "tests/unit/positioning/test_properties.py",
)
"""Run first, in this order (each module's tests in their own order, every other test after
them in collection order): the longest test (a 3-minute live world), the two-way road on a
live clock beside it, then the modules that compute the most, tens of seconds each of CPU
only. With ``--maxschedchunk=1`` (pyproject) xdist hands each worker two tests to start
with (the recordings to the first, the two-way road and the tracker's first to the second)
and then its next test as it frees, so the long live test starts at once instead of last
and the CPU-bound work fills the other workers beside it. The tests that start many
processes on a live clock (the demo's 22 agents) keep their place after these: beside the
live recording, the two-way road and the CPU-bound work they would load the machine far
beyond the two busy processes every test must stand (the two-way road's batches then came
over 10 s late and were refused for clock skew)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {path: n for n, path in enumerate(LONGEST_FIRST)}
    last = len(LONGEST_FIRST)
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], last))
