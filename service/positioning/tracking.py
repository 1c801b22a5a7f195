"""A road-aware Bayesian tracker: a particle filter per vehicle, batched over vehicles.

Beyond the patent. The patent's fusion decides each window alone; this filter carries a
vehicle's belief from window to window in the road frame (``s`` along the road from its
origin, ``t`` across it, metres) with a motion model for slow road vehicles, and weighs
every window's RSSI readings, and the silence of nearby APs that did not hear the
vehicle, against it. Pure numerics: numpy, no I/O, time passed in.

State of one particle: ``(s, v, t)``: position along the road (m), speed along the
travel direction (m/s, ``0 ≤ v ≤ speed_max_mps``: roads here are one-way, stops allowed),
position across the road (m, inside the AP corridor).

Motion over ``Δt`` seconds: acceleration ``a ~ N(0, accel_sigma²)`` clipped to
``±accel_max``; ``v' = clip(v + a·Δt, 0, v_max)``; ``s' = s + (v + v')/2·Δt`` plus a small
random walk (``position_sigma``); ``t' = t + N(0, lateral_sigma²·Δt)``, kept inside the
corridor. With ``v`` clipped at 0 a decelerating vehicle's particles gather at standstill,
so stops are represented (the reported speed is the weighted median, 0 when stopped).

Measurement of one window: per AP that heard the vehicle (its ``max_heard`` strongest),
the mean RSSI of its ``n`` samples (dBm) with
``r ~ N(A − 10·λ·log10 d, σ²/n + (systematic_fraction·σ)² + systematic_min²)``: the last
terms are the part of the error that more samples do not remove (what calibration leaves
unexplained). And for
every AP that heard it and the ``max_silent`` nearest that did not, the per-window
detection probability ``P(d)`` (heard: ``log P(d)``; silent: ``log(1 − P(d))``). The plain
mean is used rather than the Gaussian filter, whose output sits about +0.70σ above the
mean and would read as a range error. ``A`` (with each AP's gain offset), ``λ`` and ``σ``
come from the caller (the engine fits them from the road's AP-to-AP samples, without the
filter's bias); ``P(d)`` is a :class:`DetectionModel` estimated from the data as tracks
accumulate.

A window in which no AP heard the vehicle is a prediction only: silence everywhere mostly
means the vehicle sent no frame, which says nothing about where it is.

Output per vehicle and window: the weighted mean position (site frame and road frame),
speed, the 2 × 2 position covariance (site frame, m²) and ``std_m = sqrt(trace(cov)/2)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

_L0 = -1.0
"""Lower edge of the tables over ``L = log10(d²)``: d = 0.32 m."""
_DL = 0.01
"""Bin width of those tables: 1.2% in distance."""
_BINS = 560
"""Up to L = 4.6, d = 200 m; farther distances use the last bin."""
_CHUNK = 32
"""Vehicles per chunk of the likelihood: keeps its arrays in cache."""
_L_FLOOR = 2.0 * math.log10(0.5)
"""``L`` of the minimum distance (0.5 m): nearer particles count as that far."""


def _log_d2(
    s: Float32Array, t: Float32Array, ap_s: Float32Array, ap_t: Float32Array
) -> Float32Array:
    """``L = log10(d²)`` between broadcast particle and AP positions, at least _L_FLOOR."""
    ds = s - ap_s
    dt = t - ap_t
    lg: Float32Array = np.maximum(np.log10(ds * ds + dt * dt), np.float32(_L_FLOOR))
    return lg


def _bins(lg: Float32Array) -> npt.NDArray[np.int32]:
    """Table bin of each ``L``; beyond the last bin, the last."""
    bins: npt.NDArray[np.int32] = np.minimum(
        ((lg - np.float32(_L0)) * np.float32(1.0 / _DL)).astype(np.int32), _BINS - 1
    )
    return bins


def _weighted_median(values: Float32Array, weights: Float32Array) -> FloatArray:
    """Per row, the value at which the cumulative weight reaches one half.

    The speed is reported this way: its particles are clipped at 0, so a mean would show
    a stopped vehicle creeping forward; more than half of them at 0 reads as stopped.
    """
    order = np.argsort(values, axis=1)
    cumulative = np.cumsum(np.take_along_axis(weights, order, axis=1), axis=1)
    half = (cumulative < 0.5 * cumulative[:, -1:]).sum(axis=1)
    chosen = np.take_along_axis(order, np.minimum(half, values.shape[1] - 1)[:, None], axis=1)
    median: FloatArray = np.take_along_axis(values, chosen, axis=1)[:, 0].astype(np.float64)
    return median


def _strongest(window: WindowReading, limit: int) -> list[tuple[int, float, int]]:
    """The window's ``limit`` strongest readings as (AP index, RSSI, samples)."""
    readings = list(zip(window.ap_index, window.rssi_dbm, window.samples, strict=True))
    if len(readings) > limit:
        readings.sort(key=lambda item: -item[1])
        del readings[limit:]
    return readings


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Parameters of the motion model and of the filter (units in the names)."""

    particles: int = 160
    speed_max_mps: float = 12.0
    accel_sigma_mps2: float = 1.5
    accel_max_mps2: float = 3.0
    lateral_sigma_mps: float = 0.6
    init_speed_mps: float = 4.0
    init_spread_m: float = 10.0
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
    detection_range_m: float = 60.0
    max_heard: int = 10
    max_silent: int = 6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.particles < 8:
            raise ValueError(f"particles must be at least 8, got {self.particles!r}")
        for name in (
            "speed_max_mps",
            "accel_sigma_mps2",
            "accel_max_mps2",
            "lateral_sigma_mps",
            "detection_range_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not 0.0 < self.resample_fraction <= 1.0:
            raise ValueError(f"resample_fraction must be in (0, 1], got {self.resample_fraction!r}")
        if self.max_heard < 1 or self.max_silent < 0:
            raise ValueError(
                f"max_heard must be at least 1 and max_silent at least 0, got "
                f"{self.max_heard!r} and {self.max_silent!r}"
            )


@dataclass
class DetectionModel:
    """Per-window probability that an AP at distance d hears a vehicle that transmitted.

    A histogram over distance bins of ``bin_m`` metres, estimated from the data: each
    update counts, for every AP within range of a well-localised track, whether it heard
    the vehicle. Each bin starts from ``prior_weight`` pseudo-observations of ``prior``
    (a weak start, soon outweighed by data). The rates are made non-increasing with
    distance (weighted pool-adjacent-violators: hearing never gets likelier farther
    away), which keeps the noise of sparse bins and of imperfect position estimates from
    carving false edges; they are kept inside ``[floor, 1 − floor]`` so that no single
    reading is ever impossible.
    """

    bin_m: float = 2.0
    max_m: float = 200.0
    prior: float = 0.5
    prior_weight: float = 2.0
    floor: float = 0.05
    heard: FloatArray = field(init=False)
    total: FloatArray = field(init=False)
    _rates: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        bins = math.ceil(self.max_m / self.bin_m)
        self.heard = np.full(bins, self.prior * self.prior_weight)
        self.total = np.full(bins, self.prior_weight)
        self._rates = np.full(bins, self.prior)

    def probability(self, distance_m: FloatArray) -> FloatArray:
        """``P(heard | d)`` for an array of distances (m)."""
        index = np.minimum((distance_m / self.bin_m).astype(np.intp), len(self.total) - 1)
        p: FloatArray = self._rates[index]
        return p

    def observe(self, distance_m: FloatArray, heard: BoolArray) -> None:
        """Count opportunities at ``distance_m`` (m) and which of them were heard."""
        index = np.minimum((distance_m / self.bin_m).astype(np.intp), len(self.total) - 1)
        np.add.at(self.total, index, 1.0)
        np.add.at(self.heard, index, heard.astype(np.float64))
        self._rates = np.clip(
            _non_increasing(self.heard / self.total, self.total), self.floor, 1.0 - self.floor
        )


def _non_increasing(values: FloatArray, weights: FloatArray) -> FloatArray:
    """The weighted least-squares non-increasing fit of ``values`` (pool adjacent
    violators)."""
    means: list[float] = []
    sizes: list[float] = []
    counts: list[int] = []
    for value, weight in zip(values.tolist(), weights.tolist(), strict=True):
        means.append(value)
        sizes.append(weight)
        counts.append(1)
        while len(means) > 1 and means[-2] < means[-1]:
            weight_sum = sizes[-2] + sizes[-1]
            merged = (means[-2] * sizes[-2] + means[-1] * sizes[-1]) / weight_sum
            count = counts[-2] + counts[-1]
            del means[-1], sizes[-1], counts[-1]
            means[-1], sizes[-1], counts[-1] = merged, weight_sum, count
    fitted: FloatArray = np.repeat(np.array(means), counts)
    return fitted


@dataclass(frozen=True, slots=True)
class RoadModel:
    """What the tracker knows of one road: its frame, corridor and APs.

    ``origin`` and ``u`` (unit travel direction) define the frame: ``s`` along ``u``,
    ``t`` along ``v`` = ``u`` rotated by +90°. APs are given in that frame
    (``ap_s``, ``ap_t``, m) with their A (dBm), λ and σ (dB), indexed 0..n−1. Particles
    stay in ``[s_min, s_max] × [t_min, t_max]`` (m).
    """

    origin: tuple[float, float]
    u: tuple[float, float]
    ap_s: FloatArray
    ap_t: FloatArray
    a_dbm: FloatArray
    lam: FloatArray
    sigma_db: FloatArray
    s_min: float
    s_max: float
    t_min: float
    t_max: float

    @property
    def v(self) -> tuple[float, float]:
        return (-self.u[1], self.u[0])

    def to_site(self, s: float, t: float) -> tuple[float, float]:
        """Site ``(x, y)`` of road-frame ``(s, t)`` (m)."""
        (ux, uy), (vx, vy) = self.u, self.v
        return (self.origin[0] + s * ux + t * vx, self.origin[1] + s * uy + t * vy)

    def to_road(self, x: float, y: float) -> tuple[float, float]:
        """Road-frame ``(s, t)`` of site ``(x, y)`` (m)."""
        (ux, uy), (vx, vy) = self.u, self.v
        dx, dy = x - self.origin[0], y - self.origin[1]
        return (dx * ux + dy * uy, dx * vx + dy * vy)


@dataclass(frozen=True, slots=True)
class WindowReading:
    """One vehicle's window: its time (s) and per heard AP index the mean RSSI (dBm) and
    the sample count. Empty ``ap_index`` means a silent window (prediction only).
    ``hint`` is a site-frame position (m) to start a new track near, such as the
    patent's fix; ``None`` starts it along the whole corridor near the heard APs."""

    ts: float
    ap_index: Sequence[int]
    rssi_dbm: Sequence[float]
    samples: Sequence[int]
    hint: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class TrackEstimate:
    """The filter's belief after one window (site and road frame, m; speed m/s).

    ``cov`` is the site-frame position covariance ``((xx, xy), (xy, yy))`` in m²;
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


class ParticleTracker:
    """Tracks of one road's vehicles, stepped a window at a time, batched over vehicles.

    Deterministic: the random stream depends only on ``config.seed`` and the order of
    calls. ``step`` takes the windows of many vehicles at once (the engine closes all
    windows of one index together) so numpy's per-call cost is paid once per batch; the
    particles of all tracks live in shared arrays, one row per track.
    """

    def __init__(self, road: RoadModel, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.road = road
        self.detection = DetectionModel()
        self._rng = np.random.default_rng(self.config.seed)
        self._slot: dict[str, int] = {}
        self._free: list[int] = []
        n = self.config.particles
        # Particles in float32: half the memory traffic, and centimetres to 100 km.
        self._s: Float32Array = np.zeros((0, n), dtype=np.float32)
        self._v: Float32Array = np.zeros((0, n), dtype=np.float32)
        self._t: Float32Array = np.zeros((0, n), dtype=np.float32)
        self._logw: Float32Array = np.zeros((0, n), dtype=np.float32)
        self._ts = np.zeros(0)

    def set_road(self, road: RoadModel) -> None:
        """New AP positions or radio parameters (a registry change, a calibration)."""
        self.road = road

    def __contains__(self, key: str) -> bool:
        return key in self._slot

    def __len__(self) -> int:
        return len(self._slot)

    def forget(self, key: str) -> None:
        """Drop a vehicle's track (idle too long)."""
        slot = self._slot.pop(key, None)
        if slot is not None:
            self._free.append(slot)

    def step(self, windows: dict[str, WindowReading]) -> dict[str, TrackEstimate]:
        """Advance every listed vehicle's track to its window and weigh its readings.

        Vehicles without a track get a new one. Returns the estimate per vehicle.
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
        s, v, t = self._predict(
            self._s[slots], self._v[slots], self._t[slots], dt.astype(np.float32)[:, None]
        )
        logw = self._logw[slots]
        heard_any = np.array([len(w.ap_index) > 0 for w in readings])
        rows = np.flatnonzero(heard_any)
        if len(rows):
            logw[rows] += self._log_likelihood([readings[r] for r in rows], s[rows], t[rows])
        logw -= logw.max(axis=1, keepdims=True)
        w = np.exp(logw)
        w /= w.sum(axis=1, keepdims=True)
        mean_s32 = (w * s).sum(axis=1)
        mean_t32 = (w * t).sum(axis=1)
        ds, dtt = s - mean_s32[:, None], t - mean_t32[:, None]
        mean_s = mean_s32.astype(np.float64)
        mean_t = mean_t32.astype(np.float64)
        speed = _weighted_median(v, w)
        c_ss = (w * ds * ds).sum(axis=1).astype(np.float64)
        c_tt = (w * dtt * dtt).sum(axis=1).astype(np.float64)
        c_st = (w * ds * dtt).sum(axis=1).astype(np.float64)
        ess = 1.0 / (w * w).sum(axis=1)
        resample = np.flatnonzero(ess < cfg.resample_fraction * cfg.particles)
        if len(resample):
            s[resample], v[resample], t[resample] = self._resample(
                w[resample], s[resample], v[resample], t[resample]
            )
            logw[resample] = 0.0
        self._s[slots], self._v[slots], self._t[slots], self._logw[slots] = s, v, t, logw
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
        heading = math.atan2(uy, ux)
        estimates = {
            key: TrackEstimate(
                x=ex,
                y=ey,
                s=es,
                t=et,
                speed=ev,
                heading=heading,
                cov=((exx, exy), (exy, eyy)),
                std_m=estd,
                predicted=not heard,
            )
            for key, ex, ey, es, et, ev, exx, exy, eyy, estd, heard in zip(
                keys,
                x.tolist(),
                y.tolist(),
                mean_s.tolist(),
                mean_t.tolist(),
                speed.tolist(),
                xx.tolist(),
                xy.tolist(),
                yy.tolist(),
                std.tolist(),
                heard_any.tolist(),
                strict=True,
            )
        }
        self._learn_detection(readings, rows, mean_s, mean_t, std)
        return estimates

    # -- internals -------------------------------------------------------------------

    def _start(self, keys: list[str], windows: dict[str, WindowReading]) -> None:
        """New tracks: particles around the hint (or the strongest AP heard), across the
        whole corridor's width, at speeds up to twice ``init_speed_mps``."""
        cfg, road, rng = self.config, self.road, self._rng
        n = cfg.particles
        centres = []
        for key in keys:
            window = windows[key]
            if window.hint is not None:
                centres.append(road.to_road(*window.hint)[0])
            elif len(window.ap_index):
                strongest = max(range(len(window.rssi_dbm)), key=window.rssi_dbm.__getitem__)
                centres.append(float(road.ap_s[window.ap_index[strongest]]))
            else:
                centres.append(0.5 * (road.s_min + road.s_max))
        count = len(keys)
        while len(self._free) < count:
            self._grow()
        slots = [self._free.pop() for _ in range(count)]
        for key, slot in zip(keys, slots, strict=True):
            self._slot[key] = slot
        rows = np.array(slots, dtype=np.intp)
        centre = np.array(centres, dtype=np.float32)[:, None]
        spread = rng.standard_normal((count, n), dtype=np.float32) * np.float32(cfg.init_spread_m)
        self._s[rows] = np.clip(centre + spread, road.s_min, road.s_max)
        width = road.t_max - road.t_min
        self._t[rows] = road.t_min + rng.random((count, n), dtype=np.float32) * np.float32(width)
        top = min(2.0 * cfg.init_speed_mps, cfg.speed_max_mps)
        self._v[rows] = rng.random((count, n), dtype=np.float32) * np.float32(top)
        self._logw[rows] = 0.0
        self._ts[rows] = [windows[k].ts for k in keys]

    def _grow(self) -> None:
        old = len(self._ts)
        size = max(64, 2 * old)
        n = self.config.particles
        for name in ("_s", "_v", "_t", "_logw"):
            grown = np.zeros((size, n), dtype=np.float32)
            grown[:old] = getattr(self, name)
            setattr(self, name, grown)
        ts = np.zeros(size)
        ts[:old] = self._ts
        self._ts = ts
        # Pop from the end: the lowest new rows first.
        self._free.extend(range(size - 1, old - 1, -1))

    def _predict(
        self, s: Float32Array, v: Float32Array, t: Float32Array, dt: Float32Array
    ) -> tuple[Float32Array, Float32Array, Float32Array]:
        cfg, road, rng = self.config, self.road, self._rng
        shape = s.shape
        accel = np.clip(
            rng.standard_normal(shape, dtype=np.float32) * np.float32(cfg.accel_sigma_mps2),
            -cfg.accel_max_mps2,
            cfg.accel_max_mps2,
        )
        v_new = np.clip(v + accel * dt, 0.0, cfg.speed_max_mps)
        drift = rng.standard_normal(shape, dtype=np.float32) * (
            np.float32(cfg.position_sigma_mps) * np.sqrt(dt)
        )
        s = np.clip(s + np.float32(0.5) * (v + v_new) * dt + drift, road.s_min, road.s_max)
        lateral = np.float32(cfg.lateral_sigma_mps) * np.sqrt(dt)
        t = t + rng.standard_normal(shape, dtype=np.float32) * lateral
        # Reflect at the corridor's edges, then clip what a long step carried further.
        t = np.where(t < road.t_min, 2 * road.t_min - t, t)
        t = np.where(t > road.t_max, 2 * road.t_max - t, t)
        return s, v_new, np.clip(t, road.t_min, road.t_max)

    def _table(self) -> Float32Array:
        """One table over bins of ``L = log10(d²)`` (float32), in three parts: heard,
        ``log P(d)``; silent, ``log(1 − P(d))``; zeros, for the padding of rows with fewer
        APs."""
        d = np.sqrt(10.0 ** (_L0 + _DL * (np.arange(_BINS) + 0.5)))
        p = self.detection.probability(d)
        table: Float32Array = np.concatenate([np.log(p), np.log1p(-p), np.zeros(_BINS)]).astype(
            np.float32
        )
        return table

    def _log_likelihood(
        self, windows: list[WindowReading], s: Float32Array, t: Float32Array
    ) -> Float32Array:
        """Log-likelihood of every particle of every listed vehicle, shape of ``s``.

        The ``max_heard`` strongest readings and the ``max_silent`` nearest silent APs
        (along the road from the cloud's mean, within ``detection_range_m``) enter, as the
        columns of one (vehicles × particles × APs) array, worked in float32 and in chunks
        of vehicles so that it stays in cache. Distances enter as ``L = log10(d²)``; the
        detection terms come from :meth:`_table`.
        """
        cfg, road = self.config, self.road
        table = self._table()
        silent_base = _BINS
        zero_base = 2 * _BINS
        rows = len(windows)
        picked = [_strongest(w, cfg.max_heard) for w in windows]
        lengths = np.array([len(p) for p in picked], dtype=np.intp)
        width = int(lengths.max())
        k = min(cfg.max_silent, len(road.ap_s))
        flat = [item for p in picked for item in p]
        row_of = np.repeat(np.arange(rows), lengths)
        col_of = np.arange(len(flat)) - np.repeat(np.cumsum(lengths) - lengths, lengths)
        index = np.zeros((rows, width + k), dtype=np.intp)
        base = np.full((rows, width + k), zero_base, dtype=np.int32)
        offset = np.zeros((rows, width + k), dtype=np.float32)
        slope = np.zeros((rows, width + k), dtype=np.float32)
        weight = np.zeros((rows, width + k), dtype=np.float32)
        aps = np.array([f[0] for f in flat], dtype=np.intp)
        rssi = np.array([f[1] for f in flat])
        samples = np.array([f[2] for f in flat], dtype=np.float64)
        index[row_of, col_of] = aps
        base[row_of, col_of] = 0  # the heard part of the table
        # r − μ = (r − A) + 5·λ·L; weight −n/(2σ²).
        offset[row_of, col_of] = rssi - road.a_dbm[aps]
        slope[row_of, col_of] = 5.0 * road.lam[aps]
        # σ²/n shrinks with the samples of a window; what the calibration could not tell
        # (offset and λ error) does not: (fraction·σ)² + min² stays.
        sigma2 = road.sigma_db[aps] ** 2
        variance = sigma2 / samples + cfg.systematic_fraction**2 * sigma2 + cfg.systematic_min_db**2
        weight[row_of, col_of] = -0.5 / variance
        if k:
            heard_mask = np.zeros((rows, len(road.ap_s)), dtype=bool)
            every = [len(w.ap_index) for w in windows]
            heard_mask[
                np.repeat(np.arange(rows), every),
                np.fromiter((a for w in windows for a in w.ap_index), np.intp, sum(every)),
            ] = True
            # Silent candidates: nearest along the road first, within range, not heard.
            along = np.abs(road.ap_s[None, :] - s.mean(axis=1)[:, None])
            along = np.where(heard_mask | (along > cfg.detection_range_m), np.inf, along)
            nearest = np.argsort(along, axis=1, kind="stable")[:, :k]
            found = np.isfinite(np.take_along_axis(along, nearest, axis=1))
            index[:, width:] = nearest
            base[:, width:] = np.where(found, silent_base, zero_base)
        ap_s = road.ap_s.astype(np.float32)
        ap_t = road.ap_t.astype(np.float32)
        total = np.zeros(s.shape, dtype=np.float32)
        for begin in range(0, rows, _CHUNK):
            part = slice(begin, begin + _CHUNK)
            cols = index[part]
            lg = _log_d2(
                s[part][:, :, None],
                t[part][:, :, None],
                ap_s[cols][:, None, :],
                ap_t[cols][:, None, :],
            )
            q = offset[part][:, None, :] + slope[part][:, None, :] * lg
            ll = weight[part][:, None, :] * (q * q)
            ll += table[base[part][:, None, :] + _bins(lg)]
            total[part] = ll.sum(axis=2)
        return total

    def _resample(
        self, w: Float32Array, s: Float32Array, v: Float32Array, t: Float32Array
    ) -> tuple[Float32Array, Float32Array, Float32Array]:
        """Systematic resampling of each row, then a small roughening jitter.

        With points ``(k + u)/n`` and cumulative weights C, particle j is drawn
        ``ceil(n·C_j − u) − ceil(n·C_{j−1} − u)`` times: counts, then one ``repeat`` over all
        rows, in linear time.
        """
        cfg, road, rng = self.config, self.road, self._rng
        rows, n = w.shape
        cumulative = np.cumsum(w, axis=1, dtype=np.float64)
        cumulative /= cumulative[:, -1:]
        u = rng.uniform(0.0, 1.0, (rows, 1))
        edges = np.ceil(n * cumulative - u).astype(np.intp)
        edges[:, -1] = n
        counts = np.diff(edges, axis=1, prepend=0)
        pick = np.repeat(np.arange(rows * n), counts.ravel()).reshape(rows, n)
        pick -= np.arange(rows)[:, None] * n
        jitter = rng.standard_normal((3, rows, n), dtype=np.float32)
        s = np.take_along_axis(s, pick, axis=1) + jitter[0] * np.float32(cfg.roughen_s_m)
        t = np.take_along_axis(t, pick, axis=1) + jitter[1] * np.float32(cfg.roughen_t_m)
        v = np.take_along_axis(v, pick, axis=1) + jitter[2] * np.float32(cfg.roughen_v_mps)
        return (
            np.clip(s, road.s_min, road.s_max),
            np.clip(v, 0.0, cfg.speed_max_mps),
            np.clip(t, road.t_min, road.t_max),
        )

    def _learn_detection(
        self,
        readings: list[WindowReading],
        rows: IntArray,
        mean_s: FloatArray,
        mean_t: FloatArray,
        std: FloatArray,
    ) -> None:
        """Count, for well-localised heard windows, which APs in range heard the vehicle.

        Only estimates within 2 m (``std_m``) count, so that the distances are known.
        """
        road = self.road
        good = rows[std[rows] <= 2.0]
        if not len(good):
            return
        d = np.hypot(
            road.ap_s[None, :] - mean_s[good][:, None], road.ap_t[None, :] - mean_t[good][:, None]
        )
        heard = np.zeros(d.shape, dtype=bool)
        for n, r in enumerate(good.tolist()):
            heard[n, list(readings[r].ap_index)] = True
        in_range = d <= self.detection.max_m
        self.detection.observe(d[in_range], heard[in_range])
