"""The columnar close against the scalar one on every shipped scenario.

Each scenario of the simulator (``shipped_scenarios()``) and of ``bench/scenarios`` runs
through :func:`service.evaluation.replay.simulate` twice, ``EngineSettings(columnar=False)``
and ``columnar=True``, with every method (tracking on). Every fix must have the same case,
subgrid and k and a position within 1e-9 m (the columnar path is built to agree bit for
bit; the bound is the spec's). A fix that differs is allowed only when one of its pairs lies
on the tangency boundary ``| |d_i + d_j − l| − ε | ≤ 1e-9 m`` (a tie the two paths may
decide apart), and such ties are counted and reported (``record_property``, and the
``-s`` output); they must stay below 1 in 10,000 fixes.

Each scenario is cut to its first ``COMPARE_DURATION_S`` simulated seconds (whole runs are
30 minutes each; ``RSSI_COMPARE_DURATION_S=1800`` runs them whole): 70 s takes in the first
calibration round (due at 60 s, ``calibration_interval_s``) and ten seconds of fixes on its
λ. The 1,000-vehicle queue of the benchmark is cut to ``QUEUE_DURATION_S`` (its two runs
with the tracker on 1,000 vehicles cost about 6 s per simulated second; 4 s give thousands
of fixes, tracks carried over several windows).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from ap_agent.simulator import RoadSimulator, Scenario, load_scenario, shipped_scenarios
from service.engine import EngineSettings, Method, PositionFix
from service.evaluation.replay import registry_from_road, simulate
from service.positioning import Subgrid

COMPARE_DURATION_S = float(os.environ.get("RSSI_COMPARE_DURATION_S", "70"))
QUEUE_DURATION_S = float(os.environ.get("RSSI_COMPARE_DURATION_S", "4"))
BENCH_SCENARIOS = sorted((Path(__file__).parents[3] / "bench" / "scenarios").glob("*.toml"))
SCENARIOS = [*shipped_scenarios(), *(str(p) for p in BENCH_SCENARIOS)]
METHODS = tuple(Method)
POSITION_TOLERANCE_M = 1e-9
TIE_TOLERANCE_M = 1e-9


def cut(scenario: Scenario, duration_s: float) -> Scenario:
    run = scenario.run.model_copy(update={"duration_s": min(scenario.run.duration_s, duration_s)})
    return scenario.model_copy(update={"run": run})


def on_epsilon_boundary(fix: PositionFix, geometry: Subgrid, epsilon: float) -> bool:
    """Whether a pair of the fix's heard labels is within rounding of tangency's ε."""
    labels = sorted(fix.aps)
    for n, i in enumerate(labels):
        for j in labels[n + 1 :]:
            l = math.dist(geometry.aps[i], geometry.aps[j])
            total = fix.aps[i].distance_m + fix.aps[j].distance_m
            if abs(abs(total - l) - epsilon) <= TIE_TOLERANCE_M:
                return True
    return False


def same(a: PositionFix, b: PositionFix) -> bool:
    if (a.mac, a.window, a.method, a.case, a.subgrid_id, a.k) != (
        b.mac,
        b.window,
        b.method,
        b.case,
        b.subgrid_id,
        b.k,
    ):
        return False
    if (a.x is None) != (b.x is None):
        return False
    if a.x is None:
        return True
    assert a.y is not None
    assert b.x is not None
    assert b.y is not None
    return math.hypot(a.x - b.x, a.y - b.y) <= POSITION_TOLERANCE_M


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS, ids=lambda s: Path(s).stem)
def test_columnar_gives_the_scalar_fixes(name: str, record_property: pytest.RecordProperty) -> None:
    scenario = load_scenario(name)
    many = scenario.vehicles.count > 100
    scenario = cut(scenario, QUEUE_DURATION_S if many else COMPARE_DURATION_S)
    seed = scenario.run.seed
    runs = {}
    for columnar in (False, True):
        settings = EngineSettings(tracking=True, columnar=columnar)
        _sim, by_clamp, _fed = simulate(scenario, seed, settings, METHODS, clamps=(True,))
        runs[columnar] = by_clamp[True]
    scalar, columnar_run = runs[False].fixes, runs[True].fixes
    assert len(scalar) == len(columnar_run)
    assert len(scalar) > 100
    geometry = _geometries(scenario)
    ties = 0
    for a, b in zip(scalar, columnar_run, strict=True):
        if same(a, b):
            continue
        assert a.subgrid_id is not None
        assert on_epsilon_boundary(a, geometry[a.subgrid_id], EngineSettings().epsilon_m), (a, b)
        ties += 1
    record_property("fixes", len(scalar))
    record_property("ties", ties)
    print(f"{Path(name).stem}: {len(scalar)} fixes, {ties} differ at an ε tie")
    assert ties <= len(scalar) / 10_000
    assert runs[False].calibrations == runs[True].calibrations


def _geometries(scenario: Scenario) -> dict[str, Subgrid]:
    """Each subgrid's geometry by id, from the registry the evaluation builds."""
    registry = registry_from_road(RoadSimulator(scenario, scenario.run.seed).road)
    position = {ap.ap_id: (ap.x, ap.y) for ap in registry.aps}
    return {
        info.subgrid_id: Subgrid(*(position[ap_id] for ap_id in info.ap_ids))
        for info in registry.subgrids
    }
