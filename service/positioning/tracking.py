"""A road-aware Bayesian tracker: a particle filter per vehicle, batched over vehicles.

Beyond the patent. The patent's fusion decides each window alone; this filter carries a
vehicle's belief from window to window in the road frame (``s`` along the road's heading
from its origin, ``t`` to the left of it, metres) with a motion model for slow road
vehicles, and weighs every window's RSSI readings, and the silence of nearby live APs
that did not hear the vehicle, against it. Pure numerics: numpy, no I/O, time passed in.

State of one particle: ``(s, v, t)``: position along the road (m), signed velocity along
the road's heading (m/s, ``|v| ≤ speed_max_mps``; negative when the vehicle drives
against the heading), position across the road (m, inside the AP corridor).

**What the tracker assumes, and what it does when an assumption fails.**

* *Vehicles move like slow road vehicles, in either direction.* Over ``Δt`` seconds:
  acceleration ``a ~ N(0, accel_sigma²)`` clipped to ``±accel_max``, ``v' = v + a·Δt``;
  ``s' = s + (v + v')/2·Δt`` plus a small random walk (``position_sigma``); ``t`` a slow
  random walk (``lateral_sigma``: vehicles keep to their lane; the walk is calm because
  across the road the readings tell little, and a wider walk would only widen the belief
  there; it follows a lane change a second or two late). Three
  regimes are mixed in. A *stop*: a particle whose velocity changes sign, or falls below
  ``stop_speed_mps``, stops with probability ``stop_probability``; a stopped particle
  pulls away, in either direction, after an exponential time of mean ``stop_mean_s`` plus
  the time the vehicle has already stood (traffic stops are short, a vehicle that has
  stood a while is likely parked): this is how a stop-and-reverse is represented. A
  *U-turn*: a particle whose velocity passes through zero without stopping has turned
  round, and a U-turn crosses the road, so its ``t`` is mirrored about the corridor's
  centre line (where the road is too narrow to turn, or the
  vehicle reversed in gear, the readings soon favour the particles that stopped instead).
  A *manoeuvre*: at rate ``1/manoeuvre_mean_s`` a particle's velocity is drawn afresh in
  ``±init_speed_max`` (sudden changes the random-walk acceleration follows too slowly).
* *The vehicle stays on the road.* The belief lives in ``[s_min, s_max] × [t_min, t_max]``,
  the AP extent plus its approach zones. A particle that would leave it along the road is
  reflected at the end, its velocity reversed and, like any U-turn's, its ``t`` mirrored
  about the corridor's centre line (a vehicle at the end of the road turns round or
  leaves, and a vehicle that left is no longer heard; past the last APs the readings
  barely tell the two sides of the road apart, so the crossing has to come from the
  motion model); across the road it is reflected at the corridor's edge. So the cloud
  never piles up on the boundary.
* *Readings follow the road's radio model, but not always.* Per AP that heard the vehicle
  (its ``max_heard`` strongest), the mean RSSI of its ``n`` samples (dBm) is
  ``r ~ N(μ(d), σ²/n + (systematic_fraction·σ)² + systematic_min²)`` with
  ``μ(d) = A − 10·λ·log10 d``; the last terms are the part of the error that more samples
  do not remove (what calibration leaves unexplained). Bodies, trucks and walls add losses
  of tens of dB now and then, so with probability ``outlier_probability`` a reading is
  instead ``μ(d) − L + N(0, σ²/n + …)`` with the extra loss ``L`` uniform in
  ``[0, outlier_loss_max_db]``: a reading far weaker than expected costs a bounded
  amount, one far stronger costs as much as under the Gaussian (no obstacle amplifies).
  The plain mean is used rather than the Gaussian filter, whose output sits about +0.70σ
  above the mean and would read as a range error.
* *Silence is evidence only where an AP is alive.* For the ``max_silent`` APs nearest the
  strongest heard AP that did not hear the vehicle and are alive (the caller says which
  are: an AP that delivered nothing for a while is down, and its silence says nothing),
  the per-window detection probability ``P(d)`` enters (heard: ``log P(d)``; silent:
  ``log(1 − P(d))``). ``P(d)`` is a :class:`DetectionModel` learnt from the data.
  A window in which no AP heard the vehicle is a prediction only: silence everywhere
  mostly means the vehicle sent no frame, which says nothing about where it is.
* *The belief may be wrong.* Each heard window's prior is a mixture: the predicted belief
  with weight ``1 − reseed_probability`` and, with weight ``reseed_probability``, a broad
  cloud drawn from the window's own evidence (half along the stretch of the heard APs,
  half around the hint, the patent fix). The posterior weight of the broad part is
  ``ε·m_e / ((1 − ε)·m_b + ε·m_e)``, with ``m_b`` and ``m_e`` the marginal likelihoods of
  the window under each, estimated from the particles (``m_e`` first from
  ``reseed_probe`` particles, then, where it matters, from a full cloud). When it exceeds
  ``reseed_min_share`` the cloud is resampled from both parts: a belief contradicted by
  the evidence (every AP that hears the vehicle far from it, a missed U-turn) is re-seeded
  from the window within one or two windows, and while both parts hold weight the
  covariance is wide, as it should be.

* *The caller's path-loss exponent may lag the channel.* ``A`` (with each AP's gain
  offset), ``λ`` and ``σ`` come from the caller (the engine fits them from the road's
  AP-to-AP samples, without the filter's bias, at each calibration round), but the
  channel's exponent drifts (weather, foliage, traffic) between and during the rounds.
  Inside the AP extent that hardly matters: APs on both sides along the road bracket the
  vehicle. Past the last APs every range errs the same way and the along-road position
  rests on them alone (an exponent 0.15 too high, as the calibration lags the drift of
  the ``default`` scenario by, puts a vehicle 18 m past the last APs 2.5 m too near
  them). So the tracker learns the exponent from its own windows that are well localised
  (``std_m ≤ 2`` m) more than 10 m inside the AP extent: per reading, ``r − A =
  λ·(−10·log10 d)`` plus noise, with ``d`` the distance from the estimate; the sums
  decay over ``exponent_memory_s``, and the caller's exponent is the prior, worth
  ``exponent_prior_readings`` readings (while fewer are in memory, as on a road without
  traffic, the calibration dominates; a new calibration becomes the prior, and what was
  learnt carries over).
  The likelihood's exponent is the caller's plus one shift for every AP (moved when it
  changed by 0.005), reported as :attr:`ParticleTracker.exponent_shift`: a large shift
  says the calibration is stale or the channel model does not fit. Readings more than
  2.5σ weaker than the model (an obstacle's loss) are not learnt from.

Output per vehicle and window: the weighted mean position (site frame and road frame),
the speed (weighted median of ``|v|``, m/s, never negative), the heading of travel (the
road's heading, or that plus π while the vehicle drives against it; held while it
stands), the 2 × 2 position covariance (site frame, m²) and ``std_m = sqrt(trace(cov)/2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from itertools import chain

import numpy as np
import numpy.typing as npt

from service.positioning.radio import (
    DetectionModel,
    Layout,
    RadioLikelihood,
    ReadingModel,
    RoadModel,
    WindowReading,
    reading_log_likelihood,
)

__all__ = [
    "DetectionModel",
    "ParticleTracker",
    "RoadModel",
    "TrackEstimate",
    "TrackerConfig",
    "WindowReading",
    "reading_log_likelihood",
]

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

_S, _V, _T = 0, 1, 2
"""Rows of a particle state stack: along, velocity along, across."""
_MOVING_MPS = 0.3
"""A track whose reported speed reaches this (m/s) takes the direction of its cloud."""


def _weighted_median(values: Float32Array, weights: Float32Array) -> FloatArray:
    """Per row, the value at which the cumulative weight reaches one half (``values``
    ≥ 0).

    The speed is reported this way: a stopped vehicle's cloud has most of its weight at
    0, which a mean of ``|v|`` would show as creeping.

    Sorted as one int64 key per particle, the value's float32 bits (which order as
    integers for values ≥ 0) above the particle's column: ``sort`` is several times
    faster than ``argsort``, and ties (which hold one value) fall in column order.
    """
    rows, n = values.shape
    # Negative values' bits would order wrongly: the caller passes speeds, |v|.
    shift = max(n - 1, 1).bit_length()
    keys = values.view(np.int32).astype(np.int64)
    keys <<= shift
    keys += np.arange(n, dtype=np.int64)
    keys.sort(axis=1)
    keys &= (1 << shift) - 1
    keys += (np.arange(rows, dtype=np.int64) * n)[:, None]
    cumulative = np.take(weights, keys).cumsum(axis=1)
    half = (cumulative < 0.5 * cumulative[:, -1:]).sum(axis=1)
    chosen = keys[np.arange(rows), np.minimum(half, n - 1)]
    median: FloatArray = np.take(values, chosen).astype(np.float64)
    return median


def _logsumexp(values: Float32Array) -> Float32Array:
    """``log Σ exp`` along the last axis, stable; ``-inf`` for rows of ``-inf``. In
    float32, like the weights: after the shift by the maximum nothing needs more."""
    top = values.max(axis=-1, keepdims=True)
    safe = np.where(np.isfinite(top), top, np.float32(0.0))
    result: Float32Array = np.log(np.exp(values - safe).sum(axis=-1)) + safe[..., 0]
    return result


def _reflect(
    x: Float32Array, velocity: Float32Array | None, lo: np.float32, hi: np.float32
) -> tuple[Float32Array, Float32Array | None]:
    """Keep ``x`` in ``[lo, hi]``: reflect what left at the edge it crossed, reversing its
    ``velocity`` (if given); clip what a long step carried past the other edge too. In
    place."""
    if x.min() >= lo and x.max() <= hi:
        return x, velocity
    low, high = x < lo, x > hi
    x[low] = 2 * lo - x[low]
    x[high] = 2 * hi - x[high]
    if velocity is not None:
        outside = low | high
        velocity[outside] = -velocity[outside]
    np.clip(x, lo, hi, out=x)
    return x, velocity


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Parameters of the motion model, the readings and the filter (units in the names)."""

    particles: int = 160
    speed_max_mps: float = 12.0
    accel_sigma_mps2: float = 1.5
    accel_max_mps2: float = 3.0
    lateral_sigma_mps: float = 0.15
    """Random walk of ``t`` (m/√s)."""
    init_speed_max_mps: float = 8.0
    """New particles (a new track, a manoeuvre, a re-seed) take a velocity uniform in
    ``±`` this (m/s)."""
    init_spread_m: float = 10.0
    stop_speed_mps: float = 0.3
    """A particle slower than this (m/s) after a step may stop (see ``stop_probability``)."""
    stop_probability: float = 0.2
    """Probability that a particle whose velocity changed sign or fell below
    ``stop_speed_mps`` stops there: vehicles brake to a standstill more often than they
    drive through zero speed."""
    stop_mean_s: float = 8.0
    """Mean time a stopped particle stays stopped (s, exponential), when the vehicle has
    just stopped; after standing for τ seconds, ``stop_mean_s + τ``: traffic stops are
    short, and a vehicle that has stood a while is likely parked."""
    manoeuvre_mean_s: float = 40.0
    """Mean time between velocity redraws of a particle (s): U-turns and sudden changes
    that a random-walk acceleration follows too slowly."""
    resample_fraction: float = 0.5
    roughen_s_m: float = 0.3
    roughen_t_m: float = 0.1
    roughen_v_mps: float = 0.1
    position_sigma_mps: float = 0.2
    """Random walk of ``s`` besides the speed (m/√s): a stopped vehicle's belief does not
    shrink below what the radio can tell (rolling forward, edging in a queue)."""
    systematic_fraction: float = 0.2
    """RSSI error per reading that more samples do not reduce, as a fraction of σ: what
    the calibration's λ and offsets leave unexplained (their errors grow with σ)."""
    systematic_min_db: float = 0.5
    """The part of that error that does not shrink with σ (dB): whole-dB readings, and a
    λ that follows a drifting channel a calibration window late."""
    outlier_probability: float = 0.05
    """Prior probability that a reading carries an extra loss (blockage, multipath)."""
    outlier_loss_max_db: float = 30.0
    """Largest extra loss of such a reading (dB); the loss is uniform up to it."""
    reseed_probability: float = 0.02
    """Prior probability, per heard window, that the belief no longer holds the vehicle."""
    reseed_min_share: float = 0.1
    """Posterior share of the evidence's cloud above which the belief is re-seeded."""
    reseed_probe: int = 16
    """Particles of the evidence's cloud that test every heard window (the full cloud is
    drawn only where they say it matters)."""
    reseed_margin_m: float = 30.0
    """The evidence's cloud covers the heard APs' stretch of road plus this (m)."""
    detection_range_m: float = 60.0
    max_heard: int = 10
    max_silent: int = 6
    seed: int = 0
    exponent_memory_s: float = 15.0
    """Memory (s, exponential) of the path-loss exponent learnt from the tracker's own
    well-localised windows (see the module docstring)."""
    exponent_prior_readings: float = 100.0
    """Weight of the caller's (calibrated) exponent against the learnt one, in readings
    of a typical distance (about 30 m): with fewer learnt readings than this in memory the
    calibrated exponent dominates."""

    def reading_model(self) -> ReadingModel:
        """The reading model these parameters describe (validated there too)."""
        return ReadingModel(
            systematic_fraction=self.systematic_fraction,
            systematic_min_db=self.systematic_min_db,
            outlier_probability=self.outlier_probability,
            outlier_loss_max_db=self.outlier_loss_max_db,
            detection_range_m=self.detection_range_m,
            max_heard=self.max_heard,
            max_silent=self.max_silent,
        )

    def __post_init__(self) -> None:
        if self.particles < 8:
            raise ValueError(f"particles must be at least 8, got {self.particles!r}")
        for name in (
            "speed_max_mps",
            "accel_sigma_mps2",
            "accel_max_mps2",
            "lateral_sigma_mps",
            "init_speed_max_mps",
            "stop_mean_s",
            "manoeuvre_mean_s",
            "outlier_loss_max_db",
            "reseed_margin_m",
            "detection_range_m",
            "exponent_memory_s",
            "exponent_prior_readings",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not 0.0 < self.resample_fraction <= 1.0:
            raise ValueError(f"resample_fraction must be in (0, 1], got {self.resample_fraction!r}")
        for name in ("stop_probability", "outlier_probability", "reseed_min_share"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        if not 0.0 < self.reseed_probability < 1.0:
            raise ValueError(
                f"reseed_probability must be in (0, 1), got {self.reseed_probability!r}"
            )
        if self.max_heard < 1 or self.max_silent < 0 or self.reseed_probe < 1:
            raise ValueError(
                f"max_heard and reseed_probe must be at least 1 and max_silent at least 0, "
                f"got {self.max_heard!r}, {self.reseed_probe!r} and {self.max_silent!r}"
            )


@dataclass(frozen=True, slots=True)
class TrackEstimate:
    """The filter's belief after one window (site and road frame, m; speed m/s ≥ 0).

    ``heading`` is the direction of travel (rad, counter-clockwise from site +x): the
    road's heading, or that plus π (wrapped to (−π, π]) while the vehicle drives against
    it. ``cov`` is the site-frame position covariance ``((xx, xy), (xy, yy))`` in m²;
    ``std_m = sqrt(trace(cov)/2)``; ``predicted`` is true when no AP heard the vehicle.
    """

    x: float
    y: float
    s: float
    t: float
    speed: float
    heading: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    std_m: float
    predicted: bool
    lat: float | None = None
    """WGS84 latitude of ``(x, y)`` (degrees) when the site is anchored (set by the
    engine's consumers, never by the tracker, which knows only the site frame)."""
    lon: float | None = None
    """WGS84 longitude of ``(x, y)`` (degrees), with ``lat``."""


class ParticleTracker:
    """Tracks of one road's vehicles, stepped a window at a time, batched over vehicles.

    Deterministic: the random stream depends only on ``config.seed`` and the order of
    calls. ``step`` takes the windows of many vehicles at once (the engine closes all
    windows of one index together) so numpy's per-call cost is paid once per batch; the
    particles of all tracks live in shared arrays, one row per track.
    """

    def __init__(
        self,
        road: RoadModel,
        config: TrackerConfig | None = None,
        detection: DetectionModel | None = None,
    ) -> None:
        self.config = config or TrackerConfig()
        self.radio = RadioLikelihood(road, self.config.reading_model(), detection)
        """The road's radio likelihood (shared detection model: ``detection``)."""
        self._rng = np.random.default_rng(self.config.seed)
        self._slot: dict[str, int] = {}
        self._free: list[int] = []
        n = self.config.particles
        # Particles in float32: half the memory traffic, and centimetres to 100 km. One
        # stack (s, v, t) × tracks × particles, so that resampling moves all at once.
        self._state: Float32Array = np.zeros((3, 0, n), dtype=np.float32)
        self._logw: Float32Array = np.zeros((0, n), dtype=np.float32)
        self._ts = np.zeros(0)
        self._direction = np.zeros(0, dtype=np.int8)
        """Per row, the last direction of travel seen (+1 along the heading, −1 against)."""
        self._standing = np.zeros(0)
        """Per row, how long the track has been reported standing (s)."""
        self.reseeds = 0
        """Heard windows in which the belief was re-seeded from the evidence."""
        self._calibrated = self.radio.road
        """The road as the caller gave it; the likelihood's is this with the learnt exponent."""
        self._exponent_sums = np.zeros(2)
        """Decayed sums over the learnt readings of x² and x·y (see ``_learn_exponent``)."""
        self._exponent_ts = -math.inf

    @property
    def road(self) -> RoadModel:
        return self.radio.road

    @property
    def detection(self) -> DetectionModel:
        """The road's detection model, learnt from well-localised estimates."""
        return self.radio.detection

    def set_road(self, road: RoadModel) -> None:
        """New AP positions or radio parameters (a registry change, a calibration). The
        exponent learnt so far carries over; the new one is its prior from now on."""
        self._calibrated = road
        self._apply_exponent(force=True)

    @property
    def exponent_shift(self) -> float:
        """The exponent the likelihood uses minus the caller's (calibrated) one, mean over
        the APs: how far the channel has drifted since its calibration, as the tracks
        see it (0 until well-localised windows have been learnt from)."""
        return float(np.mean(self.radio.road.lam - self._calibrated.lam))

    def _apply_exponent(self, force: bool = False) -> None:
        """Give the likelihood the learnt exponent (when it moved by more than 0.005, or
        ``force``): the posterior mean of λ in ``y = λ·x + noise`` with the calibrated
        mean λ as a prior worth ``exponent_prior_readings`` readings at x² = 150 (about
        30 m)."""
        base = self._calibrated
        sxx, sxy = self._exponent_sums.tolist()
        lam0 = float(np.mean(base.lam))
        k = self.config.exponent_prior_readings * 150.0
        shift = (sxy + k * lam0) / (sxx + k) - lam0
        if force or abs(shift - self.exponent_shift) > 0.005:
            self.radio.set_road(replace(base, lam=base.lam + shift))

    def _learn_exponent(
        self,
        readings: list[WindowReading],
        rows: IntArray,
        mean_s: FloatArray,
        mean_t: FloatArray,
        std: FloatArray,
        ts: float,
    ) -> None:
        """Learn the path-loss exponent from this step's well-localised heard windows.

        Only windows whose estimate is within 2 m (``std_m``) and more than 10 m inside
        the AP extent count: there APs on both sides along the road bracket the vehicle,
        so its position hardly depends on λ. Per reading at a distance ``d ≥ 5`` m from
        the estimate, ``x = −10·log10 d`` and ``y = r − A`` (dB), so that ``y = λ·x`` plus
        noise; readings more than 2.5σ weaker than the model (an obstacle's loss) are left
        out. The sums decay with ``exponent_memory_s`` (``ts``: the step's time, s).
        """
        road, base = self.road, self._calibrated
        elapsed = max(ts - self._exponent_ts, 0.0)
        self._exponent_ts = max(ts, self._exponent_ts)
        self._exponent_sums *= math.exp(-elapsed / self.config.exponent_memory_s)
        inside = (mean_s[rows] > road.ap_s.min() + 10.0) & (mean_s[rows] < road.ap_s.max() - 10.0)
        good = rows[(std[rows] <= 2.0) & inside].tolist()
        if good:
            counts = [len(readings[r].ap_index) for r in good]
            total = sum(counts)
            flat = chain.from_iterable
            ap = np.fromiter(flat(readings[r].ap_index for r in good), np.intp, total)
            rssi = np.fromiter(flat(readings[r].rssi_dbm for r in good), np.float64, total)
            d = np.hypot(
                road.ap_s[ap] - np.repeat(mean_s[good], counts),
                road.ap_t[ap] - np.repeat(mean_t[good], counts),
            )
            x = -10.0 * np.log10(np.maximum(d, 5.0))
            y = rssi - base.a_dbm[ap]
            use = (d >= 5.0) & (y - road.lam[ap] * x > -2.5 * road.sigma_db[ap])
            x, y = x[use], y[use]
            self._exponent_sums += ((x * x).sum(), (x * y).sum())
        self._apply_exponent()

    def __contains__(self, key: str) -> bool:
        return key in self._slot

    def __len__(self) -> int:
        return len(self._slot)

    def forget(self, key: str) -> None:
        """Drop a vehicle's track (idle too long)."""
        slot = self._slot.pop(key, None)
        if slot is not None:
            self._free.append(slot)

    def step(
        self, windows: dict[str, WindowReading], alive: BoolArray | None = None
    ) -> dict[str, TrackEstimate]:
        """Advance every listed vehicle's track to its window and weigh its readings.

        ``alive`` says, per AP index of the road, whether the AP is up (``None``: all
        are); only live APs' silence is weighed. Vehicles without a track get a new one.
        Returns the estimate per vehicle.
        """
        if not windows:
            return {}
        cfg, road = self.config, self.road
        keys = list(windows)
        new = [k for k in keys if k not in self._slot]
        if new:
            self._start(new, windows)
        readings = [windows[k] for k in keys]
        slots = np.array([self._slot[k] for k in keys], dtype=np.intp)
        ts = np.array([w.ts for w in readings])
        dt = np.maximum(ts - self._ts[slots], 0.0)
        state = self._predict(
            self._state[:, slots], dt.astype(np.float32)[:, None], self._standing[slots]
        )
        logw = self._logw[slots]
        logw -= logw.max(axis=1, keepdims=True)
        heard_any = np.array([len(w.ap_index) > 0 for w in readings])
        rows = np.flatnonzero(heard_any)
        if len(rows):
            live = np.ones(len(road.ap_s), dtype=bool) if alive is None else alive
            heard_windows = [readings[r] for r in rows]
            layout = self.radio.layout(heard_windows, live)
            ll = self.radio.log_likelihood(layout, state[_S, rows], state[_T, rows])
            prior = logw[rows]
            prior -= _logsumexp(prior)[:, None]
            reseed = self._contradicted(layout, heard_windows, prior, ll)
            keep = np.ones(len(rows), dtype=bool)
            if len(reseed):
                keep[reseed] = False
                picked = rows[reseed]
                state[:, picked] = self._reseed(
                    layout, heard_windows, reseed, state[:, picked], prior[reseed] + ll[reseed]
                )
                logw[picked] = 0.0
                self.reseeds += len(reseed)
            logw[rows[keep]] += ll[keep]
        logw -= logw.max(axis=1, keepdims=True)
        w = np.exp(logw)
        w /= w.sum(axis=1, keepdims=True)
        s, v, t = state[_S], state[_V], state[_T]
        mean_s32 = (w * s).sum(axis=1)
        mean_t32 = (w * t).sum(axis=1)
        ds, dtt = s - mean_s32[:, None], t - mean_t32[:, None]
        mean_s = mean_s32.astype(np.float64)
        mean_t = mean_t32.astype(np.float64)
        speed = _weighted_median(np.abs(v), w)
        forward = (w * (v > 0)).sum(axis=1)
        backward = (w * (v < 0)).sum(axis=1)
        direction = self._direction[slots]
        moving = speed >= _MOVING_MPS
        direction = np.where(moving & (forward > backward), 1, direction)
        direction = np.where(moving & (backward > forward), -1, direction).astype(np.int8)
        self._direction[slots] = direction
        self._standing[slots] = np.where(moving, 0.0, self._standing[slots] + dt)
        c_ss = (w * ds * ds).sum(axis=1).astype(np.float64)
        c_tt = (w * dtt * dtt).sum(axis=1).astype(np.float64)
        c_st = (w * ds * dtt).sum(axis=1).astype(np.float64)
        ess = 1.0 / (w * w).sum(axis=1)
        resample = np.flatnonzero(ess < cfg.resample_fraction * cfg.particles)
        if len(resample):
            state[:, resample] = self._resample(w[resample], state[:, resample])
            logw[resample] = 0.0
        self._state[:, slots] = state
        self._logw[slots] = logw
        self._ts[slots] = np.maximum(self._ts[slots], ts)
        # cov_xy = R·cov_st·Rᵀ with R = [u v].
        (ux, uy), (vx, vy) = road.u, road.v
        xx = ux * ux * c_ss + 2 * ux * vx * c_st + vx * vx * c_tt
        yy = uy * uy * c_ss + 2 * uy * vy * c_st + vy * vy * c_tt
        xy = ux * uy * c_ss + (ux * vy + vx * uy) * c_st + vx * vy * c_tt
        std = np.sqrt(np.maximum(0.0, (xx + yy) / 2.0))
        ox, oy = road.origin
        x = ox + mean_s * ux + mean_t * vx
        y = oy + mean_s * uy + mean_t * vy
        along = math.atan2(uy, ux)
        against = along - math.pi if along > 0.0 else along + math.pi  # in (−π, π]
        estimates = {
            key: TrackEstimate(
                x=ex,
                y=ey,
                s=es,
                t=et,
                speed=ev,
                heading=against if ed < 0 else along,
                cov=((exx, exy), (exy, eyy)),
                std_m=estd,
                predicted=not heard,
            )
            for key, ex, ey, es, et, ev, ed, exx, exy, eyy, estd, heard in zip(
                keys,
                x.tolist(),
                y.tolist(),
                mean_s.tolist(),
                mean_t.tolist(),
                speed.tolist(),
                direction.tolist(),
                xx.tolist(),
                xy.tolist(),
                yy.tolist(),
                std.tolist(),
                heard_any.tolist(),
                strict=True,
            )
        }
        if len(rows):
            self.radio.learn_detection(readings, rows, mean_s, mean_t, std, live)
            self._learn_exponent(readings, rows, mean_s, mean_t, std, float(ts.max()))
        return estimates

    # -- internals -------------------------------------------------------------------

    def _centre(self, window: WindowReading) -> float:
        """Road-frame s (m) the window's evidence points at: the hint, else the strongest
        heard AP, else the middle of the road."""
        road = self.road
        if window.hint is not None:
            return road.to_road(*window.hint)[0]
        if len(window.ap_index):
            strongest = max(range(len(window.rssi_dbm)), key=window.rssi_dbm.__getitem__)
            return float(road.ap_s[window.ap_index[strongest]])
        return 0.5 * (road.s_min + road.s_max)

    def _start(self, keys: list[str], windows: dict[str, WindowReading]) -> None:
        """New tracks: particles around the hint (or the strongest AP heard), across the
        whole corridor's width, at velocities up to ``init_speed_max_mps`` either way."""
        cfg, road, rng = self.config, self.road, self._rng
        n = cfg.particles
        centres = [self._centre(windows[key]) for key in keys]
        count = len(keys)
        while len(self._free) < count:
            self._grow()
        slots = [self._free.pop() for _ in range(count)]
        for key, slot in zip(keys, slots, strict=True):
            self._slot[key] = slot
        rows = np.array(slots, dtype=np.intp)
        centre = np.array(centres, dtype=np.float32)[:, None]
        spread = rng.standard_normal((count, n), dtype=np.float32) * np.float32(cfg.init_spread_m)
        self._state[_S, rows] = np.clip(centre + spread, road.s_min, road.s_max)
        width = road.t_max - road.t_min
        self._state[_T, rows] = road.t_min + rng.random((count, n), dtype=np.float32) * np.float32(
            width
        )
        self._state[_V, rows] = self._fresh_velocity((count, n))
        self._logw[rows] = 0.0
        self._ts[rows] = [windows[k].ts for k in keys]
        self._direction[rows] = 0
        self._standing[rows] = 0.0

    def _fresh_velocity(self, shape: tuple[int, int]) -> Float32Array:
        top = min(self.config.init_speed_max_mps, self.config.speed_max_mps)
        v: Float32Array = (self._rng.random(shape, dtype=np.float32) * 2 - 1) * np.float32(top)
        return v

    def _grow(self) -> None:
        old = len(self._ts)
        size = max(64, 2 * old)
        n = self.config.particles
        state = np.zeros((3, size, n), dtype=np.float32)
        state[:, :old] = self._state
        self._state = state
        logw = np.zeros((size, n), dtype=np.float32)
        logw[:old] = self._logw
        self._logw = logw
        ts = np.zeros(size)
        ts[:old] = self._ts
        self._ts = ts
        direction = np.zeros(size, dtype=np.int8)
        direction[:old] = self._direction
        self._direction = direction
        standing = np.zeros(size)
        standing[:old] = self._standing
        self._standing = standing
        # Pop from the end: the lowest new rows first.
        self._free.extend(range(size - 1, old - 1, -1))

    def _predict(self, state: Float32Array, dt: Float32Array, standing: FloatArray) -> Float32Array:
        """One motion step of ``dt`` seconds (per row, shape (rows, 1)) for every particle
        of ``state`` (3 × rows × particles); ``standing`` is, per row, how long the track
        has been reported standing (s). Returns the new state.

        The regimes (stops, pull-aways, U-turns, manoeuvres) concern few particles at a
        time, so their random draws are made for those particles only.
        """
        cfg, rng = self.config, self._rng
        s, v, t = state
        shape = s.shape
        rows, n = shape
        noise = rng.standard_normal((3, *shape), dtype=np.float32)
        accel = noise[0]
        accel *= np.float32(cfg.accel_sigma_mps2)
        np.clip(accel, -cfg.accel_max_mps2, cfg.accel_max_mps2, out=accel)
        v_new = accel * dt
        v_new += v
        flat_v, flat_new = v.ravel(), v_new.ravel()
        flat_dt = np.broadcast_to(dt, shape).ravel()
        stopped = np.flatnonzero(flat_v == 0.0)
        if len(stopped):
            # A stopped particle pulls away, in either direction, at a rate that falls the
            # longer the vehicle has stood: traffic stops are short, a parked vehicle stays.
            step = flat_dt[stopped]
            stood = np.repeat(standing, n)[stopped]
            stays = rng.random(len(stopped)) < np.exp(-step / (cfg.stop_mean_s + stood))
            sign = np.where(rng.random(len(stopped)) < 0.5, -1.0, 1.0)
            pull = np.abs(accel.ravel()[stopped]) * step * sign
            flat_new[stopped] = np.where(stays, 0.0, pull)
        # A moving particle that slows through zero, or to a crawl, may stop there.
        slowing = np.flatnonzero(
            (flat_new * flat_v <= 0.0) | (np.abs(flat_new) < cfg.stop_speed_mps)
        )
        slowing = slowing[flat_v[slowing] != 0.0]
        turning = np.zeros(0, dtype=np.intp)
        if len(slowing):
            stops = rng.random(len(slowing)) < cfg.stop_probability
            flat_new[slowing[stops]] = 0.0
            # Through zero without stopping: a U-turn, which crosses to the other side.
            rest = slowing[~stops]
            turning = rest[flat_new[rest] * flat_v[rest] < 0.0]
        # Manoeuvres: a fresh velocity now and then (a Poisson count per row).
        counts = rng.poisson(dt[:, 0].astype(np.float64) * n / cfg.manoeuvre_mean_s)
        total = int(counts.sum())
        if total:
            picked = np.repeat(np.arange(rows) * n, counts) + rng.integers(0, n, total)
            flat_new[picked] = self._fresh_velocity((1, total))[0]
        np.clip(v_new, -cfg.speed_max_mps, cfg.speed_max_mps, out=v_new)
        moved = v + v_new
        moved *= np.float32(0.5) * dt
        drift = noise[1]
        drift *= np.float32(cfg.position_sigma_mps) * np.sqrt(dt)
        moved += drift
        moved += s
        lateral = noise[2]
        lateral *= np.float32(cfg.lateral_sigma_mps) * np.sqrt(dt)
        lateral += t
        road = self.road
        # A particle carried past an end of the road is reflected there (below): it turned
        # round at the end, and a U-turn crosses the road.
        beyond = np.flatnonzero(
            (moved.ravel() < np.float32(road.s_min)) | (moved.ravel() > np.float32(road.s_max))
        )
        if len(beyond):
            turning = np.union1d(turning, beyond)
        if len(turning):
            flat_t = lateral.ravel()
            flat_t[turning] = np.float32(road.t_min + road.t_max) - flat_t[turning]
        out = np.empty_like(state)
        out[_S], out[_V] = self._reflect_along(moved, v_new)
        out[_T] = self._reflect_across(lateral)
        return out

    def _reflect_along(self, s: Float32Array, v: Float32Array) -> tuple[Float32Array, Float32Array]:
        """Keep ``s`` inside the road's extent: reflect at its ends, reversing the velocity
        of what was reflected; clip what a long step carried beyond the far end too.
        Changes the arrays in place and returns them."""
        road = self.road
        reflected, velocity = _reflect(s, v, np.float32(road.s_min), np.float32(road.s_max))
        assert velocity is not None
        return reflected, velocity

    def _reflect_across(self, t: Float32Array) -> Float32Array:
        """Keep ``t`` inside the corridor, reflected at its edges (in place)."""
        road = self.road
        return _reflect(t, None, np.float32(road.t_min), np.float32(road.t_max))[0]

    def _evidence_cloud(self, layout: Layout, rows: IntArray, count: int) -> Float32Array:
        """``count`` particles per listed row drawn from the window's own evidence (a state
        stack, 3 × rows × count): half uniform over the heard APs' stretch plus
        ``reseed_margin_m``, half around the hint; across the whole corridor; velocities
        uniform in ``±init_speed_max_mps``."""
        cfg, road, rng = self.config, self.road, self._rng
        shape = (len(rows), count)
        lo = np.maximum(layout.stretch[rows, 0] - cfg.reseed_margin_m, road.s_min)
        hi = np.minimum(layout.stretch[rows, 1] + cfg.reseed_margin_m, road.s_max)
        # Stratified along the stretch: a few particles still cover it evenly.
        strata = (np.arange(count)[None, :] + rng.random(shape)) / count
        uniform = lo[:, None] + strata * (hi - lo)[:, None]
        around = layout.centre[rows][:, None] + rng.standard_normal(shape) * cfg.init_spread_m
        cloud = np.empty((3, *shape), dtype=np.float32)
        cloud[_S] = np.clip(
            np.where(np.arange(count)[None, :] % 2 == 0, uniform, around), road.s_min, road.s_max
        )
        width = road.t_max - road.t_min
        cloud[_T] = road.t_min + rng.random(shape, dtype=np.float32) * np.float32(width)
        cloud[_V] = self._fresh_velocity(shape)
        return cloud

    def _contradicted(
        self,
        layout: Layout,
        windows: list[WindowReading],
        prior: Float32Array,
        ll: Float32Array,
    ) -> IntArray:
        """Rows (of ``layout``) whose posterior gives the evidence's cloud a share above
        ``reseed_min_share``, judged with ``reseed_probe`` particles of that cloud;
        ``prior`` holds the belief's normalised log-weights."""
        cfg = self.config
        rows = np.arange(len(windows))
        cloud = self._evidence_cloud(layout, rows, cfg.reseed_probe)
        log_me = _logsumexp(self.radio.log_likelihood(layout, cloud[_S], cloud[_T])).astype(
            np.float64
        ) - math.log(cfg.reseed_probe)
        log_mb = _logsumexp(prior + ll).astype(np.float64)
        eps = cfg.reseed_probability
        evidence = math.log(eps) + log_me
        share = evidence - np.logaddexp(math.log1p(-eps) + log_mb, evidence)
        contradicted: IntArray = np.flatnonzero(share > math.log(max(cfg.reseed_min_share, 1e-300)))
        return contradicted

    def _reseed(
        self,
        layout: Layout,
        windows: list[WindowReading],
        rows: IntArray,
        belief: Float32Array,
        posterior: Float32Array,
    ) -> Float32Array:
        """The posterior of the mixture prior, as a resampled cloud: the belief's particles
        (a state stack; log-weights ``posterior``: normalised prior plus likelihood) with
        weight ``1 − ε``, and a full cloud of the evidence's particles, weighed by their
        likelihood, with weight ``ε``."""
        cfg = self.config
        n = cfg.particles
        cloud = self._evidence_cloud(layout, rows, n)
        e_ll = self.radio.log_likelihood(layout.rows(rows), cloud[_S], cloud[_T])
        eps = cfg.reseed_probability
        weights = np.concatenate(
            [posterior + math.log1p(-eps), e_ll.astype(np.float64) + math.log(eps) - math.log(n)],
            axis=1,
        )
        weights -= weights.max(axis=1, keepdims=True)
        w = np.exp(weights)
        w /= w.sum(axis=1, keepdims=True)
        return self._resample(w.astype(np.float32), np.concatenate([belief, cloud], axis=2), n)

    def _resample(self, w: Float32Array, state: Float32Array, n: int | None = None) -> Float32Array:
        """Systematic resampling of each row of ``state`` (3 × rows × size) to ``n``
        particles (default: as many as it has), then a small roughening jitter.

        With points ``(k + u)/n`` and cumulative weights C, particle j is drawn
        ``ceil(n·C_j − u) − ceil(n·C_{j−1} − u)`` times: counts, then one ``repeat`` over all
        rows, in linear time.
        """
        cfg, rng = self.config, self._rng
        rows, size = w.shape
        n = size if n is None else n
        cumulative = np.cumsum(w, axis=1, dtype=np.float64)
        cumulative /= cumulative[:, -1:]
        u = rng.uniform(0.0, 1.0, (rows, 1))
        edges = np.ceil(n * cumulative - u).astype(np.intp)
        edges[:, -1] = n
        counts = np.diff(edges, axis=1, prepend=0)
        pick = np.repeat(np.arange(rows * size), counts.ravel())
        picked = np.take(state.reshape(3, rows * size), pick, axis=1).reshape(3, rows, n)
        jitter = rng.standard_normal((3, rows, n), dtype=np.float32)
        jitter *= np.array([cfg.roughen_s_m, cfg.roughen_v_mps, cfg.roughen_t_m], dtype=np.float32)[
            :, None, None
        ]
        # Stopped particles stay stopped: roughening them would undo the stop.
        jitter[_V][picked[_V] == 0.0] = 0.0
        picked += jitter
        np.clip(picked[_V], -cfg.speed_max_mps, cfg.speed_max_mps, out=picked[_V])
        self._reflect_along(picked[_S], picked[_V])
        self._reflect_across(picked[_T])
        return picked
