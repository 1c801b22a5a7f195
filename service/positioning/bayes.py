"""A per-window Bayesian fix: the posterior over the road given one window's readings.

Beyond the patent, like the tracker, and sharing its radio model
(:mod:`service.positioning.radio`: A, λ, per-AP offsets, σ, the robust reading density,
the detection curve, and the silence of nearby live APs), but without memory between
windows. For users who want a stateless fix with honest uncertainty, and for data where
ranging carries little information: where RSSI says little about range, the posterior
stays wide and its mean stays where the APs that heard the vehicle (and those that did
not) put it, instead of following each reading at face value. Pure numerics: numpy, no
I/O.

The prior is uniform over the road's extent (its AP extent and approach zones) and its
corridor. The posterior is evaluated on grids, batched over windows:

1. a coarse grid of ``coarse_along × across`` points over the stretch of road that the
   heard APs span, plus ``margin_m`` on each side (beyond it the heard APs would be out
   of reach), clipped to the road's extent;
2. a fine grid of ``fine_along × across`` points over the coarse posterior's mean
   ``± fine_sigmas`` standard deviations along the road (at least two coarse spacings).

The fix is the fine posterior's mean; its covariance is the fine posterior's, plus the
cell variance (spacing²/12 per axis). When the coarse posterior along the road has two
separate peaks (the lower at least ``mode_ratio`` of the higher, at least ``mode_gap``
points apart, with a dip between them below half the lower), several places fit the
readings: the fix is flagged
``multimodal`` (its mean lies between them, its covariance spans them: honest about the
spread, but not Gaussian). Across the road the posterior is bounded by the corridor and,
where the readings tell little about it, close to the uniform prior: not Gaussian either.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from service.positioning.radio import RadioLikelihood, WindowReading

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class BayesConfig:
    """Grid sizes of the posterior (points) and its spans (m)."""

    coarse_along: int = 24
    fine_along: int = 16
    across: int = 3
    margin_m: float = 40.0
    fine_sigmas: float = 4.0
    mode_ratio: float = 0.2
    mode_gap: int = 3

    def __post_init__(self) -> None:
        for name in ("coarse_along", "fine_along", "across"):
            if getattr(self, name) < 2:
                raise ValueError(f"{name} must be at least 2, got {getattr(self, name)!r}")
        for name in ("margin_m", "fine_sigmas"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.mode_gap < 2:
            raise ValueError(f"mode_gap must be at least 2, got {self.mode_gap!r}")
        if not 0.0 < self.mode_ratio <= 1.0:
            raise ValueError(f"mode_ratio must be in (0, 1], got {self.mode_ratio!r}")


@dataclass(frozen=True, slots=True)
class BayesEstimate:
    """The posterior of one window (site and road frame, m).

    ``cov`` is the site-frame position covariance ``((xx, xy), (xy, yy))`` in m²;
    ``std_m = sqrt(trace(cov)/2)``; ``multimodal`` is true when several separate places
    fit the readings (the mean then lies between them).
    """

    x: float
    y: float
    s: float
    t: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    std_m: float
    multimodal: bool


def _moments(
    logw: Float32Array, s: Float32Array, t: Float32Array
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per row, the normalised weights' mean (s, t) and covariance (ss, tt, st) over a
    grid (``s`` rows × along, ``t`` across; ``logw`` rows × along·across, across-major);
    and the weights themselves, rows × across × along."""
    rows, along = s.shape
    w = np.exp((logw - logw.max(axis=1, keepdims=True)).astype(np.float64))
    w /= w.sum(axis=1, keepdims=True)
    w = w.reshape(rows, len(t), along)
    s64, t64 = s.astype(np.float64), t.astype(np.float64)
    w_s, w_t = w.sum(axis=1), w.sum(axis=2)
    mean_s = (w_s * s64).sum(axis=1)
    mean_t = w_t @ t64
    ds, dt = s64 - mean_s[:, None], t64[None, :] - mean_t[:, None]
    return (
        mean_s,
        mean_t,
        (w_s * ds * ds).sum(axis=1),
        (w_t * dt * dt).sum(axis=1),
        np.einsum("rj,rji,ri->r", dt, w, ds),
        w,
    )


def _grid(
    lo: FloatArray, hi: FloatArray, along: int, t_lo: float, t_hi: float, across: int
) -> tuple[Float32Array, Float32Array, FloatArray, float]:
    """Cell-centred grid lines per row: ``along`` points over ``[lo, hi]`` (rows × along)
    and ``across`` over ``[t_lo, t_hi]`` (shared by every row); with the spacing along
    (per row) and across (m)."""
    step = (hi - lo) / along
    s = lo[:, None] + step[:, None] * (np.arange(along) + 0.5)[None, :]
    t_step = (t_hi - t_lo) / across
    t = t_lo + t_step * (np.arange(across) + 0.5)
    return s.astype(np.float32), t.astype(np.float32), step, t_step


def _multimodal(marginal: FloatArray, cfg: BayesConfig) -> BoolArray:
    """Per row of a posterior's marginal along the road (points in order), whether it has
    two separate peaks: the second-highest local maximum at least ``mode_ratio`` of the
    highest and ``mode_gap`` points from it, and the lowest point between them below half
    the lower."""
    inner = marginal[:, 1:-1]
    peaks = np.zeros(marginal.shape, dtype=bool)
    peaks[:, 1:-1] = (inner > marginal[:, :-2]) & (inner >= marginal[:, 2:])
    peaks[:, 0] = marginal[:, 0] > marginal[:, 1]
    peaks[:, -1] = marginal[:, -1] > marginal[:, -2]
    out = np.zeros(len(marginal), dtype=bool)
    for row in np.flatnonzero(peaks.sum(axis=1) >= 2).tolist():
        values = marginal[row]
        at = np.flatnonzero(peaks[row])
        order = at[np.argsort(values[at])[::-1]]
        first, second = int(order[0]), int(order[1])
        lower = values[second]
        if lower < cfg.mode_ratio * values[first]:
            continue
        lo, hi = min(first, second), max(first, second)
        out[row] = hi - lo >= cfg.mode_gap and values[lo : hi + 1].min() < 0.5 * lower
    return out


def bayes_fixes(
    radio: RadioLikelihood,
    windows: Sequence[WindowReading],
    alive: BoolArray | None = None,
    config: BayesConfig | None = None,
) -> list[BayesEstimate]:
    """The posterior fix of every window (each heard by at least one AP of the road).

    ``alive`` says, per AP index of the road, whether the AP is up (``None``: all are);
    only live APs' silence is weighed. Windows are independent: no state is kept.
    """
    if not windows:
        return []
    if any(not len(w.ap_index) for w in windows):
        raise ValueError("every window must be heard by at least one AP")
    cfg = config or BayesConfig()
    road = radio.road
    live = np.ones(len(road.ap_s), dtype=bool) if alive is None else alive
    layout = radio.layout(windows, live)
    lo = np.maximum(layout.stretch[:, 0] - cfg.margin_m, road.s_min)
    hi = np.minimum(layout.stretch[:, 1] + cfg.margin_m, road.s_max)
    hi = np.maximum(hi, lo + 1e-3)
    s_c, t_c, step_c, t_step = _grid(lo, hi, cfg.coarse_along, road.t_min, road.t_max, cfg.across)
    ll_c = radio.log_likelihood_grid(layout, s_c, t_c)
    mean_s, _mean_t, var_s, _var_t, _cov_st, w_c = _moments(ll_c, s_c, t_c)
    split = _multimodal(w_c.sum(axis=1), cfg)
    half = np.maximum(cfg.fine_sigmas * np.sqrt(var_s), 2.0 * step_c)
    f_lo = np.maximum(mean_s - half, road.s_min)
    f_hi = np.minimum(mean_s + half, road.s_max)
    f_hi = np.maximum(f_hi, f_lo + 1e-3)
    s_f, t_f, step_f, _ = _grid(f_lo, f_hi, cfg.fine_along, road.t_min, road.t_max, cfg.across)
    ll_f = radio.log_likelihood_grid(layout, s_f, t_f)
    mean_s, mean_t, c_ss, c_tt, c_st, _w = _moments(ll_f, s_f, t_f)
    c_ss = c_ss + step_f * step_f / 12.0
    c_tt = c_tt + t_step * t_step / 12.0
    # cov_xy = R·cov_st·Rᵀ with R = [u v].
    (ux, uy), (vx, vy) = road.u, road.v
    xx = ux * ux * c_ss + 2 * ux * vx * c_st + vx * vx * c_tt
    yy = uy * uy * c_ss + 2 * uy * vy * c_st + vy * vy * c_tt
    xy = ux * uy * c_ss + (ux * vy + vx * uy) * c_st + vx * vy * c_tt
    std = np.sqrt(np.maximum(0.0, (xx + yy) / 2.0))
    ox, oy = road.origin
    x = ox + mean_s * ux + mean_t * vx
    y = oy + mean_s * uy + mean_t * vy
    return [
        BayesEstimate(ex, ey, es, et, ((exx, exy), (exy, eyy)), estd, bool(esplit))
        for ex, ey, es, et, exx, exy, eyy, estd, esplit in zip(
            x.tolist(),
            y.tolist(),
            mean_s.tolist(),
            mean_t.tolist(),
            xx.tolist(),
            xy.tolist(),
            yy.tolist(),
            std.tolist(),
            split.tolist(),
            strict=True,
        )
    ]
