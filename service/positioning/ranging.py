"""Ranging: the log-distance path-loss model and the Gaussian filter (patent steps 21, 22, 32).

``RSSI(d) = A − 10·λ·log10(d)``: ``A`` is the RSSI at 1 m (dBm), ``λ`` the path-loss
exponent (dimensionless), ``d`` metres. RSSI values are dBm throughout.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

DEFAULT_D_MIN_M = 0.5
DEFAULT_D_MAX_M = 300.0


def rssi_to_distance(
    rssi_dbm: float,
    a_dbm: float,
    lam: float,
    d_min: float = DEFAULT_D_MIN_M,
    d_max: float = DEFAULT_D_MAX_M,
) -> float:
    """Distance (m) at which the model gives ``rssi_dbm``, clamped to ``[d_min, d_max]``.

    ``d = 10^((A − RSSI) / (10·λ))``. The clamp belongs to ranging, so fusion only ever
    sees distances in range. Raises ``ValueError`` for a non-finite RSSI or A, or a λ that
    is not a positive finite number.
    """
    if not (math.isfinite(rssi_dbm) and math.isfinite(a_dbm)):
        raise ValueError(f"RSSI {rssi_dbm!r} dBm and A {a_dbm!r} dBm must be finite")
    if not (math.isfinite(lam) and lam > 0.0):
        raise ValueError(f"path-loss exponent λ must be a positive finite number, got {lam!r}")
    exponent = (a_dbm - rssi_dbm) / (10.0 * lam)
    # Beyond 10^(log10(d_max)) the power would only overflow on its way to the clamp.
    if exponent >= math.log10(d_max):
        return d_max
    return min(max(math.pow(10.0, exponent), d_min), d_max)


def distance_to_rssi(distance_m: float, a_dbm: float, lam: float) -> float:
    """RSSI (dBm) the model predicts at ``distance_m`` metres: ``A − 10·λ·log10(d)``."""
    return a_dbm - 10.0 * lam * math.log10(distance_m)


@dataclass(frozen=True, slots=True)
class FilterBounds:
    """Bounds of the Gaussian filter, in standard deviations below and above the mean.

    A sample x is kept when ``μ − k_lo·σ ≤ x ≤ μ + k_hi·σ``. The default (0.15, 3.09) keeps
    the upper part of the distribution: for normal samples the output sits about
    ``+0.70σ`` above μ, i.e. the filter reads RSSI as stronger than it is.
    """

    k_lo: float = 0.15
    k_hi: float = 3.09

    def __post_init__(self) -> None:
        for name in ("k_lo", "k_hi"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"filter bound {name} must be a finite number >= 0, got {value!r}")


DEFAULT_FILTER_BOUNDS = FilterBounds()


def gaussian_filter(
    samples: Sequence[float], bounds: FilterBounds = DEFAULT_FILTER_BOUNDS
) -> float | None:
    """The probability-range ("Gaussian") filter of a set of RSSI samples (dBm).

    n ≥ 3: μ = mean, σ = population standard deviation (ddof = 0); the mean of the samples
    within ``[μ − k_lo·σ, μ + k_hi·σ]``, or μ itself when σ = 0 or no sample lies within.
    n = 1 or 2: the plain mean. n = 0: ``None`` (no value).
    """
    n = len(samples)
    if n == 0:
        return None
    # Plain sums: a window holds tens of samples in whole dB, where math.fsum's exactness
    # buys nothing and costs a third of the filter's time on the engine's hot path.
    mu = sum(samples) / n
    if n < 3:
        return mu
    sigma = math.sqrt(sum([(x - mu) * (x - mu) for x in samples]) / n)
    if sigma == 0.0:
        return mu
    lo = mu - bounds.k_lo * sigma
    hi = mu + bounds.k_hi * sigma
    kept = [x for x in samples if lo <= x <= hi]
    if not kept:
        return mu
    return sum(kept) / len(kept)


def truncated_normal_shift(bounds: FilterBounds = DEFAULT_FILTER_BOUNDS) -> float:
    """Mean of a standard normal restricted to ``[−k_lo, k_hi]``, in units of σ.

    This is the bias the filter adds to normally distributed RSSI: about +0.70 for the
    default bounds. ``(φ(−k_lo) − φ(k_hi)) / (Φ(k_hi) − Φ(−k_lo))``.
    """
    a, b = -bounds.k_lo, bounds.k_hi
    if b == a:
        return 0.0

    def pdf(z: float) -> float:
        return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)

    def cdf(z: float) -> float:
        return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))

    return (pdf(a) - pdf(b)) / (cdf(b) - cdf(a))
