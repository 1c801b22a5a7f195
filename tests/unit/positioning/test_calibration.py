"""λ from AP-to-AP samples: rules, rejections, recovery of a known exponent, the filter's bias."""

from __future__ import annotations

import math
import random

import pytest

from service.positioning import (
    FilterBounds,
    PeerSamples,
    calibrate_lambda,
    distance_to_rssi,
    expected_lambda,
    fit_a_and_lambda,
)
from service.positioning.calibration import Link, fit_road_radio

A_DBM = -40.0
# Reference A of a 20 m × 10 m subgrid: peers B (20 m), C (√500 m), D (10 m).
PEER_DISTANCES = {"B": 20.0, "C": math.sqrt(500.0), "D": 10.0}


def _samples(lam: float, sigma: float, n: int, seed: int) -> dict[str, PeerSamples]:
    rng = random.Random(seed)
    return {
        label: PeerSamples(
            distance,
            [distance_to_rssi(distance, A_DBM, lam) + rng.gauss(0.0, sigma) for _ in range(n)],
        )
        for label, distance in PEER_DISTANCES.items()
    }


def test_exact_samples_give_the_exponent() -> None:
    peers = {
        label: PeerSamples(d, [distance_to_rssi(d, A_DBM, 2.7)] * 5)
        for label, d in PEER_DISTANCES.items()
    }
    result = calibrate_lambda(A_DBM, peers, 2.0)
    assert result.accepted
    assert result.lam == pytest.approx(2.7)
    assert result.lambda_in_force == pytest.approx(2.7)
    assert result.peer_lambdas == pytest.approx(dict.fromkeys("BCD", 2.7))
    assert result.counts == {"B": 5, "C": 5, "D": 5}
    assert result.reason is None
    assert result.a_dbm == A_DBM


def test_peers_with_too_few_samples_or_too_close_are_left_out() -> None:
    peers = {
        "B": PeerSamples(20.0, [distance_to_rssi(20.0, A_DBM, 3.0)] * 5),
        "C": PeerSamples(22.0, [-70.0] * 4),  # below min_samples
        "D": PeerSamples(1.0, [-40.0] * 9),  # l = 1 m: log10(l) = 0
    }
    result = calibrate_lambda(A_DBM, peers, 2.0)
    assert result.accepted
    assert set(result.filtered) == {"B"}
    assert result.counts == {"B": 5, "C": 4, "D": 9}
    assert result.lam == pytest.approx(3.0)


def test_no_qualifying_peer_is_rejected_and_keeps_previous() -> None:
    peers = {
        "B": PeerSamples(20.0, [-70.0] * 2),
        "C": PeerSamples(22.0, []),
        "D": PeerSamples(10.0, [-60.0]),
    }
    result = calibrate_lambda(A_DBM, peers, 2.4)
    assert not result.accepted
    assert result.lam is None
    assert result.lambda_in_force == 2.4
    assert result.counts == {"B": 2, "C": 0, "D": 1}
    assert result.reason is not None
    assert "at least 5 samples" in result.reason


def test_implausible_lambda_is_rejected_with_its_value() -> None:
    """RSSI at 20 m of −160 dBm would mean λ = 9.2: outside [1, 8]."""
    peers = {"B": PeerSamples(20.0, [-160.0] * 5)}
    result = calibrate_lambda(A_DBM, peers, 2.4)
    assert not result.accepted
    assert result.lam == pytest.approx(120.0 / (10 * math.log10(20.0)))
    assert result.lambda_in_force == 2.4
    assert result.reason is not None
    assert "outside the plausible range [1, 8]" in result.reason
    # The bounds are inclusive and configurable.
    assert calibrate_lambda(A_DBM, peers, 2.4, bounds=(1.0, 9.3)).accepted


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bounds": (3.0, 2.0)}, "λ bounds"),
        ({"bounds": (0.0, 2.0)}, "λ bounds"),
        ({"bounds": (1.0, math.inf)}, "λ bounds"),
        ({"min_samples": 0}, "min_samples must be at least 1"),
    ],
)
def test_bad_calibration_settings(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        calibrate_lambda(A_DBM, _samples(2.5, 1.0, 5, 1), 2.0, **kwargs)  # type: ignore[arg-type]


def test_recovers_the_exponent_with_the_filter_off() -> None:
    """1,000 samples per peer, σ = 2 dB, plain mean: within 0.05 of the true 2.8."""
    for seed in range(5):
        result = calibrate_lambda(A_DBM, _samples(2.8, 2.0, 1000, seed), 2.0, filter_bounds=None)
        assert result.lam is not None
        assert abs(result.lam - 2.8) < 0.05


def test_filter_bias_is_what_the_truncated_normal_predicts() -> None:
    """With the default filter, T̄ reads about 0.70σ high, so λ comes out low by
    0.70σ/(10·log10 l) per peer on average: 2.8 → about 2.68 here. Within 0.03 of that."""
    predicted = expected_lambda(2.8, 2.0, list(PEER_DISTANCES.values()))
    assert predicted == pytest.approx(
        2.8 - 0.70 * 2.0 * (1 / 13.0103 + 1 / 13.4949 + 1 / 10) / 3, abs=2e-3
    )
    for seed in range(5):
        result = calibrate_lambda(A_DBM, _samples(2.8, 2.0, 1000, seed), 2.0)
        assert result.lam is not None
        assert abs(result.lam - predicted) < 0.03
        assert result.lam < 2.8 - 0.05  # the bias is real, not noise


def test_joint_fit_extension_recovers_a_and_lambda() -> None:
    """Exact samples: A and λ come back; with the filter the bias lands in A, not λ."""
    exact = {
        label: PeerSamples(d, [distance_to_rssi(d, -42.0, 3.1)] * 5)
        for label, d in PEER_DISTANCES.items()
    }
    fit = fit_a_and_lambda(exact)
    assert fit.accepted
    assert fit.a_dbm == pytest.approx(-42.0)
    assert fit.lam == pytest.approx(3.1)
    assert fit.counts == {"B": 5, "C": 5, "D": 5}
    noisy = _samples(3.1, 2.0, 4000, 3)
    filtered_fit = fit_a_and_lambda(noisy, filter_bounds=FilterBounds())
    assert filtered_fit.a_dbm is not None
    assert filtered_fit.lam is not None
    assert filtered_fit.a_dbm == pytest.approx(A_DBM + 0.70 * 2.0, abs=0.6)


def test_joint_fit_rejections() -> None:
    one_peer = {"B": PeerSamples(20.0, [-70.0] * 5)}
    fit = fit_a_and_lambda(one_peer)
    assert not fit.accepted
    assert fit.lam is None
    assert fit.reason == "the joint fit needs two qualifying peers at distinct distances"
    same_distance = {"B": PeerSamples(20.0, [-70.0] * 5), "D": PeerSamples(20.0, [-72.0] * 5)}
    assert not fit_a_and_lambda(same_distance).accepted
    assert not fit_a_and_lambda({}).accepted
    implausible = {"B": PeerSamples(20.0, [-30.0] * 5), "D": PeerSamples(10.0, [-40.0] * 5)}
    rejected = fit_a_and_lambda(implausible)  # RSSI rising with distance: λ < 0
    assert not rejected.accepted
    assert rejected.lam == pytest.approx(-10.0 / (10 * math.log10(2.0)))
    assert rejected.reason is not None
    assert "outside the plausible range" in rejected.reason


def _road_links(
    lam: float,
    offsets: dict[str, float],
    sigma: float,
    n: int,
    seed: int,
    floor: float | None = None,
) -> list[Link]:
    """Every ordered pair of six APs (two lines, 20 m spacing, 12 m apart) hears the other
    ``n`` times: A − 10λ·log10(l) + o_rx + o_tx + N(0, σ²), censored below ``floor``."""
    rng = random.Random(seed)
    position = {f"L{i}": (20.0 * i, 0.0) for i in range(3)} | {
        f"R{i}": (20.0 * i, 12.0) for i in range(3)
    }
    links = []
    for rx, a in position.items():
        for tx, b in position.items():
            if rx == tx:
                continue
            d = math.dist(a, b)
            mean = distance_to_rssi(d, A_DBM, lam) + offsets[rx] + offsets[tx]
            samples = [mean + rng.gauss(0.0, sigma) for _ in range(n)]
            if floor is not None:
                samples = [r for r in samples if r >= floor]
            links.append(Link(rx, tx, d, samples))
    return links


OFFSETS = {"L0": 1.5, "L1": -2.0, "L2": 0.5, "R0": -1.0, "R1": 2.5, "R2": -0.5}


def test_road_radio_fit_recovers_lambda_offsets_and_sigma() -> None:
    fit = fit_road_radio(A_DBM, _road_links(3.0, OFFSETS, 4.0, 400, 1), offset_prior_db=10.0)
    assert fit is not None
    assert fit.lam == pytest.approx(3.0, abs=0.05)
    for ap, offset in OFFSETS.items():
        assert fit.offsets_db[ap] == pytest.approx(offset, abs=0.4)
    assert fit.sigma_db == pytest.approx(4.0, rel=0.05)
    assert fit.links == 30
    assert fit.samples == 30 * 400
    # A floor far below every link changes nothing.
    floored = fit_road_radio(
        A_DBM, _road_links(3.0, OFFSETS, 4.0, 400, 1), offset_prior_db=10.0, floor_dbm=-200.0
    )
    assert floored == fit


def test_road_radio_fit_leaves_out_links_censored_by_the_floor() -> None:
    """At −95 dBm with σ = 6 dB the far links are half lost below the floor; fitted as
    they are, what survives reads strong and pulls λ down. With the floor given, those
    links are left out and λ comes back."""
    links = _road_links(3.0, dict.fromkeys(OFFSETS, 0.0), 6.0, 400, 2, floor=-90.0)
    naive = fit_road_radio(A_DBM, links)
    aware = fit_road_radio(A_DBM, links, floor_dbm=-90.0)
    assert naive is not None
    assert aware is not None
    assert aware.links < naive.links
    assert abs(aware.lam - 3.0) < 0.1 < abs(naive.lam - 3.0)


def test_road_radio_fit_refusals() -> None:
    assert fit_road_radio(A_DBM, [Link("a", "b", 20.0, [-70.0] * 5)]) is None  # one link
    few = [Link("a", "b", 20.0, [-70.0] * 2), Link("b", "a", 20.0, [-70.0] * 2)]
    assert fit_road_radio(A_DBM, few) is None  # below min_samples
    wild = [Link("a", "b", 20.0, [-30.0] * 5), Link("a", "c", 40.0, [-20.0] * 5)]
    assert fit_road_radio(A_DBM, wild) is None  # λ < 1: outside the bounds
    # Everything censored away: the fit gives up rather than guess.
    faint = [Link("a", "b", 80.0, [-94.0] * 5), Link("a", "c", 90.0, [-94.5] * 5)]
    assert fit_road_radio(A_DBM, faint, floor_dbm=-95.0) is None
