"""``/metrics``: fixes the live stream could not serialize are counted and exposed; every
reject cause is a series from the start."""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from ap_agent.simulator import RoadSimulator, load_scenario
from ap_agent.wire import RejectCause
from service.adapters.fanout import EncodedFix, FixFanout
from service.adapters.metrics import metrics_registry
from service.adapters.sql import Database, SqlStorage
from service.adapters.ws import WebSocketHub
from service.engine import PositionFix
from service.evaluation import registry_from_road
from service.runtime import BATCH_CAUSES, CLIENT_OBSERVATION_CAUSES, Centre
from service.settings import CentreSettings


def fix(mac: str, lam: float = 2.5) -> PositionFix:
    return PositionFix(
        mac=mac,
        ts=1.0,
        window=1,
        method="patent",
        road_id="r",
        subgrid_id="s",
        k=1,
        case="k1_no_history",
        x=None,
        y=None,
        s=None,
        t=None,
        aps={},
        lam=lam,
        a_dbm=-40.0,
    )


@pytest.fixture
async def centre(tmp_path: Path) -> AsyncIterator[Centre]:
    database = Database(f"sqlite:///{tmp_path / 'unused.db'}")
    settings = CentreSettings(database_url=f"sqlite:///{tmp_path / 'unused.db'}")
    yield Centre(settings, SqlStorage(database), clock=lambda: 1.0)
    await database.dispose()


def scrape(text: bytes) -> dict[str, float]:
    return {
        sample.name: sample.value
        for family in text_string_to_metric_families(text.decode())
        for sample in family.samples
        if not sample.labels
    }


async def test_fixes_the_fanout_cannot_serialize_are_in_the_metrics(centre: Centre) -> None:
    taken: list[EncodedFix] = []
    fanout = FixFanout([taken.extend])
    registry = metrics_registry(centre, WebSocketHub(10), fanout)
    assert scrape(generate_latest(registry))["rssi_fix_encode_errors_total"] == 0
    fanout([fix("02:00:00:00:00:01"), fix("02:00:00:00:00:02", lam=math.nan)])
    assert [f.mac for f, _text in taken] == ["02:00:00:00:00:01"]
    assert scrape(generate_latest(registry))["rssi_fix_encode_errors_total"] == 1


def rejected_series(text: bytes) -> dict[str, float]:
    return {
        sample.labels["cause"]: sample.value
        for family in text_string_to_metric_families(text.decode())
        for sample in family.samples
        if sample.name == "rssi_rejected_total"
    }


async def test_every_reject_cause_is_a_series_from_the_start(centre: Centre) -> None:
    registry = metrics_registry(centre, WebSocketHub(10), FixFanout([]))
    assert rejected_series(generate_latest(registry)) == {c.value: 0.0 for c in RejectCause}
    centre.ingest_batch(b"{not json")
    centre.ingest_batch(b'{"v": 1.0}')
    series = rejected_series(generate_latest(registry))
    assert list(series) == [c.value for c in RejectCause]
    assert (series["bad_json"], series["bad_version"], series["late"]) == (1.0, 1.0, 0.0)


def test_the_ingests_causes_are_members() -> None:
    members = {c.value for c in RejectCause}
    assert BATCH_CAUSES.issubset(members)
    assert CLIENT_OBSERVATION_CAUSES.issubset(members)


async def test_admission_track_and_recovery_counters_are_series_from_the_start(
    centre: Centre,
) -> None:
    """What admission, the track bounds and restart recovery did is on /metrics (at 0 from
    the start) and in /v1/health's engine section, as the engine counts it."""
    registry = metrics_registry(centre, WebSocketHub(10), FixFanout([]))
    names = {
        "rssi_vehicles_evicted_total": "vehicles_evicted",
        "rssi_tracks_forgotten_total": "tracks_forgotten",
        "rssi_predictions_dropped_total": "predictions_dropped",
        "rssi_windows_unplaced_total": "windows_unplaced",
        "rssi_recovered_samples_total": "recovered_samples",
        "rssi_windows_recovered_total": "windows_recovered",
    }
    series = scrape(generate_latest(registry))
    assert {name: series[name] for name in names} == dict.fromkeys(names, 0.0)
    assert series["rssi_vehicles"] == 0
    stats = centre.engine.stats
    for n, field in enumerate(names.values(), start=1):
        setattr(stats, field, n)
    series = scrape(generate_latest(registry))
    assert [series[name] for name in names] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    engine = (await centre.health())["engine"]
    assert (engine["vehicles_evicted"], engine["predictions_dropped"]) == (1, 3)
    assert (engine["windows_recovered"], engine["vehicles"]) == (6, 0)


async def test_the_trackers_exponent_shift_is_a_gauge_per_road(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'unused.db'}"
    database = Database(url)
    try:
        tracked = Centre(
            CentreSettings(database_url=url, tracking=True), SqlStorage(database), clock=lambda: 1.0
        )
        scenario = load_scenario("default")
        tracked.engine.set_registry(registry_from_road(RoadSimulator(scenario, 1).road))
        text = generate_latest(metrics_registry(tracked, WebSocketHub(10), FixFanout([])))
        shifts = tracked.engine.tracker_exponent_shifts()
        assert list(shifts) == [road.road_id for road in tracked.engine.registry.roads]
        assert labelled(text, "rssi_tracker_exponent_shift", "road_id") == shifts
        untracked = Centre(
            CentreSettings(database_url=url), SqlStorage(database), clock=lambda: 1.0
        )
        untracked.engine.set_registry(tracked.engine.registry)
        text = generate_latest(metrics_registry(untracked, WebSocketHub(10), FixFanout([])))
        assert labelled(text, "rssi_tracker_exponent_shift", "road_id") == {}
    finally:
        await database.dispose()


def labelled(text: bytes, name: str, label: str) -> dict[str, float]:
    return {
        sample.labels[label]: sample.value
        for family in text_string_to_metric_families(text.decode())
        for sample in family.samples
        if sample.name == name
    }
