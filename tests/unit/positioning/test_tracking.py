"""The particle tracker on a synthetic road, with exact or noisy readings made here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.positioning.tracking import (
    DetectionModel,
    ParticleTracker,
    RoadModel,
    TrackerConfig,
    WindowReading,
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
    with pytest.raises(ValueError, match="max_heard must be at least 1"):
        TrackerConfig(max_heard=0)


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
    """Exact RSSI from a vehicle at 4 m/s in lane t = 6 m: within 0.5 m after 30 windows,
    speed within 0.5 m/s, and a small but positive covariance."""
    tracker = ParticleTracker(road(), TrackerConfig(seed=1))
    for n in range(40):
        estimate = tracker.step({"car": reading(20.0 + 4.0 * n, 6.0, float(n))})["car"]
    truth = road().to_site(20.0 + 4.0 * 39, 6.0)
    assert math.dist((estimate.x, estimate.y), truth) < 0.5
    assert (estimate.s, estimate.t) == pytest.approx((176.0, 6.0), abs=0.5)
    assert estimate.speed == pytest.approx(4.0, abs=0.5)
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
