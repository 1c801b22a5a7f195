"""A road's radio as the Bayesian estimators see it: the readings' likelihood anywhere.

Beyond the patent, shared by the tracker (:mod:`service.positioning.tracking`) and the
per-window Bayesian fix (:mod:`service.positioning.bayes`). Pure numerics: numpy, no I/O.

* :class:`RoadModel`: the road's frame (``s`` along its heading, ``t`` to the left, m),
  its corridor and its APs with their radio parameters (A with each AP's gain offset, λ,
  σ), which the engine fits from the AP-to-AP samples.
* :class:`ReadingModel`: how a window's readings are weighed. Per AP that heard the
  vehicle (its ``max_heard`` strongest), the mean RSSI of its ``n`` samples (dBm) is
  ``r ~ N(μ(d), σ²/n + (systematic_fraction·σ)² + systematic_min²)`` with
  ``μ(d) = A − 10·λ·log10 d``; the last terms are the part of the error that more samples
  do not remove (what calibration leaves unexplained). Bodies, trucks and walls add
  losses of tens of dB now and then, so with probability ``outlier_probability`` a
  reading is instead ``μ(d) − L + N(0, σ²/n + …)`` with the extra loss ``L`` uniform in
  ``[0, outlier_loss_max_db]`` (:func:`reading_log_likelihood`): a reading far weaker than
  expected costs a bounded amount, one far stronger costs as much as under the Gaussian
  (no obstacle amplifies). For the ``max_silent`` live APs nearest the strongest heard AP
  that did not hear the vehicle, and for every AP that did, the per-window detection
  probability ``P(d)`` enters (heard: ``log P(d)``; silent: ``log(1 − P(d))``), with
  ``P(d)`` a :class:`DetectionModel` learnt from the data. The plain mean is used rather
  than the Gaussian filter, whose output sits about +0.70σ above the mean and would read
  as a range error.
* :class:`RadioLikelihood`: that likelihood at any batch of positions, for many windows
  at once (tables over the residual and over ``ln d²``, float32, in place and in chunks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import chain

import numpy as np
import numpy.typing as npt

from service.positioning import frame

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

_L0 = math.log(0.1)
"""Lower edge of the detection table over ``L = ln(d²)``: d = 0.32 m."""
_DL = 0.01 * math.log(10.0)
"""Bin width of that table: 1.2% in distance."""
_BINS = 560
"""Up to L = 4.6, d = 200 m; farther distances use the last bin."""
_Q0 = -60.0
"""Lower edge of the reading tables over the residual ``q = r − μ(d)`` (dB)."""
_DQ = 0.1
"""Bin width of those tables (dB)."""
_QBINS = 900
"""Up to q = +30 dB; residuals beyond either edge take the edge bin."""
_MAX_SAMPLES = 16
"""Sample counts above this share the reading table of this count."""
_CHUNK = 32
"""Windows per chunk of the likelihood: keeps its arrays in cache."""
_L_FLOOR = 2.0 * math.log(0.5)
"""``L`` of the minimum distance (0.5 m): nearer positions count as that far."""
_DETECTION_ROWS = 256
"""At most this many windows of a step teach the detection curve."""


@dataclass(frozen=True, slots=True)
class ReadingModel:
    """How a window's readings are weighed (see the module docstring; units in names)."""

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
    detection_range_m: float = 60.0
    """Silent APs farther along the road than this from the strongest heard one are not
    weighed (m)."""
    max_heard: int = 10
    """At most this many readings of a window are weighed: its strongest."""
    max_silent: int = 6
    """At most this many silent live APs of a window are weighed: the nearest."""

    def __post_init__(self) -> None:
        for name in ("outlier_loss_max_db", "detection_range_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("systematic_fraction", "systematic_min_db"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {value!r}")
        if not 0.0 <= self.outlier_probability <= 1.0:
            raise ValueError(
                f"outlier_probability must be in [0, 1], got {self.outlier_probability!r}"
            )
        if self.max_heard < 1 or self.max_silent < 0:
            raise ValueError(
                f"max_heard must be at least 1 and max_silent at least 0, got "
                f"{self.max_heard!r} and {self.max_silent!r}"
            )


def _log_normal_cdf(z: FloatArray) -> FloatArray:
    """``log Φ(z)``, elementwise, accurate far into the lower tail.

    ``Φ(z) = erfc(−z/√2)/2`` keeps its precision where ``1 + erf`` would cancel; below
    z = −30, where erfc underflows, the tail's asymptotic form ``φ(z)/(−z)``. The standard
    library's erfc, element by element: the tables that use this are small.
    """
    erfc = np.frompyfunc(math.erfc, 1, 1)
    deep = z < -30.0
    safe = np.where(deep, 0.0, z)
    with np.errstate(divide="ignore"):
        direct = np.log(0.5 * np.asarray(erfc(-safe / math.sqrt(2.0)), dtype=np.float64))
    tail = -0.5 * z * z - np.log(np.where(deep, -z, 1.0)) - 0.5 * math.log(2.0 * math.pi)
    result: FloatArray = np.where(deep, tail, direct)
    return result


def reading_log_likelihood(
    residual_db: FloatArray, sd_db: float, outlier_probability: float, loss_max_db: float
) -> FloatArray:
    """Log-density of a reading's residual ``q = r − μ(d)`` (dB) under the robust model.

    ``(1 − p)·N(q; 0, sd²) + p·h(q)``, with ``h`` the density of ``−L + N(0, sd²)`` for an
    extra loss ``L`` uniform in ``[0, loss_max_db]``:
    ``h(q) = (Φ((q + L_max)/sd) − Φ(q/sd)) / L_max``. Natural log, per dB; worked in logs
    throughout, so that it stays finite however far ``q`` lies in either tail.
    """
    z = residual_db / sd_db
    log_gaussian = -0.5 * z * z - math.log(sd_db * math.sqrt(2.0 * math.pi))
    upper = _log_normal_cdf((residual_db + loss_max_db) / sd_db)
    lower = _log_normal_cdf(z)
    # log(Φ(a) − Φ(b)) = log Φ(a) + log(1 − Φ(b)/Φ(a)), a > b.
    with np.errstate(divide="ignore"):
        log_loss = upper + np.log1p(-np.exp(lower - upper)) - math.log(loss_max_db)
        core = math.log1p(-outlier_probability) if outlier_probability < 1.0 else -math.inf
        tail = math.log(outlier_probability) if outlier_probability > 0.0 else -math.inf
    logged: FloatArray = np.logaddexp(core + log_gaussian, tail + log_loss)
    return logged


@dataclass
class DetectionModel:
    """Per-window probability that an AP at distance d hears a vehicle that transmitted.

    A histogram over distance bins of ``bin_m`` metres, estimated from the data: each
    update counts, for every live AP within range of a well-localised track, whether it
    heard the vehicle. Each bin starts from ``prior_weight`` pseudo-observations of
    ``prior`` (a weak start, soon outweighed by data). The rates are made non-increasing
    with distance (weighted pool-adjacent-violators: hearing never gets likelier farther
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
        bins = len(self.total)
        self.total += np.bincount(index, minlength=bins)
        self.heard += np.bincount(index, weights=heard.astype(np.float64), minlength=bins)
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

    ``origin`` and ``u`` (unit travel direction) define the road frame
    (:mod:`service.positioning.frame`: ``s`` along ``u``, ``t`` to the left). APs are
    given in that frame (``ap_s``, ``ap_t``, m) with their A (dBm), λ and σ (dB), indexed
    0..n−1. Positions stay in ``[s_min, s_max] × [t_min, t_max]`` (m): the AP extent and
    its approach zones.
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
        return frame.left_of(self.u)

    def to_site(self, s: float, t: float) -> tuple[float, float]:
        """Site ``(x, y)`` of road-frame ``(s, t)`` (m)."""
        return frame.to_site(self.origin, self.u, s, t)

    def to_road(self, x: float, y: float) -> tuple[float, float]:
        """Road-frame ``(s, t)`` of site ``(x, y)`` (m)."""
        return frame.to_road(self.origin, self.u, x, y)


@dataclass(frozen=True, slots=True)
class WindowReading:
    """One vehicle's window: its time (s) and per heard AP index the mean RSSI (dBm) and
    the sample count. Empty ``ap_index`` means a silent window (prediction only).
    ``hint`` is a site-frame position (m) near which the window's evidence puts the
    vehicle, such as the patent's fix; ``None`` uses the strongest heard AP."""

    ts: float
    ap_index: Sequence[int]
    rssi_dbm: Sequence[float]
    samples: Sequence[int]
    hint: tuple[float, float] | None = None


@dataclass(slots=True)
class Layout:
    """One batch's readings laid out as columns: per row (vehicle) and column (AP), the
    AP index, the reading-table offset and slope in bins (heard columns), and the
    detection-table base (heard, silent or padding)."""

    index: IntArray
    q_offset: Float32Array
    q_slope: Float32Array
    q_base: npt.NDArray[np.int32]
    d_base: npt.NDArray[np.int32]
    centre: FloatArray
    """Per row, the road-frame s the evidence points at (m): the hint's, else the
    strongest heard AP's."""
    stretch: FloatArray
    """Per row, the heard APs' extent along the road, ``(lo, hi)`` (m)."""
    heard: int
    """Columns ``[0, heard)`` carry readings (or padding); the rest are silent APs, which
    carry only a detection term."""

    def rows(self, picked: IntArray) -> Layout:
        """The layout of the listed rows only."""
        return Layout(
            self.index[picked],
            self.q_offset[picked],
            self.q_slope[picked],
            self.q_base[picked],
            self.d_base[picked],
            self.centre[picked],
            self.stretch[picked],
            self.heard,
        )


@dataclass(frozen=True, slots=True)
class _Columns:
    """A layout's arrays column-major (columns × rows), as the likelihood's work arrays
    are laid out, with a trailing axis for the points: each column's AP position along
    and across the road (m, float32), the reading terms' of the heard columns only, the
    detection base."""

    s: Float32Array
    t: Float32Array
    q_offset: Float32Array
    q_slope: Float32Array
    q_base: npt.NDArray[np.int32]
    d_base: npt.NDArray[np.int32]
    heard: int

    @classmethod
    def of(cls, layout: Layout, road: RoadModel) -> _Columns:
        heard = layout.heard
        index = layout.index.T
        return cls(
            road.ap_s.astype(np.float32)[index][:, :, None],
            road.ap_t.astype(np.float32)[index][:, :, None],
            np.ascontiguousarray(layout.q_offset[:, :heard].T)[:, :, None],
            np.ascontiguousarray(layout.q_slope[:, :heard].T)[:, :, None],
            np.ascontiguousarray(layout.q_base[:, :heard].T)[:, :, None],
            np.ascontiguousarray(layout.d_base.T)[:, :, None],
            heard,
        )


class _Scratch:
    """Work arrays of the likelihood, (columns × chunk × points): squared distances then
    ``L``, terms, reading terms (float32) and table bins (int32)."""

    def __init__(self, columns: int, chunk: int, points: int) -> None:
        shape = (columns, chunk, points)
        self._arrays = (
            np.empty(shape, dtype=np.float32),
            np.empty(shape, dtype=np.float32),
            np.empty(shape, dtype=np.float32),
            np.empty(shape, dtype=np.int32),
        )

    def of(
        self, size: int
    ) -> tuple[Float32Array, Float32Array, Float32Array, npt.NDArray[np.int32]]:
        """The arrays' first ``size`` rows of every column."""
        g, w, out, b = self._arrays
        if size == g.shape[1]:
            return g, w, out, b
        return g[:, :size], w[:, :size], out[:, :size], b[:, :size]


class RadioLikelihood:
    """The likelihood of windows' readings at batches of road positions, on one road.

    Keeps the road, the reading model, the road's :class:`DetectionModel` (learnt as
    estimates come, see :meth:`learn_detection`) and the reading tables built so far.
    """

    def __init__(
        self, road: RoadModel, model: ReadingModel, detection: DetectionModel | None = None
    ) -> None:
        self.road = road
        self.model = model
        self.detection = detection or DetectionModel()
        self._reading_rows: dict[tuple[float, int], int] = {}
        self._reading_table: Float32Array = np.zeros((1, _QBINS), dtype=np.float32)
        self._row_of: npt.NDArray[np.int32] = np.full(
            (len(road.ap_s), _MAX_SAMPLES + 1), -1, dtype=np.int32
        )
        """Per AP index and sample count, the row of the reading table (−1: not built)."""

    def set_road(self, road: RoadModel) -> None:
        """New AP positions or radio parameters (a registry change, a calibration)."""
        self.road = road
        self._row_of = np.full((len(road.ap_s), _MAX_SAMPLES + 1), -1, dtype=np.int32)

    def detection_table(self) -> Float32Array:
        """One table over bins of ``L = ln(d²)`` (float32), in three parts: heard,
        ``log P(d)``; silent, ``log(1 − P(d))``; zeros, for the padding of rows with fewer
        APs."""
        d = np.sqrt(np.exp(_L0 + _DL * (np.arange(_BINS) + 0.5)))
        p = self.detection.probability(d)
        table: Float32Array = np.concatenate([np.log(p), np.log1p(-p), np.zeros(_BINS)]).astype(
            np.float32
        )
        return table

    def _reading_rows_of(
        self, aps: IntArray, samples: npt.NDArray[np.int32]
    ) -> npt.NDArray[np.int32]:
        """Reading-table rows of readings by AP index and sample count (the count capped
        at ``_MAX_SAMPLES``); rows not built yet are built first."""
        n = np.minimum(samples, _MAX_SAMPLES)
        rows = self._row_of[aps, n]
        missing = rows < 0
        if missing.any():
            for ap, count in set(zip(aps[missing].tolist(), n[missing].tolist(), strict=True)):
                self._row_of[ap, count] = self._reading_row(float(self.road.sigma_db[ap]), count)
            rows = self._row_of[aps, n]
        return rows

    def _reading_row(self, sigma_db: float, samples: int) -> int:
        """Row of the reading table for an AP of shadowing ``sigma_db`` and a window mean
        of ``samples`` samples (built once per distinct pair). Row 0 is all zeros, for
        the columns that carry no reading (silence, padding)."""
        key = (round(sigma_db, 3), samples)
        row = self._reading_rows.get(key)
        if row is None:
            cfg = self.model
            sigma2 = key[0] ** 2
            n = samples
            variance = sigma2 / n + cfg.systematic_fraction**2 * sigma2 + cfg.systematic_min_db**2
            q = _Q0 + _DQ * (np.arange(_QBINS, dtype=np.float64) + 0.5)
            values = reading_log_likelihood(
                q, math.sqrt(variance), cfg.outlier_probability, cfg.outlier_loss_max_db
            )
            # Relative to the density's peak: only differences between particles matter,
            # and zero-based rows keep float32 sums exact enough.
            values -= values.max()
            self._reading_table = np.vstack(
                [self._reading_table, values.astype(np.float32)[None, :]]
            )
            row = self._reading_rows[key] = len(self._reading_table) - 1
        return row

    def layout(self, windows: Sequence[WindowReading], alive: BoolArray) -> Layout:
        """The columns of the likelihood of ``windows``: their ``max_heard`` strongest
        readings (strongest first), then the ``max_silent`` live APs nearest the strongest
        heard AP along the road (within ``detection_range_m``) that did not hear the
        vehicle."""
        cfg, road = self.model, self.road
        rows = len(windows)
        every = np.fromiter((len(w.ap_index) for w in windows), np.intp, rows)
        total = int(every.sum())
        row_all = np.repeat(np.arange(rows), every)
        flat = chain.from_iterable
        ap_all = np.fromiter(flat(w.ap_index for w in windows), np.intp, total)
        rssi_all = np.fromiter(flat(w.rssi_dbm for w in windows), np.float64, total)
        n_all = np.fromiter(flat(w.samples for w in windows), np.int32, total)
        # Per row, strongest first (a stable sort: equal readings keep their order).
        order = np.lexsort((-rssi_all, row_all))
        first = np.cumsum(every) - every
        rank = np.arange(total) - first[row_all[order]]
        kept = order[rank < cfg.max_heard]
        row_of, col_of = row_all[kept], rank[rank < cfg.max_heard]
        width = int(min(every.max(), cfg.max_heard))
        k = min(cfg.max_silent, len(road.ap_s))
        index = np.zeros((rows, width + k), dtype=np.intp)
        d_base = np.full((rows, width + k), 2 * _BINS, dtype=np.int32)
        q_base = np.zeros((rows, width + k), dtype=np.int32)
        q_offset = np.zeros((rows, width + k), dtype=np.float32)
        q_slope = np.zeros((rows, width + k), dtype=np.float32)
        aps = ap_all[kept]
        index[row_of, col_of] = aps
        d_base[row_of, col_of] = 0  # the heard part of the detection table
        q_base[row_of, col_of] = self._reading_rows_of(aps, n_all[kept]) * _QBINS
        # The residual r − μ = (r − A) + 10·λ·log10 d = (r − A) + 5·λ·L/ln 10, in
        # reading-table bins.
        q_offset[row_of, col_of] = (rssi_all[kept] - road.a_dbm[aps] - _Q0) / _DQ
        q_slope[row_of, col_of] = 5.0 * road.lam[aps] / (math.log(10.0) * _DQ)
        reference_s = road.ap_s[ap_all[order[first]]]
        heard_mask = np.zeros((rows, len(road.ap_s)), dtype=bool)
        heard_mask[row_all, ap_all] = True
        stretch_s = np.where(heard_mask, road.ap_s[None, :], np.nan)
        stretch = np.column_stack([np.nanmin(stretch_s, axis=1), np.nanmax(stretch_s, axis=1)])
        centre = reference_s.copy()
        (ux, uy), (ox, oy) = road.u, road.origin
        for n, window in enumerate(windows):
            if window.hint is not None:
                centre[n] = (window.hint[0] - ox) * ux + (window.hint[1] - oy) * uy
        if k:
            along = np.abs(road.ap_s[None, :] - reference_s[:, None])
            along = np.where(
                heard_mask | ~alive[None, :] | (along > cfg.detection_range_m), np.inf, along
            )
            nearest = np.argsort(along, axis=1, kind="stable")[:, :k]
            found = np.isfinite(np.take_along_axis(along, nearest, axis=1))
            index[:, width:] = nearest
            d_base[:, width:] = np.where(found, _BINS, 2 * _BINS)
        return Layout(index, q_offset, q_slope, q_base, d_base, centre, stretch, width)

    def log_likelihood(self, layout: Layout, s: Float32Array, t: Float32Array) -> Float32Array:
        """Log-likelihood of every particle of every row of ``layout``, shape of ``s``.

        One (APs × vehicles × particles) array, worked in float32, in place and in chunks
        of vehicles so that it stays in cache (particles innermost: every operation runs
        over contiguous memory, and so does the block of heard columns). Distances enter
        as ``L = ln(d²)``; the reading terms come from the reading table (heard columns
        only: silent ones have none), the detection terms from the detection table.
        """
        rows, n = s.shape
        total = np.empty(s.shape, dtype=np.float32)
        tables = (self._reading_table.ravel(), self.detection_table())
        scratch = _Scratch(layout.index.shape[1], min(_CHUNK, rows), n)
        columns = _Columns.of(layout, self.road)
        for begin in range(0, rows, _CHUNK):
            part = slice(begin, begin + _CHUNK)
            g, w = scratch.of(min(_CHUNK, rows - begin))[:2]
            np.subtract(s[part][None, :, :], columns.s[:, part], out=g)
            np.multiply(g, g, out=g)
            np.subtract(t[part][None, :, :], columns.t[:, part], out=w)
            np.multiply(w, w, out=w)
            np.add(g, w, out=g)
            self._terms(columns, part, scratch, tables, total[part])
        return total

    def log_likelihood_grid(
        self, layout: Layout, s_along: Float32Array, t_across: Float32Array
    ) -> Float32Array:
        """Log-likelihood on a grid per row: ``s_along`` (rows × along, m) times the
        ``t_across`` (across, m) shared by every row, flattened across-major (point
        ``j·along + i`` is ``(s_along[:, i], t_across[j])``).

        The same numbers as :meth:`log_likelihood` on the flattened grid, bit for bit, at
        less cost: the squared offsets along and across are worked once per grid line.
        """
        rows, along = s_along.shape
        across = len(t_across)
        width = layout.index.shape[1]
        total = np.empty((rows, along * across), dtype=np.float32)
        tables = (self._reading_table.ravel(), self.detection_table())
        scratch = _Scratch(width, min(_CHUNK, rows), along * across)
        columns = _Columns.of(layout, self.road)
        ds = s_along[None, :, :] - columns.s
        np.multiply(ds, ds, out=ds)
        dt = t_across[None, None, :] - columns.t
        np.multiply(dt, dt, out=dt)
        for begin in range(0, rows, _CHUNK):
            part = slice(begin, begin + _CHUNK)
            size = min(_CHUNK, rows - begin)
            np.add(
                ds[:, part, None, :],
                dt[:, part, :, None],
                out=scratch.of(size)[0].reshape(width, size, across, along),
            )
            self._terms(columns, part, scratch, tables, total[part])
        return total

    def _terms(
        self,
        columns: _Columns,
        part: slice,
        scratch: _Scratch,
        tables: tuple[Float32Array, Float32Array],
        total: Float32Array,
    ) -> None:
        """Sum over the columns of ``part``'s log-likelihood terms into ``total``, from the
        squared distances in ``scratch``'s first array (overwritten) and the ``(reading,
        detection)`` tables, flat."""
        reading, detection = tables
        g, w, out, b = scratch.of(total.shape[0])
        heard = columns.heard
        np.log(g, out=g)
        np.maximum(g, np.float32(_L_FLOOR), out=g)
        # Reading terms: the residual's table bin, offset + slope·L (see layout).
        gh, wh, oh, bh = g[:heard], w[:heard], out[:heard], b[:heard]
        np.multiply(gh, columns.q_slope[:, part], out=wh)
        np.add(wh, columns.q_offset[:, part], out=wh)
        np.copyto(bh, wh, casting="unsafe")
        np.maximum(bh, 0, out=bh)
        np.minimum(bh, _QBINS - 1, out=bh)
        np.add(bh, columns.q_base[:, part], out=bh)
        np.take(reading, bh, out=oh)
        # Detection terms: L's table bin (L ≥ the floor, above the table's start).
        np.multiply(g, np.float32(1.0 / _DL), out=w)
        np.add(w, np.float32(-_L0 / _DL), out=w)
        np.copyto(b, w, casting="unsafe")
        np.minimum(b, _BINS - 1, out=b)
        np.add(b, columns.d_base[:, part], out=b)
        np.take(detection, b, out=w)
        np.add(wh, oh, out=wh)
        np.sum(w, axis=0, out=total)

    def learn_detection(
        self,
        readings: Sequence[WindowReading],
        rows: IntArray,
        mean_s: FloatArray,
        mean_t: FloatArray,
        std: FloatArray,
        alive: BoolArray,
    ) -> None:
        """Count, for well-localised heard windows, which live APs in range heard the
        vehicle.

        Only estimates within 2 m (``std_m``) count, so that the distances are known; an
        AP that is down is no opportunity.
        """
        road = self.road
        # A few hundred windows a step are plenty for a histogram that learns all day.
        good = rows[std[rows] <= 2.0][:_DETECTION_ROWS]
        if not len(good):
            return
        d = np.hypot(
            road.ap_s[None, :] - mean_s[good][:, None], road.ap_t[None, :] - mean_t[good][:, None]
        )
        heard = np.zeros(d.shape, dtype=bool)
        for n, r in enumerate(good.tolist()):
            heard[n, list(readings[r].ap_index)] = True
        in_range = (d <= self.detection.max_m) & alive[None, :]
        self.detection.observe(d[in_range], heard[in_range])
