"""The tracker on simulated roads: honest uncertainty on a seed it was never tuned on,
beating every other method, noiseless convergence, stops, and vehicles leaving the road.

The tracker's parameters were chosen on the shipped seeds of the default, two-way, depot
and outliers scenarios (10-minute runs); seed 8080 below was never used to choose them.

Every figure these tests read (``Evaluation.tracking``) is the clamped engine's, so they
run that engine alone (:func:`_evaluate_clamped`): ``evaluate`` would also run the
unclamped one, which takes the same stream and changes none of these numbers, at twice the
cost.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ap_agent.simulator import Scenario, load_scenario, override
from service.engine import EngineSettings, Method
from service.evaluation import METHODS, Evaluation, measure, registry_from_road, simulate

UNTUNED_SEED = 8080


def _evaluate_clamped(scenario: Scenario, seed: int) -> Evaluation:
    """``evaluate(scenario, seed)`` with only the clamped engine run: its ``tracking`` (and
    every clamped figure) is ``evaluate``'s, number for number. The two engines of
    ``evaluate`` are independent (each has its own state; the calibration probes are sent
    once per round, on the clamped engine's attempts, which do not depend on clamping), and
    ``measure`` scores each run on its own; it wants an unclamped run too, so it is given
    the clamped one again and that half of the result is meaningless here."""
    settings = EngineSettings(tracking=True)
    sim, runs, fed = simulate(scenario, seed, settings, METHODS, clamps=(True,))
    return measure(
        scenario.name,
        sim.seed,
        {True: runs[True], False: runs[True]},
        registry_from_road(sim.road),
        sim.truth,
        settings,
        METHODS,
        observations=fed,
        elapsed_s=1.0,
        lambda0=sim.road.lambda0,
    )


def test_uncertainty_is_honest_on_an_untuned_seed() -> None:
    """Squared Mahalanobis distance of the truth ≤ 1 in 35-45% of windows and ≤ 4 in
    80-90% (a 2-D normal: 39% and 86%); and the pass mark: a lower mean error than every
    other method on the same windows, at most half the patent fusion's."""
    result = _evaluate_clamped(
        override(load_scenario("default"), {"run.duration_s": 600.0}), UNTUNED_SEED
    )
    tracking = result.tracking
    assert 0.35 <= tracking["coverage_m2_le_1"] <= 0.45
    assert 0.80 <= tracking["coverage_m2_le_4"] <= 0.90
    assert tracking["lowest"]
    assert tracking["ratio_to_patent"] <= 0.5
    assert tracking["availability_alive"] == 1.0


def _tracker_run(name: str, seconds: float, seed: int | None = None):  # type: ignore[no-untyped-def]
    scenario = override(load_scenario(name), {"run.duration_s": seconds})
    sim, runs, _ = simulate(
        scenario, seed, EngineSettings(tracking=True), [Method.PATENT, Method.TRACKER], (True,)
    )
    return sim, [f for f in runs[True].fixes if f.method == Method.TRACKER.value]


def test_noiseless_input_converges_to_the_truth() -> None:
    """Exact RSSI: once a track is 30 s old (its speed learnt from a dozen subgrid
    crossings' worth of readings), its estimate is within 0.5 m of the truth in nearly every
    window inside the road, away from lane changes. The walk across the road is calm (on
    noisy readings a wider one only widens the belief, where the readings tell little), so
    during a lane change and the seconds after it the estimate trails by up to a lane:
    there the median stays under a metre and nothing is off by more than 6 m."""
    sim, fixes = _tracker_run("noiseless", 300.0)
    first: dict[str, float] = {}
    steady, changing = [], []
    for fix in fixes:
        first.setdefault(fix.mac, fix.ts)
        if fix.case != "tracker" or fix.ts - first[fix.mac] < 30.0:
            continue
        if not sim.truth.on_road(fix.mac, np.array([fix.ts]))[0]:
            continue
        assert fix.x is not None
        assert fix.y is not None
        error = math.dist((fix.x, fix.y), sim.truth.position(fix.mac, fix.ts))
        # Across-road speed over the last 6 s: a lane change under way or just done.
        velocity = sim.truth.velocities(fix.mac, fix.ts - np.arange(0.0, 6.01, 0.5))
        (ux, uy) = (math.cos(sim.road.heading_rad), math.sin(sim.road.heading_rad))
        across = np.abs(-velocity[:, 0] * uy + velocity[:, 1] * ux)
        (changing if across.max() > 0.05 else steady).append(error)
    steady_m, changing_m = np.array(steady), np.array(changing)
    assert len(steady_m) > 1000
    assert len(changing_m) > 50
    assert np.median(steady_m) < 0.1
    assert np.mean(steady_m < 0.5) > 0.95
    assert np.median(changing_m) < 1.0
    assert changing_m.max() < 6.0


def test_a_vehicle_that_stops_is_reported_stopped() -> None:
    """Windows at least 3 s into a standstill of 6 s or more: reported speed below 0.5 m/s
    in at least 80% of them."""
    sim, fixes = _tracker_run("clean", 600.0, seed=3)
    checked = stopped = 0
    for fix in fixes:
        if fix.case != "tracker" or fix.filtered is None:
            continue
        times = fix.ts + np.arange(-3.0, 3.01, 0.5)
        if np.all(sim.truth.speed(fix.mac, times) == 0.0):
            checked += 1
            stopped += fix.filtered.speed < 0.5
    assert checked > 50
    assert stopped >= 0.8 * checked


def test_a_vehicle_that_leaves_the_road_is_dropped_after_the_idle_time() -> None:
    """After a vehicle's last heard window it is predicted (flagged) for at most
    ``predict_for_s`` (10 s), then no longer reported (stale until it is forgotten)."""
    sim, fixes = _tracker_run("default", 420.0)
    by_mac: dict[str, list] = {}  # type: ignore[type-arg]
    for fix in fixes:
        by_mac.setdefault(fix.mac, []).append(fix)
    end = sim.start_time + 420.0
    finished = 0
    for mac, track in by_mac.items():
        heard = [f.ts for f in track if f.case == "tracker"]
        predicted = [f for f in track if f.case == "tracker_predicted"]
        if max(heard) > end - 70.0:
            continue  # still on the road, or not yet idle long enough, when the run ends
        finished += 1
        assert predicted, mac
        assert all(f.filtered is not None and f.filtered.predicted for f in predicted)
        assert max(f.ts for f in predicted) <= max(heard) + 10.0 + 1.0
        assert not sim.truth.present(mac, np.array([max(f.ts for f in predicted)]))[0]
    assert finished >= 5


@pytest.mark.parametrize("name", ["clean", "harsh"])
def test_tracker_beats_every_method_on_the_other_scenarios(name: str) -> None:
    result = _evaluate_clamped(
        override(load_scenario(name), {"run.duration_s": 300.0}), UNTUNED_SEED
    )
    assert result.tracking["lowest"]
