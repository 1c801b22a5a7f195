"""Centre.ingest_batch: every reject cause counted, logged once a minute; good ones kept."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import random
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from ap_agent.wire import decode_raw_batch
from service.adapters.fixjson import fix_to_dict
from service.adapters.sql import Database, SqlStorage
from service.engine import (
    APInfo,
    Engine,
    EngineSettings,
    PositionFix,
    Registry,
    RoadInfo,
    SubgridInfo,
)
from service.engine.engine import SMALL_BATCH
from service.positioning import distance_to_rssi
from service.runtime import Centre, RateLimitedLog, pseudonymiser
from service.runtime.ingest import SLICE_OBSERVATIONS
from service.settings import CentreSettings

NOW = 1_800_000_000.0
CAR = "02:00:00:00:00:01"
CORNERS = {"L-0": (0.0, 0.0), "L-1": (20.0, 0.0), "R-1": (20.0, -10.0), "R-0": (0.0, -10.0)}
REGISTRY = Registry.validated(
    [RoadInfo("main", 0.0, 0.0, 0.0), RoadInfo("side", 0.0, 100.0, 0.0)],
    [
        APInfo(a, f"0a:00:00:00:00:0{n}", "main", x, y)
        for n, (a, (x, y)) in enumerate(CORNERS.items())
    ]
    + [APInfo("S-0", "0a:00:00:00:01:00", "side", 0.0, 100.0)],
    [SubgridInfo("main-0", "main", ("L-0", "L-1", "R-1", "R-0"), -40.0, 2.5)],
)


@pytest.fixture
def make_centre(tmp_path: Path) -> Iterator[type[Centre]]:
    databases: list[Database] = []

    def build(**changes: object) -> Centre:
        settings = CentreSettings(database_url=f"sqlite:///{tmp_path / 'unused.db'}", **changes)  # type: ignore[arg-type]
        database = Database(settings.database_url)
        databases.append(database)
        centre = Centre(settings, SqlStorage(database), clock=lambda: NOW)
        centre.apply_registry(REGISTRY)
        return centre

    yield build  # type: ignore[misc]
    for database in databases:
        asyncio.run(database.dispose())


def batch(
    ap_id: str = "L-0", seq: int = 0, obs: list[object] | None = None, **fields: object
) -> bytes:
    body: dict[str, object] = {
        "v": 1,
        "ap_id": ap_id,
        "boot": 5,
        "seq": seq,
        "sent_at": NOW,
        "obs": obs or [],
    }
    body.update(fields)
    return json.dumps(body).encode()


def obs(rssi: float = -60.0, ts: float = NOW, mac: str = CAR) -> dict[str, object]:
    return {"mac": mac, "rssi": rssi, "ts": ts}


def test_good_batch_feeds_the_engine(make_centre: type[Centre]) -> None:
    centre = make_centre()
    report = centre.ingest_batch(batch(obs=[obs(), obs(-61.0, NOW + 0.1)]))
    assert (report.accepted, report.observations, report.rejected) == (2, 2, {})
    assert not report.client_error
    assert centre.engine.open_windows == 1
    assert centre.ingest_stats.observations == 2


@pytest.mark.parametrize(
    ("payload", "cause"),
    [
        (b"\xff\xfe not json", "bad_json"),
        (b"[1, 2]", "bad_schema"),
        (batch(v=2), "bad_version"),
        (batch(seq="3"), "bad_schema"),
        (batch(boot=-1), "bad_schema"),
        (batch(ap_id="NOPE"), "unknown_ap"),
        (b"[" * 100_000 + b"]" * 100_000, "bad_json"),
    ],
)
def test_whole_batch_rejects(make_centre: type[Centre], payload: bytes, cause: str) -> None:
    centre = make_centre()
    report = centre.ingest_batch(payload)
    assert report.batch_cause == cause
    assert report.client_error
    assert report.detail
    assert centre.ingest_stats.rejected == {cause: 1}
    assert centre.ingest_stats.batches == 0


def test_observation_rejects_keep_the_good_ones(make_centre: type[Centre]) -> None:
    centre = make_centre(max_clock_skew_s=5.0)
    report = centre.ingest_batch(
        batch(
            obs=[
                obs(),
                obs(rssi=1.0),
                obs(rssi=-121.0),
                {"mac": CAR, "rssi": -50.0},
                {"mac": "zz", "rssi": -50.0, "ts": NOW},
                obs(ts=NOW + 6.0),
                obs(ts=NOW - 6.0),
                obs(ts=NOW + 4.9),
            ]
        )
    )
    assert report.accepted == 2
    assert report.rejected == {"bad_rssi": 2, "bad_observation": 1, "bad_mac": 1, "clock_skew": 2}
    assert not report.client_error
    assert len(report.errors) == 6
    assert any("+6.0 s" in e for e in report.errors)


def test_resent_samples_older_than_the_skew_are_taken_within_the_look_back(
    make_centre: type[Centre],
) -> None:
    """After its first close the engine recovers windows from before it started: their
    samples, resent by the agents after a restart, pass the clock-skew rule within
    recovery_lookback_s, and come back as recovered fixes. Older ones are still skew."""
    centre = make_centre(max_clock_skew_s=5.0, recovery_lookback_s=120.0)
    assert centre.ingest_batch(batch(obs=[obs(ts=NOW + 0.2)]), NOW).accepted == 1
    centre.advance(NOW + 3.0)  # the first live window closes
    resent = [obs(ts=NOW - 60.2), obs(ts=NOW - 60.4), obs(ts=NOW - 300.0), obs(ts=NOW + 9.0)]
    report = centre.ingest_batch(batch(seq=1, obs=resent), NOW + 3.0)
    assert report.accepted == 2
    assert report.rejected == {"clock_skew": 2}  # beyond the look-back, and in the future
    fixes = centre.advance(NOW + 6.0)  # settled: no sample for the window in 2 s
    recovered = [f for f in fixes if f.recovered]
    assert [(f.mac, f.window) for f in recovered] == [(CAR, math.floor(NOW - 60.2))]


def test_windows_closed_empty_before_the_first_live_one_are_recovered(
    make_centre: type[Centre],
) -> None:
    """A restarted centre closes empty windows from its first tick; its agents' resent
    batches come once zenoh has asked them for their history, windows later. Those
    windows are the engine's past, not late."""
    centre = make_centre(max_clock_skew_s=5.0)
    assert centre.advance(NOW) == []
    assert centre.advance(NOW + 5.0) == []
    report = centre.ingest_batch(batch(obs=[obs(ts=NOW + 1.2), obs(ts=NOW + 1.4)]), NOW + 5.0)
    assert (report.accepted, report.rejected) == (2, {})
    fixes = centre.advance(NOW + 8.0)
    assert [(f.window, f.recovered) for f in fixes] == [(math.floor(NOW + 1.2), True)]


def test_what_only_the_stdlib_reads_still_keeps_the_good_observations(
    make_centre: type[Centre],
) -> None:
    # Python's encoder writes NaN and Infinity; the fast strict parser refuses them, the
    # fallback reads them, and the checks refuse only those observations. A BOM is read too.
    centre = make_centre()
    payload = batch(obs=[obs(), obs(rssi=math.nan), obs(ts=math.inf), obs(-61.0)])
    assert b"NaN" in payload
    assert b"Infinity" in payload
    report = centre.ingest_batch(payload)
    assert (report.accepted, report.rejected) == (2, {"bad_rssi": 1, "bad_ts": 1})
    report = centre.ingest_batch(b"\xef\xbb\xbf" + batch(seq=1, obs=[obs()]))
    assert (report.accepted, report.rejected) == (1, {})


def test_all_observations_bad_is_a_client_error(make_centre: type[Centre]) -> None:
    centre = make_centre()
    report = centre.ingest_batch(batch(obs=[obs(rssi=3.0)]))
    assert report.client_error
    late = make_centre()
    # Closed well after the engine's first live window: a window from before it, or of
    # the few after it while resent history may still come in, would be recovered.
    assert late.ingest_batch(batch(obs=[obs(ts=NOW - 0.5)]), now=NOW).accepted == 1
    late.engine.advance(NOW + 1.0)
    late.engine.advance(NOW + 10.0)
    report = late.ingest_batch(batch(seq=1, obs=[obs(ts=NOW + 7.0)]), now=NOW + 10.0)
    assert report.rejected == {"late": 1}
    assert not report.client_error  # a late sample is not the sender's fault


def test_duplicates_and_recovered_gaps(make_centre: type[Centre]) -> None:
    centre = make_centre()
    assert centre.ingest_batch(batch(seq=0, obs=[obs()])).accepted == 1
    again = centre.ingest_batch(batch(seq=0, obs=[obs()]))
    assert again.duplicate
    assert not again.client_error
    assert again.accepted == 0
    assert centre.ingest_batch(batch(seq=3, obs=[obs()])).accepted == 1
    assert centre.ingest_batch(batch(seq=2, obs=[obs()])).accepted == 1
    # 1 is still missing, not lost: it may yet come (service/engine/sequence.py).
    sequences = centre.sequences
    assert (sequences.gaps, sequences.recovered, sequences.outstanding) == (0, 1, 1)
    assert centre.ingest_stats.rejected == {"duplicate": 1}


def test_a_batch_whose_ap_is_not_its_keys_is_dropped_and_counted(
    make_centre: type[Centre], caplog: pytest.LogCaptureFixture
) -> None:
    """The zenoh bus passes the AP id of the key a batch came on: a batch claiming another
    AP is a key_mismatch (so access control per key binds an agent to its AP)."""
    centre = make_centre()
    caplog.set_level(logging.WARNING, "service.runtime")
    forged = centre.ingest_batch(batch(ap_id="R-0", obs=[obs()]), key_ap_id="L-0")
    assert forged.batch_cause == "key_mismatch"
    assert forged.detail == "ap_id 'R-0' on the observation key of 'L-0'"
    deeper = centre.ingest_batch(batch(ap_id="L-0", obs=[obs()]), key_ap_id="L-0/x")
    assert deeper.batch_cause == "key_mismatch"
    assert centre.ingest_batch(batch(ap_id="L-0", obs=[obs()]), key_ap_id="L-0").accepted == 1
    assert centre.ingest_stats.rejected == {"key_mismatch": 2}
    assert centre.engine.open_windows == 1
    assert "rejected a batch from R-0 (key_mismatch)" in caplog.text


def test_a_bound_senders_batch_of_another_ap_is_refused(make_centre: type[Centre]) -> None:
    centre = make_centre()
    refused = centre.ingest_batch(batch(ap_id="R-0", obs=[obs()]), allowed_ap_ids={"L-0"})
    assert refused.forbidden
    assert refused.batch_cause == "ap_not_allowed"
    assert refused.detail == "ap_id 'R-0': this token may post batches of L-0 only"
    taken = centre.ingest_batch(batch(ap_id="L-0", obs=[obs()]), allowed_ap_ids={"L-0"})
    assert (taken.accepted, taken.forbidden) == (1, False)
    assert centre.ingest_stats.rejected == {"ap_not_allowed": 1}


def test_forged_numbering_is_dropped_while_the_agent_publishes(make_centre: type[Centre]) -> None:
    """The attack on the AP's real boot: seq 10**15 (or a boot of its own) between its real
    batches is dropped, and the real ones go on being taken."""
    centre = make_centre()
    for seq in range(5):
        assert centre.ingest_batch(batch(seq=seq, obs=[obs()]), now=NOW + seq * 0.1).accepted
    jump = centre.ingest_batch(batch(seq=10**15, obs=[obs()]), now=NOW + 0.45)
    assert jump.batch_cause == "seq_jump"
    conflict = centre.ingest_batch(batch(boot=6, seq=10**15, obs=[obs()]), now=NOW + 0.46)
    assert conflict.batch_cause == "boot_conflict"
    for seq in range(5, 10):
        assert centre.ingest_batch(batch(seq=seq, obs=[obs()]), now=NOW + seq * 0.1).accepted
    assert centre.ingest_stats.rejected == {"seq_jump": 1, "boot_conflict": 1}
    assert (centre.sequences.gaps, centre.sequences.duplicates) == (0, 0)


def test_health_names_an_ap_whose_batches_arrive_but_none_is_taken(
    make_centre: type[Centre],
) -> None:
    """Every batch of L-0 a duplicate (as after the forged-seq attack on the old tracker):
    after ap_down_after_s of that, health is degraded and says which AP and why; one
    accepted observation clears it. R-0, quiet, is not named."""
    centre = make_centre(ap_down_after_s=3.0)
    centre.ingest_batch(batch(seq=0, obs=[obs()]))
    centre.ingest_batch(batch(ap_id="R-0", seq=0, obs=[obs()]))
    for n in range(6):
        assert centre.ingest_batch(batch(seq=0, obs=[obs()]), now=NOW + n).duplicate
    centre.ingest_batch(batch(ap_id="L-1", seq=0), key_ap_id="L-1")  # no observation: neutral

    async def health(at: float) -> dict[str, object]:
        centre.clock = lambda: at
        centre.last_advance = at  # windows close on time
        return await centre.health()

    degraded = asyncio.run(health(NOW + 5.0))
    assert degraded["status"] == "degraded"
    assert degraded["reasons"] == [
        "AP L-0: 6 batches in 5 s, no observation accepted (duplicate 6)"
    ]
    # Batches that stopped arriving say nothing any more (the agent is gone, not silenced).
    assert asyncio.run(health(NOW + 9.0))["status"] == "ok"
    for n in range(6, 10):
        centre.ingest_batch(batch(ap_id="R-0", seq=0, obs=[obs(ts=NOW + n)]), now=NOW + n)
    assert asyncio.run(health(NOW + 10.0))["reasons"] == [
        "AP R-0: 4 batches in 4 s, no observation accepted (duplicate 4)"
    ]
    centre.ingest_batch(batch(ap_id="R-0", seq=1, obs=[obs(ts=NOW + 10.0)]), now=NOW + 10.0)
    assert asyncio.run(health(NOW + 10.5))["status"] == "ok"


def test_not_owned_roads(make_centre: type[Centre]) -> None:
    centre = make_centre(owned_roads="main")
    assert centre.ingest_batch(batch(ap_id="S-0")).batch_cause == "not_owned"
    assert centre.ingest_batch(batch(ap_id="L-0")).batch_cause is None
    assert [r.road_id for r in centre.engine.registry.roads] == ["main"]
    assert centre.lambda_of("main-0") == 2.5
    # The side road's AP heard by an owned AP is an AP probing, not a vehicle to position.
    report = centre.ingest_batch(batch(ap_id="L-0", seq=1, obs=[obs(mac="0a:00:00:00:01:00")]))
    assert report.rejected == {"other_road_ap": 1}
    centre.advance(NOW + 10.0)
    assert centre.latest == {}


def test_rejects_are_logged_once_a_minute_per_cause(
    make_centre: type[Centre], caplog: pytest.LogCaptureFixture
) -> None:
    centre = make_centre()
    caplog.set_level(logging.WARNING, "service.runtime")
    for n in range(5):
        centre.ingest_batch(b"nope", now=NOW + n)
        centre.ingest_batch(batch(ap_id="X", seq=n), now=NOW + n)
    assert [r.getMessage().split(" (")[1].split(")")[0] for r in caplog.records] == [
        "bad_json",
        "unknown_ap",
    ]
    caplog.clear()
    centre.ingest_batch(b"nope", now=NOW + 61.0)
    (record,) = caplog.records
    assert "4 more since the last report" in record.getMessage()
    assert centre.ingest_stats.rejected == {"bad_json": 6, "unknown_ap": 5}


def test_rate_limited_log_counts_what_it_suppressed(caplog: pytest.LogCaptureFixture) -> None:
    log = RateLimitedLog(logging.getLogger("test.rate"), interval_s=10.0)
    caplog.set_level(logging.WARNING, "test.rate")
    assert log.warning("k", 0.0, "x %d", 1)
    assert not log.warning("k", 5.0, "x %d", 2)
    assert log.warning("other", 5.0, "y")
    assert log.warning("k", 10.0, "x %d", 3)
    assert [r.getMessage() for r in caplog.records] == [
        "x 1",
        "y",
        "x 3 (1 more since the last report)",
    ]


def test_pseudonyms_replace_vehicle_macs(make_centre: type[Centre]) -> None:
    centre = make_centre(pseudonym_secret="s3cret")
    for ap_id, corner in CORNERS.items():
        rssi = distance_to_rssi(math.dist(corner, (5.0, -5.0)), -40.0, 2.5)
        centre.ingest_batch(batch(ap_id=ap_id, obs=[obs(rssi=rssi)]))
    (fix,) = centre.advance(NOW + 2.0)
    pseudonym = pseudonymiser(b"s3cret")(CAR)
    assert fix.mac == pseudonym != CAR
    assert fix.case == "k4"
    octets = [int(o, 16) for o in pseudonym.split(":")]
    assert len(octets) == 6
    assert octets[0] & 0x03 == 0x02
    assert pseudonymiser(b"other")(CAR) != pseudonym
    assert centre.latest == {pseudonym: fix}


def test_listeners_get_every_fix_and_a_failing_one_is_contained(make_centre: type[Centre]) -> None:
    centre = make_centre()
    got: list[str] = []

    def broken(_fixes: object) -> None:
        raise RuntimeError("boom")

    centre.add_fix_listener(broken)
    remove = centre.add_fix_listener(lambda fixes: got.extend(f.mac for f in fixes))
    centre.ingest_batch(batch(obs=[obs()]))
    centre.advance(NOW + 2.0)
    assert got == [CAR]
    remove()
    centre.ingest_batch(batch(seq=1, obs=[obs(ts=NOW + 3.0)]), now=NOW + 3.0)
    centre.advance(NOW + 5.0)
    assert got == [CAR]


def test_tracking_puts_the_trackers_estimate_on_every_fix(make_centre: type[Centre]) -> None:
    centre = make_centre(tracking=True)
    for ap_id, corner in CORNERS.items():
        rssi = distance_to_rssi(math.dist(corner, (5.0, -5.0)), -40.0, 2.5)
        centre.ingest_batch(batch(ap_id=ap_id, obs=[obs(rssi=rssi)]))
    (fix,) = centre.advance(NOW + 2.0)
    assert fix.case == "k4"
    assert fix.filtered is not None
    assert fix_to_dict(fix)["filtered"]["predicted"] is False
    assert centre.engine.track_count("tracker") == 1


def test_a_silent_window_keeps_the_last_fix_and_updates_its_prediction(
    make_centre: type[Centre],
) -> None:
    """With tracking, a window nobody heard gives a 'predicted' fix (x, y null): it goes to
    the listeners, but /v1/vehicles keeps the last real fix, with the newer prediction."""
    centre = make_centre(tracking=True)
    for ap_id, corner in CORNERS.items():
        rssi = distance_to_rssi(math.dist(corner, (5.0, -5.0)), -40.0, 2.5)
        centre.ingest_batch(batch(ap_id=ap_id, obs=[obs(rssi=rssi)]))
    (heard,) = centre.advance(NOW + 2.0)
    silent = centre.advance(NOW + 4.0)
    assert [f.case for f in silent] == ["predicted", "predicted"]
    assert all(f.x is None and f.filtered is not None and f.filtered.predicted for f in silent)
    latest = centre.latest[CAR]
    assert (latest.case, latest.ts, latest.x) == ("k4", heard.ts, heard.x)
    assert latest.filtered == silent[-1].filtered


def _stream(seed: int) -> list[tuple[float, bytes]]:
    """Arrival time and payload of batches of the four corner APs over some 20 s: many
    observations each (the engine's array path), with malformed ones, capture times beyond
    the skew, late and resent ones, one MAC many times, AP MACs (this road's and the side
    road's), repeated batches and an unknown AP."""
    rng = random.Random(seed)
    cars = [f"02:00:00:00:01:{v:02x}" for v in range(40)]
    ap_macs = [f"0a:00:00:00:00:0{n}" for n in range(4)] + ["0a:00:00:00:01:00"]
    seqs = dict.fromkeys(CORNERS, 0)
    sent: list[tuple[str, int, list[object]]] = []
    out: list[tuple[float, bytes]] = []
    t = NOW
    while t < NOW + 20.0:
        t += rng.uniform(0.01, 0.12)
        roll = rng.random()
        if roll < 0.04 and sent:  # the same batch again: a duplicate
            ap_id, seq, items = rng.choice(sent)
            out.append((t, batch(ap_id=ap_id, seq=seq, obs=items)))
            continue
        if roll < 0.05:
            out.append((t, batch(ap_id="NOPE", obs=[obs(ts=t)])))
            continue
        ap_id = rng.choice(list(CORNERS))
        lag = rng.choice([0.05, 0.2, 1.8, 3.5]) if rng.random() < 0.25 else 0.1
        crowd = rng.sample(cars, rng.randint(1, 25))
        items: list[object] = []
        for _ in range(rng.choice([1, 3, 12, 30, 60, 120])):
            at = t - lag - rng.uniform(0.0, 0.1)
            mac = rng.choice(ap_macs) if rng.random() < 0.05 else rng.choice(crowd)
            rssi = float(rng.randint(-95, -40))
            bad = rng.random()
            if bad < 0.01:
                items.append({"mac": mac, "rssi": rssi})
            elif bad < 0.02:
                items.append(obs(rssi=rng.choice([3.0, -130.0]), ts=at, mac=mac))
            elif bad < 0.03:
                items.append(obs(rssi=rssi, ts=at, mac="zz"))
            elif bad < 0.05:
                items.append(obs(rssi=rssi, ts=at + rng.choice([-40.0, 15.0, 500.0]), mac=mac))
            else:
                items.append(obs(rssi=rssi, ts=at, mac=mac))
        if rng.random() < 0.15:  # one car heard many times: the per-AP sample bound
            car = rng.choice(crowd)
            items.extend(obs(rssi=-60.0, ts=t - 0.1, mac=car) for _ in range(rng.randint(5, 30)))
        rng.shuffle(items)
        sent.append((ap_id, seqs[ap_id], items))
        out.append((t, batch(ap_id=ap_id, seq=seqs[ap_id], obs=items)))
        seqs[ap_id] += 1
    return out


def _one_at_a_time(
    engine: Engine, payload: bytes, now: float, skew_s: float
) -> tuple[int, Counter[str], list[str]]:
    """What the ingest did before it took a batch at once, on a batch of an owned AP
    that its sequence check took: each observation checked against the clock, then
    ``Engine.observe``. Accepted, rejects by cause, errors."""
    raw = decode_raw_batch(payload)
    rejected, errors = Counter(raw.rejected), raw.errors[:20]
    accepted = 0
    lo, hi = now - skew_s, now + skew_s
    for mac, rssi, ts in raw.obs:
        if not lo <= ts <= hi and not (ts < lo and engine.recoverable(ts)):
            rejected["clock_skew"] += 1
            if len(errors) < 20:
                errors.append(
                    f"ts {ts!r} is {ts - now:+.1f} s from the centre's clock (limit ±{skew_s:g} s)"
                )
            continue
        cause = engine.observe(raw.ap_id, mac, rssi, ts)
        if cause is None:
            accepted += 1
        else:
            rejected[cause] += 1
    return accepted, rejected, errors


@pytest.mark.parametrize("small_batch", [0, SMALL_BATCH])
@pytest.mark.parametrize("columnar", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_batch_is_taken_as_its_observations_one_at_a_time(
    make_centre: type[Centre],
    monkeypatch: pytest.MonkeyPatch,
    seed: int,
    columnar: bool,
    small_batch: int,
) -> None:
    """The ingest hands the engine a batch at once (``Engine.observe_batch``): every
    report (accepted, rejects by cause, errors), the engine's counters, state and fixes
    are those of the ingest before it, which checked each observation against the clock
    and gave it to ``Engine.observe`` (on a second centre's engine, fed the same); on the
    columnar and the scalar engine, with the array path for every batch size
    (``small_batch`` 0) or only for large ones."""
    engine_settings = CentreSettings.engine_settings

    def tight(self: CentreSettings) -> EngineSettings:
        return dataclasses.replace(engine_settings(self), columnar=columnar, max_samples_per_ap=6)

    monkeypatch.setattr(CentreSettings, "engine_settings", tight)
    monkeypatch.setattr("service.engine.engine.SMALL_BATCH", small_batch)
    settings = {
        "owned_roads": "main",
        "max_vehicles": 30,
        "max_open_windows": 60,
        "new_vehicles_per_ap_s": 3.0,
        "new_vehicles_burst": 6.0,
    }
    batched, reference = make_centre(**settings), make_centre(**settings)
    skew_s = batched.settings.max_clock_skew_s
    wire_causes = {"bad_observation", "bad_mac", "bad_rssi", "bad_ts"}
    reports: list[tuple[int, dict[str, int], list[str]]] = []
    fixes: list[PositionFix] = []
    reference_fixes: list[PositionFix] = []
    advance_at = NOW
    for now, payload in _stream(seed):
        if now >= advance_at:
            fixes.extend(batched.advance(now))
            reference_fixes.extend(reference.advance(now))
            advance_at = now + 0.05
        report = batched.ingest_batch(payload, now)
        reports.append((report.accepted, dict(report.rejected), report.errors))
        if report.batch_cause is None:
            taken = _one_at_a_time(reference.engine, payload, now, skew_s)
            assert (report.accepted, report.rejected, report.errors) == taken
            later = sum(n for c, n in report.rejected.items() if c not in wire_causes)
            assert report.accepted + later == report.observations
    fixes.extend(batched.advance(now + 10.0))
    reference_fixes.extend(reference.advance(now + 10.0))
    assert fixes == reference_fixes
    assert len(fixes) > 50
    assert batched.engine.stats == reference.engine.stats
    assert batched.engine.stats.calibration_samples > 0
    assert batched.engine.vehicles == reference.engine.vehicles
    assert batched.ingest_stats.observations == sum(r[0] for r in reports)
    causes = sum((Counter(r[1]) for r in reports), Counter())
    assert batched.ingest_stats.rejected == causes
    assert causes.keys() >= {
        *wire_causes - {"bad_ts"},
        "clock_skew",
        "late",
        "overflow",
        "other_road_ap",
        "duplicate",
        "unknown_ap",
    }, causes


async def test_a_large_batch_goes_in_a_slice_at_a_time_and_the_loop_runs_between(
    make_centre: type[Centre],
) -> None:
    """``ingest_batch_sliced`` (what HTTP and zenoh call) gives the report, counters and
    fixes of ``ingest_batch``, and lets the event loop run between slices of
    ``SLICE_OBSERVATIONS``: a window due to close need not wait for a flood's whole batch."""
    caps = {"max_vehicles": 20_000, "new_vehicles_per_ap_s": 1e6, "new_vehicles_burst": 1e6}
    sliced, whole = make_centre(**caps), make_centre(**caps)
    count = 2 * SLICE_OBSERVATIONS + 17
    cars = [f"02:00:00:{n >> 16:02x}:{(n >> 8) & 255:02x}:{n & 255:02x}" for n in range(count)]
    items: list[object] = [obs(rssi=-50.0 - n % 40, mac=car) for n, car in enumerate(cars)]
    items[5] = {"mac": cars[5], "rssi": -60.0}  # a bad one: counted, the others kept
    payload = batch(obs=items)

    kept_at_each_turn: list[int] = []

    async def watch() -> None:
        while True:
            kept_at_each_turn.append(sliced.engine.vehicles)
            await asyncio.sleep(0)

    watcher = asyncio.create_task(watch())
    await asyncio.sleep(0)  # the watcher's first look: nothing yet
    report = await sliced.ingest_batch_sliced(payload, NOW)
    watcher.cancel()
    expected = whole.ingest_batch(payload, NOW)

    assert (report.accepted, report.rejected, report.errors) == (
        expected.accepted,
        expected.rejected,
        expected.errors,
    )
    assert report.accepted == count - 1
    assert sliced.ingest_stats == whole.ingest_stats
    # The loop ran before the batch, and after each slice but the last (of the valid
    # observations: the bad one never reached the engine).
    assert sorted(set(kept_at_each_turn)) == [0, SLICE_OBSERVATIONS, 2 * SLICE_OBSERVATIONS]
    assert sliced.engine.vehicles == whole.engine.vehicles == count - 1
    assert sliced.advance(NOW + 10.0) == whole.advance(NOW + 10.0)


async def test_a_queued_batch_expires_once_every_window_it_could_feed_has_closed(
    make_centre: type[Centre],
) -> None:
    """``batch_expired``, which the zenoh drain asks of every batch waiting: a batch has
    expired when it has waited longer than a window and its grace and its samples
    (captured no later than its arrival plus its AP's clock lead, plus the margin) are
    all for windows already closed, once recovery can take nothing more; until its AP
    has had a batch ingested, or while recovery is open, never."""
    centre = make_centre(window_s=1.0, grace_s=0.5, recovery_lookback_s=10.0)
    assert not centre.batch_expired("L-0", NOW - 100.0, NOW)  # no lead known for L-0 yet
    # L-0's clock runs 0.3 s ahead: its newest sample, 0.3 s after the batch arrived.
    report = await centre.ingest_batch_sliced(
        batch(obs=[obs(ts=NOW + 0.1), obs(ts=NOW + 0.3)]), NOW, arrived_at=NOW
    )
    assert report.accepted == 2
    centre.advance(NOW + 2.0)  # the first live window, NOW's, closes
    # Recovery is open (the look-back still covers windows before the first live one).
    assert centre.engine.closed_until() is None
    assert not centre.batch_expired("L-0", NOW - 50.0, NOW + 2.0)
    now = NOW + 20.0
    centre.advance(now)  # windows through NOW + 18 closed; recovery has closed
    until = centre.engine.closed_until()
    assert until == NOW + 19.0
    # Arrived at A, its samples were captured by A + 0.3 (+ 0.5 margin): expired when
    # that is before the end of the last closed window.
    assert centre.batch_expired("L-0", until - 0.81, now)
    assert not centre.batch_expired("L-0", until - 0.79, now)
    assert not centre.batch_expired("L-1", until - 5.0, now)  # L-1 has sent nothing
    # What the check says matches what ingesting the batch would do.
    late = [obs(ts=until - 0.81 + 0.3)]
    report = centre.ingest_batch(batch(seq=1, obs=late), now)
    assert report.rejected == {"late": 1}


async def test_one_late_batch_neither_silences_its_ap_nor_lowers_its_lead(
    make_centre: type[Centre],
) -> None:
    """A batch that arrives with old samples (a resend, a stall) says nothing about the
    AP's clock: its lead stays the largest of the last 30 s, and a batch that has not
    waited (the centre keeps up) is never expired, whatever the lead."""
    centre = make_centre(window_s=1.0, grace_s=0.5, recovery_lookback_s=0.0)
    fresh = await centre.ingest_batch_sliced(batch(obs=[obs(ts=NOW - 0.05)]), NOW, arrived_at=NOW)
    assert fresh.accepted == 1
    centre.advance(NOW + 30.0)
    # 8 s late: its samples' windows have closed.
    stale = batch(seq=1, obs=[obs(ts=NOW + 21.9)])
    report = await centre.ingest_batch_sliced(stale, NOW + 30.0, arrived_at=NOW + 30.0)
    assert report.rejected == {"late": 1}
    # Windows through NOW + 28 have closed. A batch that arrived just now goes in; one
    # that waited is judged on the fresh batch's lead (-0.05 s), not the stale one's
    # (-8.1 s, with which any batch would have expired).
    assert centre.engine.closed_until() == NOW + 29.0
    assert not centre.batch_expired("L-0", NOW + 30.0, NOW + 30.0)
    assert not centre.batch_expired("L-0", NOW + 28.56, NOW + 30.1)  # by 29.01
    assert centre.batch_expired("L-0", NOW + 28.5, NOW + 30.1)  # captured by 28.95
    # After 30 s without a larger one, the AP's lead is its latest: -8 s.
    centre.advance(NOW + 62.0)
    report = await centre.ingest_batch_sliced(
        batch(seq=2, obs=[obs(ts=NOW + 54.0)]), NOW + 62.0, arrived_at=NOW + 62.0
    )
    assert report.rejected == {"late": 1}
    assert centre.engine.closed_until() == NOW + 61.0
    assert centre.batch_expired("L-0", NOW + 60.55, NOW + 62.1)  # by 53.05
