"""Drafting windows ahead of their close (``Engine.prepare``) changes no fix.

Drafting is the scalar path's (``EngineSettings(columnar=False)``): two scalar engines take
the same stream, one only advances, the other also drafts the next window at every tick,
a few vehicles at a time. Observations arrive late within the grace period (some after
their window's draft), λ recalibrates, the registry changes, vehicles fall silent long
enough to be forgotten and come back. The fixes must be identical, and both the drafts
used and the drafts recomputed must have happened.

The columnar path closes a window on all its vehicles at once and drafts nothing: its
``prepare`` is a no-op, and a columnar engine driven exactly like the drafting one gives
exactly the scalar engines' fixes and stats (bar the drafts' count).
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from service.engine import (
    APInfo,
    CalibrationAttempt,
    Engine,
    EngineSettings,
    Method,
    PositionFix,
    Registry,
    RoadInfo,
    SubgridInfo,
)
from service.positioning import distance_to_rssi, regular_lines

A_DBM, LAM = -40.0, 2.7
LINES = regular_lines((0.0, 0.0), 0.0, 20.0, 6, 12.0)
APS = [
    APInfo(f"L-{n}", f"0a:00:00:00:01:{n:02x}", "r", *p) for n, p in enumerate(LINES.line_ab)
] + [APInfo(f"R-{n}", f"0a:00:00:00:02:{n:02x}", "r", *p) for n, p in enumerate(LINES.line_dc)]


def registry(lambda0: float = LAM) -> Registry:
    subgrids = [
        SubgridInfo(
            f"S-{n}", "r", (f"L-{n}", f"L-{n + 1}", f"R-{n + 1}", f"R-{n}"), A_DBM, lambda0, order=n
        )
        for n in range(5)
    ]
    return Registry.validated([RoadInfo("r", 0.0, 0.0, 0.0)], APS, subgrids)


def stream(seed: int, seconds: float) -> list[tuple[float, str, str, float, float]]:
    """(arrival, ap_id, mac, rssi, capture ts), in arrival order.

    Vehicles drive along the road at 0-6 m/s, heard by the APs within 8-29 m (so k varies),
    five samples per AP and second with 3 dB of noise; some fall silent for 6 s now and
    then. APs hear each other twice a second. Each sample arrives 0-0.45 s after capture.
    """
    rng = random.Random(seed)
    out = []
    vehicles = [
        (
            f"02:00:00:00:00:{v:02x}",
            rng.uniform(-5.0, 60.0),
            rng.uniform(0.0, 6.0),
            2.0 + v % 8,
            8.0 + 7.0 * (v % 4),
        )
        for v in range(12)
    ]
    ticks = int(seconds * 5)
    for tick in range(ticks):
        t = 100.0 + tick / 5.0
        for mac, s0, speed, lateral, reach in vehicles:
            if int(t) % 19 < 6 and mac.endswith(("1", "5", "9")):
                continue  # silent for a while: its tracks get forgotten
            point = ((s0 + speed * (t - 100.0)) % 110.0 - 5.0, lateral)
            for ap in APS:
                d = math.dist((ap.x, ap.y), point)
                if d < reach:
                    rssi = distance_to_rssi(max(d, 0.5), A_DBM, LAM) + rng.gauss(0.0, 3.0)
                    ts = t + rng.uniform(0.0, 0.2)
                    out.append((ts + rng.uniform(0.0, 0.45), ap.ap_id, mac, min(rssi, 0.0), ts))
        if tick % 2 == 0:
            for rx in APS:
                for tx in APS:
                    d = math.dist((rx.x, rx.y), (tx.x, tx.y))
                    if rx is not tx and d < 30.0:
                        rssi = distance_to_rssi(d, A_DBM, 2.9) + rng.gauss(0.0, 2.0)
                        out.append((t + rng.uniform(0.0, 0.3), rx.ap_id, tx.mac, rssi, t))
    out.sort()
    return out


def run(
    engine: Engine, observations: list[tuple[float, str, str, float, float]], draft: bool
) -> list[object]:
    """Everything the engine gave, in order: fixes and calibration attempts."""
    given: list[object] = []
    tick, end = 100.0, observations[-1][0] + 3.0
    pending = iter(observations)
    upcoming = next(pending, None)
    changed = False
    while tick < end:
        while upcoming is not None and upcoming[0] <= tick:
            _, ap_id, mac, rssi, ts = upcoming
            engine.observe(ap_id, mac, rssi, ts)
            upcoming = next(pending, None)
        given.extend(engine.advance(tick))
        if draft:
            engine.prepare(tick, limit=3)
        # Both between a window's draft (from .25 s past its end) and its close (.5 s).
        if round(tick * 20) % 20 == 7:
            given.extend(engine.calibrate_due(tick))
        if not changed and tick >= 130.4:
            engine.set_registry(registry(2.8))
            changed = True
        tick = round(tick + 0.05, 6)
    return given


@pytest.mark.parametrize("tracking", [False, True], ids=["plain", "tracking"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drafted_windows_give_exactly_the_fixes_of_undrafted_ones(
    seed: int, tracking: bool
) -> None:
    settings = EngineSettings(
        tracking=tracking,
        track_idle_s=4.0,
        calibration_interval_s=3.0,
        calibration_min_samples=3,
        columnar=False,
    )
    methods = [Method.PATENT, Method.PATENT_FIXED, Method.THREE_POINT]
    if tracking:
        methods.append(Method.TRACKER)
    # 45 s hold the registry change (at 30.4 s), a dozen calibration rounds and two of the
    # 6 s silences that get tracks forgotten (at 14 s and 33 s).
    observations = stream(seed, 45.0)
    plain = Engine(registry(), settings, methods)
    drafting = Engine(registry(), settings, methods)
    expected = run(plain, observations, draft=False)
    got = run(drafting, observations, draft=True)
    assert len(got) == len(expected)
    assert got == expected
    assert dataclasses.replace(drafting.stats, drafts=plain.stats.drafts) == plain.stats
    drafts = drafting.stats.drafts
    # Both ways were taken: drafts used as they were, and drafts a later sample, a new λ,
    # a registry change or a forgotten track made stale.
    assert drafts["used"] > 0.2 * drafting.stats.windows_closed, drafts
    assert drafts["stale"] > 0, drafts
    assert {f.k for f in got if isinstance(f, PositionFix)} >= {1, 2, 3, 4}
    assert any(isinstance(a, CalibrationAttempt) and a.result.accepted for a in got)
    # The columnar path, asked to draft at every tick, drafts nothing and agrees exactly.
    columnar = Engine(registry(), dataclasses.replace(settings, columnar=True), methods)
    assert run(columnar, observations, draft=True) == expected
    assert columnar.stats.drafts == {}
    assert dataclasses.replace(columnar.stats, drafts=plain.stats.drafts) == plain.stats


def lone_ap_engine(*, columnar: bool = False) -> Engine:
    return Engine(registry(), EngineSettings(track_idle_s=5.0, columnar=columnar))


def test_a_draft_read_from_a_track_then_forgotten_is_recomputed() -> None:
    """Window 4 is drafted while the vehicle's track from window 0 is alive (k = 1 would
    use its previous fix); pruning then forgets the track before window 4 closes."""
    car = "02:00:00:00:00:aa"
    results = []
    for draft in (False, True):
        engine = lone_ap_engine()
        for ap_id in ("L-0", "L-1", "R-1", "R-0"):
            engine.observe(ap_id, car, -60.0, 0.3)
        assert [f.case for f in engine.advance(1.6)] == ["k4"]
        engine.observe("L-1", car, -55.0, 4.8)
        assert engine.advance(4.9) == []
        assert engine.advance(5.3) == []
        if draft:
            assert engine.prepare(5.3) == 1
        assert engine.advance(5.45) == []  # prunes the track (last seen at 0.3)
        assert engine.track_count() == 0
        if draft:
            assert engine.prepare(5.45) == 0  # a stale draft is not made again
        (fix,) = engine.advance(5.6)
        results.append(fix)
        if draft:
            assert engine.stats.drafts == {"stale": 1}
    assert results[0] == results[1]
    assert results[0].case == "k1_no_history"


def test_the_columnar_path_drafts_nothing() -> None:
    """Where the scalar path would draft (window 2, from 3.25 s), the columnar one drafts
    nothing and gives the same fix."""
    fixes = []
    for columnar in (False, True):
        engine = lone_ap_engine(columnar=columnar)
        engine.observe("L-0", "02:00:00:00:00:cc", -60.0, 2.5)
        assert engine.advance(3.2) == []
        assert engine.prepare(3.3) == (0 if columnar else 1)
        (fix,) = engine.advance(3.6)
        fixes.append(fix)
        assert engine.stats.drafts == ({} if columnar else {"used": 1})
    assert fixes[0] == fixes[1]


def test_nothing_is_drafted_before_the_grace_half_or_while_an_earlier_window_is_open() -> None:
    engine = lone_ap_engine()
    car = "02:00:00:00:00:bb"
    assert engine.prepare(10.0) == 0  # nothing open
    engine.observe("L-0", car, -60.0, 2.5)
    engine.observe("L-0", car, -60.0, 3.5)
    # Window 3 is the next to close only once window 2 has closed.
    assert engine.advance(3.2) == []
    assert engine.prepare(3.2) == 0  # window 2's grace: 3.0-3.5, drafted from 3.25
    assert engine.prepare(3.3) == 1
    assert engine.prepare(3.4) == 0  # drafted once
    (first,) = engine.advance(3.6)
    assert engine.stats.drafts == {"used": 1}
    assert engine.prepare(4.2) == 0  # before 4.25
    assert engine.prepare(4.26) == 1
    (second,) = engine.advance(4.6)
    assert engine.stats.drafts == {"used": 2}
    assert (first.window, second.window) == (2, 3)
