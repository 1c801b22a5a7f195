"""The log-distance model both ways, its clamps, and the Gaussian filter."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from service.positioning import (
    FilterBounds,
    distance_to_rssi,
    gaussian_filter,
    rssi_to_distance,
    truncated_normal_shift,
)


def test_model_both_ways() -> None:
    """A = −40 dBm at 1 m, λ = 2: 10 m is 20 dB weaker, 100 m 40 dB."""
    assert distance_to_rssi(10.0, -40.0, 2.0) == pytest.approx(-60.0)
    assert rssi_to_distance(-60.0, -40.0, 2.0) == pytest.approx(10.0)
    assert rssi_to_distance(-80.0, -40.0, 2.0) == pytest.approx(100.0)


@given(
    st.floats(min_value=0.5, max_value=300.0),
    st.floats(min_value=-60.0, max_value=-20.0),
    st.floats(min_value=1.0, max_value=8.0),
)
def test_round_trip_inside_the_clamps(d: float, a: float, lam: float) -> None:
    assert rssi_to_distance(distance_to_rssi(d, a, lam), a, lam) == pytest.approx(d, rel=1e-9)


def test_clamps() -> None:
    assert rssi_to_distance(-20.0, -40.0, 2.0) == 0.5  # stronger than at 1 m → d_min
    assert rssi_to_distance(-120.0, -40.0, 2.0) == 300.0
    assert rssi_to_distance(-60.0, -40.0, 2.0, d_min=20.0) == 20.0
    assert rssi_to_distance(-60.0, -40.0, 2.0, d_max=5.0) == 5.0
    # So weak that 10^x would overflow: still d_max, no OverflowError.
    assert rssi_to_distance(-1e9, 0.0, 1.0) == 300.0
    # So strong that 10^x underflows to 0: d_min.
    assert rssi_to_distance(1e9, 0.0, 1.0) == 0.5


@pytest.mark.parametrize(
    ("rssi", "a", "lam", "message"),
    [
        (math.nan, -40.0, 2.0, "RSSI nan dBm"),
        (-60.0, math.inf, 2.0, "A inf dBm"),
        (-60.0, -40.0, 0.0, "λ must be a positive finite number, got 0.0"),
        (-60.0, -40.0, -2.0, "got -2.0"),
        (-60.0, -40.0, math.nan, "got nan"),
    ],
)
def test_bad_ranging_input(rssi: float, a: float, lam: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        rssi_to_distance(rssi, a, lam)


def test_filter_small_sets() -> None:
    assert gaussian_filter([]) is None
    assert gaussian_filter([-60.0]) == -60.0
    assert gaussian_filter([-60.0, -70.0]) == -65.0
    assert gaussian_filter([-65.0, -65.0, -65.0]) == -65.0  # σ = 0


def test_filter_keeps_the_probability_range() -> None:
    """μ = −63.33, σ = 7.45: keep [μ − 0.15σ, μ + 3.09σ]: −80 goes, the rest averages −60."""
    assert gaussian_filter([-80.0, -60.0, -61.0, -59.0, -62.0, -58.0]) == pytest.approx(-60.0)


def test_filter_with_nothing_in_range_gives_the_mean() -> None:
    """Bounds (0, 0) keep only samples exactly at μ: none here, so μ."""
    assert gaussian_filter([-60.0, -62.0, -67.0], FilterBounds(0.0, 0.0)) == pytest.approx(-63.0)


def test_filter_bias_matches_the_truncated_normal() -> None:
    """Normal samples: the default filter's output sits shift·σ above μ, shift ≈ 0.70."""
    rng = random.Random(7)
    sigma = 4.0
    samples = [rng.gauss(-70.0, sigma) for _ in range(200_000)]
    shift = truncated_normal_shift()
    assert shift == pytest.approx(0.7001, abs=1e-4)
    assert gaussian_filter(samples) == pytest.approx(-70.0 + shift * sigma, abs=0.05)


def test_truncated_shift_of_a_symmetric_or_empty_range() -> None:
    assert truncated_normal_shift(FilterBounds(2.0, 2.0)) == pytest.approx(0.0, abs=1e-12)
    assert truncated_normal_shift(FilterBounds(0.0, 0.0)) == 0.0


@pytest.mark.parametrize(
    ("k_lo", "k_hi", "name"),
    [(-0.1, 3.0, "k_lo"), (0.1, math.inf, "k_hi"), (math.nan, 1.0, "k_lo"), (0.1, "3", "k_hi")],
)
def test_bad_filter_bounds(k_lo: float, k_hi: float, name: str) -> None:
    with pytest.raises(ValueError, match=f"filter bound {name}"):
        FilterBounds(k_lo, k_hi)
