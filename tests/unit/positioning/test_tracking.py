"""The particle tracker on a synthetic road, with exact or noisy readings made here."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.positioning.tracking import (
    DetectionModel,
    ParticleTracker,
    RoadModel,
    TrackerConfig,
    TrackEstimate,
    WindowReading,
    _weighted_median,
    reading_log_likelihood,
)

A_DBM = -40.0
LAM = 2.7
#   APs every 20 m on two lines 12 m apart, s = 0..200 m; the road frame is the site frame.
AP_S = np.concatenate([np.arange(11) * 20.0, np.arange(11) * 20.0])
AP_T = np.concatenate([np.zeros(11), np.full(11, 12.0)])


def road(heading: float = 0.0) -> RoadModel:
    n = len(AP_S)
    return RoadModel(
        origin=(100.0, -50.0),
        u=(math.cos(heading), math.sin(heading)),
        ap_s=AP_S,
        ap_t=AP_T,
        a_dbm=np.full(n, A_DBM),
        lam=np.full(n, LAM),
        sigma_db=np.full(n, 3.0),
        s_min=-30.0,
        s_max=230.0,
        t_min=0.0,
        t_max=12.0,
    )


def reading(
    s: float,
    t: float,
    ts: float,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    reach: float = 40.0,
    hint: tuple[float, float] | None = None,
) -> WindowReading:
    """Every AP within ``reach`` hears the vehicle twice; exact model RSSI plus noise."""
    d = np.hypot(AP_S - s, AP_T - t)
    heard = np.flatnonzero(d < reach)
    rssi = A_DBM - 10 * LAM * np.log10(np.maximum(d[heard], 0.5))
    if noise:
        assert rng is not None
        rssi = rssi + rng.normal(0.0, noise / math.sqrt(2), len(heard))
    return WindowReading(ts, heard.tolist(), rssi.tolist(), [2] * len(heard), hint)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="particles must be at least 8"):
        TrackerConfig(particles=4)
    with pytest.raises(ValueError, match="speed_max_mps must be a positive number"):
        TrackerConfig(speed_max_mps=0.0)
    with pytest.raises(ValueError, match="resample_fraction must be in"):
        TrackerConfig(resample_fraction=0.0)
    with pytest.raises(ValueError, match="max_heard and reseed_probe must be at least 1"):
        TrackerConfig(max_heard=0)
    with pytest.raises(ValueError, match="stop_mean_s must be a positive number"):
        TrackerConfig(stop_mean_s=math.inf)
    with pytest.raises(ValueError, match=r"outlier_probability must be in \[0, 1\]"):
        TrackerConfig(outlier_probability=1.5)
    with pytest.raises(ValueError, match=r"reseed_probability must be in \(0, 1\)"):
        TrackerConfig(reseed_probability=0.0)
    with pytest.raises(ValueError, match="exponent_memory_s must be a positive number"):
        TrackerConfig(exponent_memory_s=0.0)


def test_road_frame_round_trip() -> None:
    model = road(heading=0.7)
    x, y = model.to_site(12.0, 5.0)
    assert model.to_road(x, y) == pytest.approx((12.0, 5.0))
    assert model.v == pytest.approx((-math.sin(0.7), math.cos(0.7)))


def test_detection_model_learns_from_counts_and_never_rises_with_distance() -> None:
    """98 heard at 10 m, 98 missed at 150 m, on a prior of 0.5 (2 pseudo-counts a bin).
    The fit is non-increasing: the near bins pool with the 10 m bin, (5·1 + 99)/(5·2 + 100),
    and everything from 150 m on pools with the 24 empty bins beyond, (1 + 24)/(100 + 48)."""
    model = DetectionModel()
    assert model.probability(np.array([10.0]))[0] == pytest.approx(0.5)
    model.observe(np.full(98, 10.0), np.array([True] * 98))
    model.observe(np.full(98, 150.0), np.array([False] * 98))
    p = model.probability(np.array([1.0, 10.0, 80.0, 150.0, 1e6]))
    assert p[0] == p[1] == pytest.approx(104 / 110)
    assert p[2] == pytest.approx(0.5)
    assert p[3] == p[4] == pytest.approx(25 / 148)
    model.observe(np.full(10_000, 150.0), np.array([False] * 10_000))
    assert model.probability(np.array([150.0]))[0] == pytest.approx(0.05)  # the floor


def test_noiseless_readings_converge_to_the_truth() -> None:
    """Exact RSSI from a vehicle at 4 m/s in lane t = 6 m: over windows 30 to 39, within
    0.5 m on average, speed within 0.5 m/s, and a small but positive covariance."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=1))
    errors, speeds = [], []
    for n in range(40):
        estimate = tracker.step({"car": reading(20.0 + 4.0 * n, 6.0, float(n))})["car"]
        if n >= 30:
            truth = road().to_site(20.0 + 4.0 * n, 6.0)
            errors.append(math.dist((estimate.x, estimate.y), truth))
            speeds.append(estimate.speed)
    assert float(np.mean(errors)) < 0.5
    assert (estimate.s, estimate.t) == pytest.approx((176.0, 6.0), abs=1.0)
    assert float(np.mean(speeds)) == pytest.approx(4.0, abs=0.5)
    assert 0.0 < estimate.std_m < 1.5
    assert not estimate.predicted
    assert estimate.heading == 0.0


def test_a_stopped_vehicle_is_reported_stopped() -> None:
    """A vehicle standing at s = 90 m for 40 windows of 3 dB readings: over the last ten,
    the reported speed (the particles' weighted median) is 0 or below walking pace in
    most of them (noise moves the cloud now and then)."""
    rng = np.random.default_rng(3)
    tracker = ParticleTracker(road(), TrackerConfig(seed=2))
    estimates = [
        tracker.step({"car": reading(90.0, 4.0, float(n), 3.0, rng)})["car"] for n in range(40)
    ]
    speeds = [e.speed for e in estimates[-10:]]
    assert sum(speed < 0.5 for speed in speeds) >= 7
    assert float(np.median(speeds)) < 0.1
    assert estimates[-1].s == pytest.approx(90.0, abs=1.5)
    assert estimates[-1].t == pytest.approx(4.0, abs=3.0)  # across the road the APs tell less


def test_silent_windows_predict_forward_with_growing_uncertainty() -> None:
    tracker = ParticleTracker(road(), TrackerConfig(seed=4))
    for n in range(20):
        heard = tracker.step({"car": reading(20.0 + 5.0 * n, 6.0, float(n))})["car"]
    silent = [tracker.step({"car": WindowReading(20.0 + n, [], [], [])})["car"] for n in range(5)]
    assert all(e.predicted for e in silent)
    assert silent[-1].s > heard.s + 15.0  # it kept moving at about 5 m/s
    assert silent[-1].std_m > silent[0].std_m > heard.std_m


def test_same_seed_same_estimates_and_capacity_grows() -> None:
    """100 vehicles (more than the first 64 rows) in one batch, twice, identically."""
    rng = np.random.default_rng(5)
    windows = [
        {f"v{i}": reading(2.0 * i, 3.0, float(n), 3.0, rng) for i in range(100)} for n in range(3)
    ]
    runs = []
    for _ in range(2):
        tracker = ParticleTracker(road(), TrackerConfig(seed=9))
        runs.append([tracker.step(w) for w in windows])
        assert len(tracker) == 100
    assert runs[0] == runs[1]
    assert "v7" in tracker
    tracker.forget("v7")
    tracker.forget("never-seen")
    assert "v7" not in tracker
    assert len(tracker) == 99
    # The freed row is reused by the next new vehicle.
    tracker.step({"new": reading(50.0, 6.0, 10.0)})
    assert len(tracker) == 100


def test_start_without_hint_near_the_strongest_ap_or_anywhere() -> None:
    tracker = ParticleTracker(road(), TrackerConfig(seed=6, max_silent=0))
    # Heard only by the AP at s = 140, t = 0: the new track starts around it.
    one = tracker.step({"a": WindowReading(0.0, [7], [-50.0], [1])})["a"]
    assert abs(one.s - 140.0) < 15.0
    # Nothing heard and no hint: the middle of the corridor, very uncertain.
    lost = tracker.step({"b": WindowReading(0.0, [], [], [])})["b"]
    assert lost.predicted
    assert abs(lost.s - 100.0) < 10.0
    assert lost.std_m > 4.0
    hinted = tracker.step(
        {"c": WindowReading(0.0, [3], [-60.0], [1], hint=road().to_site(60.0, 6.0))}
    )
    assert abs(hinted["c"].s - 60.0) < 10.0
    assert tracker.step({}) == {}


def test_only_the_strongest_readings_are_weighed() -> None:
    """With max_heard = 4, a window of 8 readings gives what its 4 strongest give."""
    full = reading(103.0, 5.0, 0.0, reach=45.0)  # off-centre: no two readings tie
    assert len(full.ap_index) > 4
    order = np.argsort(full.rssi_dbm)[::-1][:4]
    strongest = WindowReading(
        0.0,
        [full.ap_index[i] for i in order],
        [full.rssi_dbm[i] for i in order],
        [2] * 4,
    )
    a = ParticleTracker(road(), TrackerConfig(seed=7, max_heard=4, max_silent=0))
    b = ParticleTracker(road(), TrackerConfig(seed=7, max_heard=4, max_silent=0))
    ea, eb = a.step({"car": full})["car"], b.step({"car": strongest})["car"]
    assert (ea.x, ea.y, ea.speed, ea.std_m) == pytest.approx((eb.x, eb.y, eb.speed, eb.std_m))


def test_detection_is_learnt_from_well_localised_windows() -> None:
    tracker = ParticleTracker(road(), TrackerConfig(seed=8))
    before = tracker.detection.total.sum()
    # Heard by one AP only: not yet well localised, so it teaches nothing.
    first = tracker.step({"car": WindowReading(0.0, [3], [-75.0], [2])})
    assert first["car"].std_m > 3.0
    assert tracker.detection.total.sum() == before
    for n in range(1, 10):
        tracker.step({"car": reading(60.0 + 3.0 * n, 6.0, float(n))})
    assert tracker.detection.total.sum() > before
    near = tracker.detection.probability(np.array([10.0, 70.0]))
    assert near[0] >= 0.75  # every AP within 40 m heard it (against a prior of 0.5)
    assert near[1] <= 0.35  # none beyond, pooled with the far bins' prior


def test_set_road_takes_new_parameters() -> None:
    tracker = ParticleTracker(road(), TrackerConfig(seed=10))
    tracker.step({"car": reading(60.0, 6.0, 0.0)})
    moved = road(heading=math.pi / 2)
    tracker.set_road(moved)
    estimate = tracker.step({"car": reading(62.0, 6.0, 1.0)})["car"]
    assert (estimate.x, estimate.y) == pytest.approx(moved.to_site(estimate.s, estimate.t))


# -- two-way motion, reversals, recovery, robustness, liveness ----------------------------


def drive(
    tracker: ParticleTracker,
    path: list[tuple[float, float]],
    noise: float,
    seed: int,
    key: str = "car",
    start: float = 0.0,
    alive: np.ndarray | None = None,
) -> list[tuple[float, float, TrackEstimate]]:
    """Feed one window a second along ``path`` (road-frame (s, t)); return per window the
    true (s, t) and the estimate."""
    rng = np.random.default_rng(seed)
    out = []
    for n, (s, t) in enumerate(path):
        window = reading(s, t, start + n, noise, rng)
        out.append((s, t, tracker.step({key: window}, alive)[key]))
    return out


def test_a_vehicle_against_the_heading_is_followed_with_speed_positive_and_heading_reversed() -> (
    None
):
    """From s = 190 m towards s = 0 at 5 m/s: after ten windows, within 1.5 m on average
    and 4 m always (over 20 seeds of this test: at most 1.0 m and 3.0 m), speed ≥ 0 and
    about 5 m/s, heading the road's plus π."""
    heading = 0.4
    tracker = ParticleTracker(road(heading), TrackerConfig(seed=11))
    path = [(190.0 - 5.0 * n, 8.0) for n in range(30)]
    results = drive(tracker, path, 3.0, 11)
    errors = [math.hypot(e.s - s, e.t - t) for s, t, e in results[10:]]
    assert max(errors) < 4.0
    assert float(np.mean(errors)) < 1.5
    assert all(e.speed >= 0.0 for _s, _t, e in results)
    assert float(np.mean([e.speed for _s, _t, e in results[-10:]])) == pytest.approx(5.0, abs=1.0)
    assert all(e.heading == pytest.approx(heading - math.pi) for _s, _t, e in results[-10:])


def test_a_u_turn_is_followed_and_the_heading_turns_by_pi() -> None:
    """Forward at 5 m/s, slowing through zero at s ≈ 130 m while crossing the road, back
    at 5 m/s: through the turn and after it within 2.5 m on average and 6 m always (over
    20 seeds of this test: at most 2.2 m and 5.2 m), heading reversed."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=12))
    path = [(50.0 + 5.0 * n, 4.0) for n in range(16)]  # to s = 125
    for v in (4.0, 2.5, 1.0, 0.0, -1.0, -2.5, -4.0):
        path.append((path[-1][0] + v, path[-1][1] + 0.6))
    path += [(path[-1][0] - 5.0 * (n + 1), 8.2) for n in range(15)]
    results = drive(tracker, path, 3.0, 12)
    errors = [math.hypot(e.s - s, e.t - t) for s, t, e in results[8:]]
    assert max(errors) < 6.0
    assert float(np.mean(errors)) < 2.5
    assert results[10][2].heading == pytest.approx(0.0)
    assert results[-1][2].heading == pytest.approx(math.pi)


def _zone_u_turn() -> tuple[list[tuple[float, float]], int]:
    """Forward at 4 m/s in the right lane (t = 2 m) into the far approach zone (past the
    last APs at s = 200 m; the road ends at s_max = 230 m), braking to a crawl of 1.4 m/s,
    a U-turn whose along-road velocity falls linearly from +1.4 to −1.4 m/s over 6 s while
    the vehicle crosses to t = 10 m, its zero crossing at s ≈ 226 m (as the simulator's
    end turns), then accelerating at 1 m/s² back to 4 m/s. Returns the path and the index
    of the first window after the zero crossing."""
    s, t = 150.0, 2.0
    path = []
    while s < 218.0:
        s += 4.0
        path.append((s, t))
    for v in (3.0, 2.0, 1.4):
        s += v
        path.append((s, t))
    turn = 0
    for k in range(6):
        v = 1.4 - 2.8 * (k + 0.5) / 6
        tau = (k + 1) / 6
        s, t = s + v, 2.0 + 8.0 * (3 * tau**2 - 2 * tau**3)
        path.append((s, t))
        turn = turn or (len(path) - 1 if v < 0 else 0)
    v = 1.4
    for _ in range(14):
        v = min(4.0, v + 1.0)
        s -= v
        path.append((s, t))
    return path, turn


def test_a_u_turn_in_the_approach_zone_is_followed_across_the_road() -> None:
    """A U-turn past the last APs, where only the APs of one end hear the vehicle and
    the readings say little about which side of the road it is on: the particles the
    road's end turns round cross the road as the vehicle does. Over 10 seeds, the ten
    windows after the zero crossing are within 2.6 m on average and the lateral error
    from the third of them within 2.0 m (over 40 seeds: 2.0-2.2 m and 1.3-1.6 m per
    ten; with the end reflecting particles without crossing, 3.1-3.8 m and 2.4-3.1 m)."""
    path, turn = _zone_u_turn()
    after, lateral = [], []
    for seed in range(10):
        results = drive(ParticleTracker(road(), TrackerConfig(seed=seed)), path, 3.0, seed)
        window = results[turn : turn + 10]
        after.append(np.mean([math.hypot(e.s - s, e.t - t) for s, t, e in window]))
        lateral.append(np.mean([abs(e.t - t) for _s, t, e in window[2:]]))
        assert results[-1][2].heading == pytest.approx(math.pi)
    assert float(np.mean(after)) < 2.6
    assert float(np.mean(lateral)) < 2.0


def _reading_at_exponent(
    s: float, t: float, ts: float, lam: float, rng: np.random.Generator
) -> WindowReading:
    """Like :func:`reading` (3 dB of noise), on a channel whose exponent is ``lam``."""
    d = np.hypot(AP_S - s, AP_T - t)
    heard = np.flatnonzero(d < 40.0)
    rssi = A_DBM - 10 * lam * np.log10(np.maximum(d[heard], 0.5))
    rssi = rssi + rng.normal(0.0, 3.0 / math.sqrt(2), len(heard))
    return WindowReading(ts, heard.tolist(), rssi.tolist(), [2] * len(heard), None)


def _drifted_channel(config: TrackerConfig) -> tuple[ParticleTracker, float]:
    """Five vehicles driving on the road and one standing in the far approach zone
    (s = 218 m), on a channel of exponent 3.1 while the tracker is given 2.7; returns the
    tracker and the mean along-road error of the standing vehicle over the last 30 of 60
    windows."""
    rng = np.random.default_rng(config.seed)
    tracker = ParticleTracker(road(), config)
    errors = []
    for n in range(60):
        windows = {
            f"car{k}": _reading_at_exponent(30.0 + 25 * k + 2.0 * n, 4.0 + 4 * (k % 2), n, 3.1, rng)
            for k in range(5)
        }
        windows["standing"] = _reading_at_exponent(218.0, 4.0, n, 3.1, rng)
        estimate = tracker.step(windows)["standing"]
        if n >= 30:
            errors.append(abs(estimate.s - 218.0))
    return tracker, float(np.mean(errors))


def test_the_exponent_is_learnt_from_well_localised_tracks() -> None:
    """The channel's exponent has drifted from 2.7 (calibrated) to 3.1. On the road the
    APs on both sides bracket the vehicles, so their positions hardly depend on λ, and
    their readings teach it: the tracker's exponent moves up by 0.2-0.45 (the prior of
    100 readings holds back a little of the 0.4), and a vehicle standing past the last
    APs, whose position rests on its ranges alone, is placed within 2 m instead of 5 m
    and more off. A new calibration becomes the prior: the readings learnt carry over,
    now shrunk towards it."""
    tracker, error = _drifted_channel(TrackerConfig(seed=31))
    assert 0.2 <= tracker.exponent_shift <= 0.45
    assert error < 2.0
    learnt = float(np.mean(tracker.radio.road.lam))
    tracker.set_road(replace(road(), lam=np.full(len(AP_S), 3.0)))
    used = float(np.mean(tracker.radio.road.lam))
    assert learnt < used <= 3.15
    assert tracker.exponent_shift == pytest.approx(used - 3.0)
    fixed, fixed_error = _drifted_channel(TrackerConfig(seed=31, exponent_prior_readings=1e12))
    assert fixed.exponent_shift == pytest.approx(0.0, abs=1e-6)
    assert fixed_error > 5.0


def test_stop_and_reverse_is_followed() -> None:
    """Forward, a stop of 5 s, 10 m reversed at 1 m/s, a stop, forward again."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=13))
    path = [(40.0 + 4.0 * n, 4.0) for n in range(10)]
    path += [path[-1]] * 5
    path += [(path[-1][0] - 1.0 * (n + 1), 4.0) for n in range(10)]
    path += [path[-1]] * 3
    path += [(path[-1][0] + 4.0 * (n + 1), 4.0) for n in range(10)]
    results = drive(tracker, path, 3.0, 13)
    errors = [math.hypot(e.s - s, e.t - t) for s, t, e in results[5:]]
    assert max(errors) < 5.0
    assert float(np.mean(errors)) < 2.5
    reversing = [e for _s, _t, e in results[18:25]]
    assert sum(e.heading == pytest.approx(math.pi) for e in reversing) >= 4


def test_a_belief_100_m_from_the_truth_recovers_within_a_few_windows() -> None:
    """A track believed at s = 180 m whose vehicle is at s = 60 m (every AP that hears it
    is 100 m and more from the belief): re-seeded from the window's evidence, within 5 m
    after at most 3 windows, and the re-seed is counted."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=14))
    drive(tracker, [(170.0 + 1.0 * n, 6.0) for n in range(10)], 2.0, 14)
    assert tracker.reseeds == 0
    results = drive(tracker, [(60.0 + 1.0 * n, 6.0) for n in range(8)], 2.0, 15, start=10.0)
    recovered = next(n for n, (s, t, e) in enumerate(results) if math.hypot(e.s - s, e.t - t) < 5.0)
    assert recovered <= 2
    assert tracker.reseeds >= 1
    for s, t, e in results[recovered:]:
        assert math.hypot(e.s - s, e.t - t) < 5.0


def test_while_the_belief_is_split_the_covariance_says_so() -> None:
    """The window that contradicts the belief gives a wide covariance (or already the
    new place); never a confident estimate in between."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=16))
    drive(tracker, [(170.0, 6.0)] * 10, 2.0, 16)
    s, t, estimate = drive(tracker, [(60.0, 6.0)], 2.0, 17, start=10.0)[0]
    error = math.hypot(estimate.s - s, estimate.t - t)
    assert error < 3.0 * estimate.std_m + 3.0


def test_the_belief_never_leaves_the_road_nor_piles_up_at_its_end() -> None:
    """A vehicle heard past the far end (s = 240 m, beyond s_max = 230 m): the cloud stays
    inside [s_min, s_max] and keeps a spread, instead of collapsing onto the boundary."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=17))
    drive(tracker, [(200.0 + 3.0 * n, 6.0) for n in range(15)], 2.0, 18)
    rows = tracker._state[0, [tracker._slot["car"]]]
    assert rows.min() >= road().s_min
    assert rows.max() <= road().s_max
    assert len(np.unique(rows)) > 20


def test_outlier_readings_cost_little_and_stronger_ones_as_much_as_gaussian() -> None:
    """The robust reading density: a reading 25 dB weaker than expected is far likelier
    than under the Gaussian; one 25 dB stronger is not; the density integrates to 1."""
    q = np.linspace(-200.0, 100.0, 300_001)
    sd = 3.0
    robust = reading_log_likelihood(q, sd, 0.05, 30.0)
    gauss = reading_log_likelihood(q, sd, 0.0, 30.0)
    step = q[1] - q[0]
    assert float(np.exp(robust).sum() * step) == pytest.approx(1.0, abs=1e-6)
    assert float(np.exp(gauss).sum() * step) == pytest.approx(1.0, abs=1e-6)
    at = {value: int(np.argmin(np.abs(q - value))) for value in (-25.0, 0.0, 25.0)}
    assert robust[at[-25.0]] - robust[at[0.0]] > -5.0
    assert gauss[at[-25.0]] - gauss[at[0.0]] < -30.0
    assert robust[at[25.0]] == pytest.approx(gauss[at[25.0]] + math.log(0.95), abs=1e-9)
    # Deep in the tails the logs stay finite (no underflow to -inf).
    deep = reading_log_likelihood(np.array([-2000.0, 2000.0]), 0.5, 0.05, 30.0)
    assert np.all(np.isfinite(deep))
    only_loss = reading_log_likelihood(np.array([-10.0, 10.0]), 1.0, 1.0, 30.0)
    assert only_loss[0] == pytest.approx(math.log(1.0 / 30.0), abs=1e-6)


def test_outliers_do_not_drag_the_track() -> None:
    """One window in four has a 20 dB extra loss on two of its APs: the robust model
    stays within 3 m mean; without it (outlier probability 0) the error is larger."""
    errors = {}
    for p in (0.05, 0.0):
        tracker = ParticleTracker(road(), TrackerConfig(seed=18, outlier_probability=p))
        rng = np.random.default_rng(19)
        errs = []
        for n in range(40):
            s, t = 30.0 + 3.0 * n, 4.0
            window = reading(s, t, float(n), 2.0, rng)
            rssi = list(window.rssi_dbm)
            if n % 4 == 0:
                for i in np.argsort(rssi)[-2:]:
                    rssi[i] -= 20.0
            window = WindowReading(window.ts, window.ap_index, rssi, window.samples)
            e = tracker.step({"car": window})["car"]
            if n >= 5:
                errs.append(math.hypot(e.s - s, e.t - t))
        errors[p] = float(np.mean(errs))
    assert errors[0.05] < 3.0
    assert errors[0.05] < errors[0.0]


def test_only_live_aps_silence_is_weighed() -> None:
    """A vehicle standing at s = 100 m, heard only by the APs beyond it (those at
    s ≤ 100 m are down and hear nothing): told they are down, the tracker keeps it where
    its readings put it; taking their silence as evidence pushes it past them."""
    alive = AP_S > 100.0
    down = set(np.flatnonzero(~alive).tolist())

    def mean_error_along(mask: np.ndarray | None) -> float:
        tracker = ParticleTracker(road(), TrackerConfig(seed=21))
        # Teach the detection curve first, with every AP up.
        drive(tracker, [(20.0 + 4.0 * n, 6.0) for n in range(40)], 2.0, 22)
        assert tracker.detection.probability(np.array([10.0]))[0] > 0.7
        rng = np.random.default_rng(20)
        errors = []
        for n in range(12):
            full = reading(100.0, 6.0, 40.0 + n, 2.0, rng)
            kept = [i for i, a in enumerate(full.ap_index) if a not in down]
            window = WindowReading(
                full.ts,
                [full.ap_index[i] for i in kept],
                [full.rssi_dbm[i] for i in kept],
                [full.samples[i] for i in kept],
            )
            errors.append(tracker.step({"car": window}, mask)["car"].s - 100.0)
        return float(np.mean(errors[3:]))

    told = mean_error_along(alive)
    fooled = mean_error_along(None)
    assert abs(told) < 2.5
    assert fooled > told + 4.0


def test_learning_the_detection_curve_skips_aps_that_are_down() -> None:
    tracker = ParticleTracker(road(), TrackerConfig(seed=23))
    nobody = np.zeros(len(AP_S), dtype=bool)
    drive(tracker, [(60.0 + 3.0 * n, 6.0) for n in range(10)], 0.0, 24, alive=nobody)
    assert tracker.detection.total.sum() == pytest.approx(DetectionModel().total.sum())


def test_a_long_silence_widens_the_belief_in_both_directions() -> None:
    """After a stop, 20 silent windows: the vehicle may have left either way, so the
    belief widens well beyond what it was."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=25))
    heard = drive(tracker, [(100.0, 6.0)] * 15, 2.0, 26)[-1][2]
    silent = [tracker.step({"car": WindowReading(15.0 + n, [], [], [])})["car"] for n in range(20)]
    assert silent[-1].std_m > 3.0 * heard.std_m
    assert abs(silent[-1].s - 100.0) < silent[-1].std_m


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    heading=st.floats(0.0, 2 * math.pi),
    speed=st.floats(-11.0, 11.0),
    start=st.floats(-40.0, 260.0),
    lane=st.floats(-5.0, 17.0),
    noise=st.floats(0.0, 8.0),
    silent_every=st.integers(2, 6),
    seed=st.integers(0, 2**16),
)
def test_any_motion_gives_finite_estimates_inside_the_road(
    heading: float,
    speed: float,
    start: float,
    lane: float,
    noise: float,
    silent_every: int,
    seed: int,
) -> None:
    """Whatever the vehicle does (any speed either way, even off the road's extent or
    outside the AP lines, noisy or silent windows), every estimate is finite, inside the
    road's extent and corridor, with a positive semi-definite covariance and a speed in
    [0, speed_max]."""
    model = road(heading)
    cfg = TrackerConfig(seed=seed, particles=32)
    tracker = ParticleTracker(model, cfg)
    rng = np.random.default_rng(seed)
    for n in range(12):
        s = start + speed * n
        if n % silent_every == 0:
            window = WindowReading(float(n), [], [], [])
        else:
            window = reading(s, lane, float(n), noise, rng, hint=model.to_site(s, lane))
        e = tracker.step({"car": window})["car"]
        values = (e.x, e.y, e.s, e.t, e.speed, e.heading, e.std_m, *e.cov[0], *e.cov[1])
        assert all(math.isfinite(value) for value in values)
        assert model.s_min - 1e-3 <= e.s <= model.s_max + 1e-3
        assert model.t_min - 1e-3 <= e.t <= model.t_max + 1e-3
        assert 0.0 <= e.speed <= cfg.speed_max_mps + 1e-3
        (xx, xy), (_, yy) = e.cov
        assert xx >= -1e-9
        assert yy >= -1e-9
        assert xx * yy - xy * xy >= -1e-6 * max(1.0, xx * yy)
        assert (e.x, e.y) == pytest.approx(model.to_site(e.s, e.t), abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    rows=st.integers(1, 6),
    n=st.integers(1, 300),
    stopped=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_weighted_median_is_where_half_the_weight_is_reached(
    rows: int, n: int, stopped: float, seed: int
) -> None:
    # Speeds with many exact zeros (stopped particles) and repeated values: ties.
    rng = np.random.default_rng(seed)
    values = np.round(np.abs(rng.normal(0.0, 4.0, (rows, n))), 1).astype(np.float32)
    values[rng.random((rows, n)) < stopped] = 0.0
    weights = rng.random((rows, n)).astype(np.float32)
    median = _weighted_median(values, weights)
    for row in range(rows):
        order = np.argsort(values[row], kind="stable")
        reached = np.cumsum(weights[row][order].astype(np.float64))
        at = min(int(np.searchsorted(reached, 0.5 * reached[-1])), n - 1)
        # Within float32 rounding of the cumulative weights: the value at, or next to, the
        # point where half the weight is reached.
        near = {float(values[row][order][i]) for i in range(max(at - 1, 0), min(at + 2, n))}
        assert median[row] in near
        below = weights[row][values[row] < median[row]].sum(dtype=np.float64)
        assert below <= 0.5 * reached[-1] * (1 + 1e-5)
