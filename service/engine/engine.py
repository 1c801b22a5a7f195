"""The engine: observations in, fixes and calibrations out, with time passed in.

Synchronous and single-threaded; all state lives in plain objects. The centre drives it
with the real clock, the evaluation with simulated time, both through
:class:`~service.engine.loop.EngineLoop`:

* :meth:`Engine.observe_batch` for the observations of one AP's batch, or
  :meth:`Engine.observe` for one (AP-to-AP samples go to the
  :class:`~service.engine.calibrator.Calibrator`, vehicle samples into their window);
* :meth:`Engine.advance` with the current time closes every window whose end plus the
  grace period has passed and returns its fixes (then, with tracking, weighed by the
  road's tracker);
* :meth:`Engine.calibrate_due` with the current time recalibrates every subgrid due;
* :meth:`Engine.prepare` during the grace period (the scalar path only) drafts the fixes
  of the next window to close, so that closing it at its deadline costs little.

Two paths, the same fixes (``EngineSettings.columnar``). The columnar one, the default,
keeps each open window's samples as columns (:mod:`service.engine.columns`) and closes a
window on all its vehicles at once (:mod:`service.engine.columnar`); the scalar one keeps
a :class:`~service.engine.windows.Window` per vehicle and window and resolves each with
:mod:`service.engine.resolve`. The scalar path is the reference the columnar one is
tested against, fix by fix.

Memory is bounded: the vehicles kept (admitted at a bounded rate per AP, at most
``max_vehicles``, least-evidenced out first, forgotten after ``track_idle_s`` without a
sample: :mod:`service.engine.admission`), open windows and samples per AP per window (see
:mod:`service.engine.windows`), calibration samples per AP pair, and predictions per
window.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from itertools import repeat

import numpy as np
import numpy.typing as npt

from service.engine.admission import Admission
from service.engine.calibrator import Calibrator
from service.engine.columnar import (
    RegistryColumns,
    TrackTable,
    WindowGroups,
    resolve_groups,
    window_groups,
)
from service.engine.columns import NO_SLOT, ColumnarWindows, VehicleSlots, WindowColumns
from service.engine.config import EngineSettings, Method
from service.engine.fix import APReading, CalibrationAttempt, FixCase, PositionFix
from service.engine.recovery import Recovery
from service.engine.registry import APInfo, Registry, RoadInfo
from service.engine.resolve import (
    NO_TRACK,
    Filtered,
    SubgridState,
    Track,
    choose_subgrid,
    filter_window,
    readings,
    resolve_window,
    update_track,
)
from service.engine.tracking import HeardWindow, RoadTrackers
from service.engine.windows import Draft, OpenWindows, Window
from service.positioning import LABELS
from service.positioning.bayes import BayesEstimate
from service.positioning.columnar import CASE_NAMES, group_filter, group_mean
from service.positioning.tracking import TrackEstimate

_Closed = tuple[str, float, Filtered, dict[str, float]]
"""A closed, placed window: vehicle, fix time (s), filtered readings, mean RSSI per AP."""
_ROAD_METHODS = frozenset({Method.TRACKER, Method.BAYES})
"""Methods worked per road and window index, after the per-window ones."""
_VEHICLE = object()
"""What a transmitter that is no AP maps to in a batch's look-up of AP MACs."""
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]
SMALL_BATCH = 24
"""Below this many observations :meth:`Engine.observe_batch` goes through
:meth:`Engine.observe` one at a time: the columnar path's array operations cost some 40 µs
a batch whatever its size, :meth:`Engine.observe` some 3 µs an observation
(``bench/bench_ingest.py --engine --split N``)."""


def _with_posterior(
    fix: PositionFix, posterior: BayesEstimate | None, estimate: TrackEstimate | None
) -> PositionFix:
    """A ``bayes`` fix with its posterior's mean and covariance (unchanged, and
    ``bayes_unavailable``, without one), and the tracker's estimate."""
    if posterior is None:
        return replace(fix, filtered=estimate)
    return replace(
        fix,
        case=FixCase.BAYES_MULTIMODAL if posterior.multimodal else FixCase.BAYES,
        x=posterior.x,
        y=posterior.y,
        s=posterior.s,
        t=posterior.t,
        cov=posterior.cov,
        std_m=posterior.std_m,
        filtered=estimate,
    )


@dataclass
class EngineStats:
    """Counters since start (monotonic) and gauges (current sizes)."""

    accepted: int = 0
    calibration_samples: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    windows_closed: int = 0
    windows_unplaced: int = 0
    """Closed windows heard only by APs that belong to no subgrid: no fix."""
    drafts: Counter[str] = field(default_factory=Counter)
    """Windows drafted ahead by :meth:`Engine.prepare`, by outcome at their close: ``used``
    or ``stale`` (recomputed: a sample arrived, λ or the registry changed after the draft).
    """
    fixes: Counter[str] = field(default_factory=Counter)
    """Per ``method:case``."""
    tracks_forgotten: int = 0
    """Vehicles forgotten after ``track_idle_s`` unheard."""
    vehicles_evicted: int = 0
    """Vehicles evicted, least-evidenced first, to make room under ``max_vehicles``."""
    predictions_dropped: int = 0
    """Predictions not made: more vehicles were due than ``max_predictions_per_window``."""
    recovered_samples: int = 0
    """Late samples of windows from before the engine started, kept for recovery."""
    windows_recovered: int = 0
    """Such windows positioned afterwards (recovered fixes)."""
    calibrations: Counter[str] = field(default_factory=Counter)
    """``accepted`` and ``rejected`` attempts."""


class Engine:
    """Windows per vehicle MAC, subgrid choice, ranging, fusion, tracks and calibration.

    ``methods`` are computed side by side on every closed window (the centre runs one, the
    evaluation all of them on identical input). ``vehicle_id`` maps a raw vehicle MAC to
    the id the engine keeps and reports (pseudonymisation); AP MACs are never mapped.
    """

    def __init__(
        self,
        registry: Registry,
        settings: EngineSettings | None = None,
        methods: Sequence[Method | str] = (Method.PATENT,),
        vehicle_id: Callable[[str], str] | None = None,
    ) -> None:
        self.settings = settings or EngineSettings()
        self.methods = tuple(Method(m) for m in methods)
        if not self.methods:
            raise ValueError("an engine needs at least one method")
        if Method.TRACKER in self.methods and not self.settings.tracking:
            raise ValueError("the tracker method needs tracking=True in the engine settings")
        self._radio_methods = self.settings.tracking or Method.BAYES in self.methods
        """Whether the road radio models are kept: for the tracker, ``bayes`` or both."""
        cfg = self.settings
        self._trackers: RoadTrackers | None = None
        self._calibrator = Calibrator(cfg)
        self._ap_seen: dict[str, float] = {}
        """Per AP id, the latest capture time of anything it delivered (s)."""
        self.stats = EngineStats()
        self._vehicle_id = vehicle_id
        self._columnar = cfg.columnar
        self._window_methods = tuple(m for m in self.methods if m not in _ROAD_METHODS)
        """The per-window methods, in method order."""
        self._windows: OpenWindows | ColumnarWindows
        if cfg.columnar:
            self._windows = ColumnarWindows(
                cfg.window_s, cfg.max_open_windows, cfg.max_samples_per_ap
            )
        else:
            self._windows = OpenWindows(cfg.window_s, cfg.max_open_windows, cfg.max_samples_per_ap)
        self._slots = VehicleSlots()
        """The columnar path's vehicle slots."""
        self._kept_slot: dict[str, int] = {}
        """The slot of every vehicle admission keeps (the columnar path's mirror of
        ``self._admission``, kept with it)."""
        self._track_tables = {m: TrackTable(1) for m in self._window_methods}
        """The columnar path's k = 1 history per method, by slot."""
        self._recovery_slots = VehicleSlots()
        self._recovery_tables = {m: TrackTable(1) for m in self._window_methods}
        """The columnar path's k = 1 history of the recovered windows alone."""
        self._ap_codes: dict[str, int] = {}
        """Every AP id the engine has been registered with → its code (never reused)."""
        self._subgrid_codes: dict[str, int] = {}
        """Every subgrid id the engine has been registered with → its code."""
        self._admission = Admission(
            cfg.max_vehicles, cfg.new_vehicles_per_ap_s, cfg.new_vehicles_burst, cfg.track_idle_s
        )
        self._recovery = Recovery(
            cfg.window_s,
            cfg.recovery_lookback_s,
            cfg.recovery_settle_s,
            max(1, cfg.max_open_windows // 4),
            cfg.max_samples_per_ap,
        )
        self._recovery_tracks: dict[Method, dict[str, Track]] = {}
        """Each method's k = 1 history over the recovered windows alone."""
        self._recover_bayes = bool({Method.TRACKER, Method.BAYES} & set(self.methods))
        """Recovered windows get a Bayesian fix when ``bayes`` runs, and in place of the
        tracker's (which is not rewound): a tracker-only engine still recovers them, with
        the per-window estimate that uses the same radio model."""
        self._now = -math.inf
        """The engine's clock at its last advance (s)."""
        self._tracks: dict[Method, dict[str, Track]] = {
            m: {} for m in self.methods if m not in _ROAD_METHODS
        }
        self._last_prune = -math.inf
        self._subgrids: dict[str, SubgridState] = {}
        self._epoch = 0
        """Bumped by every registry change: drafts made before it are stale."""
        self.registry = registry
        self.set_registry(registry)

    # -- registry --------------------------------------------------------------------

    def set_registry(self, registry: Registry, other_ap_macs: Iterable[str] = ()) -> None:
        """Take a new registry now; λ, tracks, open windows and samples carry over.

        A subgrid that is still there keeps the λ the engine has for it (its calibrations
        are this engine's) unless its λ0 changed; new subgrids start from
        ``lambda_current`` or λ0, and are first calibrated one interval after the engine's
        clock at their arrival. ``other_ap_macs`` are the MACs of APs on roads this
        engine does not position (a centre that owns some roads): their frames are APs'
        probes, never vehicles, and are dropped (cause ``other_road_ap``).
        """
        if not registry.geometry and registry.subgrids:
            registry = Registry.validated(registry.roads, registry.aps, registry.subgrids)
        self.registry = registry
        self._epoch += 1
        self._roads: dict[str, RoadInfo] = {r.road_id: r for r in registry.roads}
        self._aps: dict[str, APInfo] = {a.ap_id: a for a in registry.aps}
        # AP MAC → its id here, or None for an AP on a road this engine does not position.
        self._ap_by_mac: dict[str, str | None] = dict.fromkeys(other_ap_macs)
        self._ap_by_mac.update({a.mac: a.ap_id for a in registry.aps})
        states: dict[str, SubgridState] = {}
        by_ap: dict[str, list[tuple[SubgridState, str]]] = {}
        for info in registry.subgrids:
            old = self._subgrids.get(info.subgrid_id)
            lam = info.lambda_current if info.lambda_current is not None else info.lambda0
            if old is not None and old.info.lambda0 == info.lambda0:
                lam = old.lam
            state = SubgridState(info, registry.geometry[info.subgrid_id], lam)
            # A subgrid added while the engine runs is first calibrated one interval later,
            # once its samples can cover one.
            state.last_attempt = self._now if old is None else old.last_attempt
            states[info.subgrid_id] = state
            for label, ap_id in zip(LABELS, info.ap_ids, strict=True):
                by_ap.setdefault(ap_id, []).append((state, label))
        self._subgrids = states
        self._subgrids_of_ap = by_ap
        for ap in registry.aps:
            self._ap_codes.setdefault(ap.ap_id, len(self._ap_codes))
        for info in registry.subgrids:
            self._subgrid_codes.setdefault(info.subgrid_id, len(self._subgrid_codes))
        self._columns = RegistryColumns.of(registry, states, self._ap_codes, self._subgrid_codes)
        if self._radio_methods:
            if self._trackers is None:
                self._trackers = RoadTrackers(
                    registry,
                    self.settings.tracker,
                    self.settings.tracker_sigma_db,
                    self.settings.approach_zone_m,
                    tracking=self.settings.tracking,
                    min_aps=self.settings.track_min_aps,
                )
            else:
                self._trackers.set_registry(registry)

    def lambda_of(self, subgrid_id: str) -> float:
        """Current λ of a subgrid (λ0 until a calibration is accepted)."""
        return self._subgrids[subgrid_id].lam

    def live_aps(self, at: float) -> set[str]:
        """Ids of the APs that are up at time ``at`` (s): those that delivered an
        observation (of a vehicle or of another AP) captured within ``ap_down_after_s``
        before it. The engine learns this from the data alone, so it works the same in
        the centre and in an evaluation; an AP that never delivered anything is down."""
        since = at - self.settings.ap_down_after_s
        return {ap_id for ap_id, seen in self._ap_seen.items() if seen >= since}

    @property
    def open_windows(self) -> int:
        """(MAC, window) accumulators currently open."""
        return self._windows.count

    @property
    def vehicles(self) -> int:
        """Vehicles currently kept (admitted and not yet forgotten or evicted)."""
        return len(self._admission)

    def track_count(self, method: Method | str = Method.PATENT) -> int:
        """Vehicles currently tracked by ``method`` (``bayes`` keeps none)."""
        method = Method(method)
        if method is Method.TRACKER:
            return (
                0 if self._trackers is None or not self.settings.tracking else len(self._trackers)
            )
        if method is Method.BAYES:
            return 0
        if self._columnar:
            return len(self._track_tables[method])
        return len(self._tracks[method])

    def tracker_exponent_shifts(self) -> dict[str, float]:
        """Per road the tracker follows, its learnt shift of the path-loss exponent from
        the calibration's (empty without the tracker)."""
        if self._trackers is None or not self.settings.tracking:
            return {}
        return self._trackers.exponent_shifts()

    # -- ingest ----------------------------------------------------------------------

    def recoverable(self, ts: float) -> bool:
        """Whether a sample captured at ``ts`` (s) is for a window from before this engine
        started, within ``recovery_lookback_s`` of its clock: one the agents resend after
        a restart, positioned later as a recovered fix (:mod:`service.engine.recovery`).
        The centre's clock-skew rule lets these through."""
        return self._windows.late(ts) and self._recovery.recoverable(ts, self._now)

    def closed_until(self) -> float | None:
        """Once recovery can take nothing more (its look-back has passed the windows
        from before the first live one), the capture time (s) before which every vehicle
        sample is late: the end of the last closed window. ``None`` while a late sample
        may still be recovered."""
        if self._recovery.open(self._now):
            return None
        return (self._windows.closed_through + 1) * self.settings.window_s

    def observe(self, ap_id: str, mac: str, rssi: float, ts: float) -> str | None:
        """Take one validated observation heard by ``ap_id``; return a reject cause or None.

        Causes: ``unknown_ap`` (the receiving AP is not registered), ``bad_rssi`` (not a
        number in [-120, 0] dBm), ``bad_ts`` (not finite), ``other_road_ap`` (the sender is
        an AP of a road this engine does not position), ``late`` (its window has closed),
        ``overflow`` (the open-window or per-AP sample bound is reached),
        ``new_vehicle_rate`` (the AP introduces new vehicles faster than its admission
        rate), ``vehicle_cap`` (``max_vehicles`` are kept and none can go). A late sample
        of a window from before the engine started, within ``recovery_lookback_s``, is kept
        for recovery instead (:mod:`service.engine.recovery`). The wire schema
        already refuses bad values; the checks here keep a caller that skipped it from
        breaking a window.
        """
        if ap_id not in self._aps:
            self.stats.rejected["unknown_ap"] += 1
            return "unknown_ap"
        if not -120.0 <= rssi <= 0.0:  # NaN fails both comparisons
            self.stats.rejected["bad_rssi"] += 1
            return "bad_rssi"
        if not math.isfinite(ts):
            self.stats.rejected["bad_ts"] += 1
            return "bad_ts"
        calibrator = self._calibrator
        if rssi < calibrator.rssi_floor:
            calibrator.rssi_floor = rssi
        if ts > self._ap_seen.get(ap_id, -math.inf):
            self._ap_seen[ap_id] = ts
        if mac in self._ap_by_mac:
            peer = self._ap_by_mac[mac]
            if peer is None:
                self.stats.rejected["other_road_ap"] += 1
                return "other_road_ap"
            calibrator.add(ap_id, peer, rssi, ts)
            self.stats.calibration_samples += 1
            return None
        vehicle = mac if self._vehicle_id is None else self._vehicle_id(mac)
        if self._windows.late(ts):
            if self._recovery.recoverable(ts, self._now):
                cause = self._recovery.add(vehicle, ap_id, rssi, ts, self._now)
                if cause is not None:
                    self.stats.rejected[cause] += 1
                    return cause
                self.stats.recovered_samples += 1
                return None
            self.stats.rejected["late"] += 1
            return "late"
        if vehicle not in self._admission:
            refused = self._admit(vehicle, ap_id, ts)
            if refused is not None:
                self.stats.rejected[refused] += 1
                return refused
        windows = self._windows
        if isinstance(windows, ColumnarWindows):
            cause = windows.add(self._kept_slot[vehicle], self._ap_codes[ap_id], rssi, ts)
        else:
            cause = windows.add(vehicle, ap_id, rssi, ts)
        if cause is not None:
            self.stats.rejected[cause] += 1
            return cause
        self.stats.accepted += 1
        return None

    def observe_batch(
        self,
        ap_id: str,
        macs: Sequence[str],
        rssi: Sequence[float] | npt.NDArray[np.float64],
        ts: Sequence[float] | npt.NDArray[np.float64],
    ) -> Counter[str]:
        """Take the observations of one batch heard by ``ap_id``: transmitter ``macs[n]``
        at ``rssi[n]`` dBm captured at ``ts[n]`` s, in arrival order. Returns the count of
        every reject cause (empty when all were taken).

        The same as :meth:`observe` of each observation in turn: the same causes, counters
        and state after it. The columnar path takes a batch of at least
        :data:`SMALL_BATCH` observations with a few array operations and one dictionary
        look-up per observation, and goes one observation at a time only through what is
        rare: AP MACs, late samples, new vehicles and bounds about to be reached; a smaller
        batch (and any batch on the scalar path) goes through :meth:`observe` one at a
        time, which costs less than the array operations' fixed cost there. Raises
        ``ValueError`` when the three sequences differ in length.
        """
        count = len(macs)
        if len(rssi) != count or len(ts) != count:
            raise ValueError(
                f"macs, rssi and ts differ in length ({count}, {len(rssi)}, {len(ts)})"
            )
        # An empty Counter without Counter.__init__ (whose update() costs more than the
        # rest of a one-observation batch).
        causes: Counter[str] = Counter.__new__(Counter)
        if not count:
            return causes
        if not self._columnar or count < SMALL_BATCH:
            observe = self.observe
            values = rssi.tolist() if isinstance(rssi, np.ndarray) else rssi
            times = ts.tolist() if isinstance(ts, np.ndarray) else ts
            for mac, value, at in zip(macs, values, times, strict=True):
                cause = observe(ap_id, mac, float(value), float(at))
                if cause is not None:
                    causes[cause] += 1
            return causes
        if ap_id not in self._aps:
            causes["unknown_ap"] = count
            self.stats.rejected.update(causes)
            return causes
        values = np.asarray(rssi, dtype=np.float64)
        times = np.asarray(ts, dtype=np.float64)
        weakest, strongest = float(values.min()), float(values.max())
        earliest, latest = float(times.min()), float(times.max())
        # NaN fails every comparison and spreads through min and max: one test for all.
        if not (weakest >= -120.0 and strongest <= 0.0 and math.isfinite(earliest + latest)):
            macs, values, times = self._batch_valid(macs, values, times, causes)
            if not len(macs):
                self.stats.rejected.update(causes)
                return causes
            weakest, earliest, latest = float(values.min()), float(times.min()), float(times.max())
        calibrator = self._calibrator
        if weakest < calibrator.rssi_floor:
            calibrator.rssi_floor = weakest
        if latest > self._ap_seen.get(ap_id, -math.inf):
            self._ap_seen[ap_id] = latest
        if not self._ap_by_mac.keys().isdisjoint(macs):
            macs, values, times = self._batch_ap_samples(ap_id, macs, values, times, causes)
            if not macs:
                self.stats.rejected.update(causes)
                return causes
            earliest, latest = float(times.min()), float(times.max())
        vehicles = macs if self._vehicle_id is None else list(map(self._vehicle_id, macs))
        self._batch_vehicle_samples(ap_id, vehicles, values, times, earliest, latest, causes)
        if causes:
            self.stats.rejected.update(causes)
        return causes

    def _batch_valid(
        self,
        macs: Sequence[str],
        values: npt.NDArray[np.float64],
        times: npt.NDArray[np.float64],
        causes: Counter[str],
    ) -> tuple[Sequence[str], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Count a batch's bad values (``bad_rssi``: not in [-120, 0] dBm, else
        ``bad_ts``: not finite); returns the good observations."""
        in_range = (values >= -120.0) & (values <= 0.0)
        good = in_range & np.isfinite(times)
        bad_rssi = len(values) - int(np.count_nonzero(in_range))
        bad_ts = int(np.count_nonzero(in_range)) - int(np.count_nonzero(good))
        if bad_rssi:
            causes["bad_rssi"] += bad_rssi
        if bad_ts:
            causes["bad_ts"] += bad_ts
        rows = np.flatnonzero(good)
        return [macs[n] for n in rows.tolist()], values[rows], times[rows]

    def _batch_ap_samples(
        self,
        ap_id: str,
        macs: Sequence[str],
        values: npt.NDArray[np.float64],
        times: npt.NDArray[np.float64],
        causes: Counter[str],
    ) -> tuple[list[str], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Take a batch's samples sent by APs (calibration, or ``other_road_ap``); returns
        the vehicles' samples."""
        ap_by_mac = self._ap_by_mac
        add = self._calibrator.add
        other = 0
        vehicle_rows = []
        for n, (mac, value, at) in enumerate(
            zip(macs, values.tolist(), times.tolist(), strict=True)
        ):
            peer = ap_by_mac.get(mac, _VEHICLE)
            if peer is _VEHICLE:
                vehicle_rows.append(n)
            elif peer is None:
                other += 1
            else:
                assert isinstance(peer, str)
                add(ap_id, peer, value, at)
        self.stats.calibration_samples += len(macs) - len(vehicle_rows) - other
        if other:
            causes["other_road_ap"] += other
        rows = np.array(vehicle_rows, dtype=np.intp)
        return [macs[n] for n in vehicle_rows], values[rows], times[rows]

    def _batch_vehicle_samples(
        self,
        ap_id: str,
        vehicles: Sequence[str],
        values: npt.NDArray[np.float64],
        times: npt.NDArray[np.float64],
        earliest: float,
        latest: float,
        causes: Counter[str],
    ) -> None:
        """Take a batch's vehicle samples (captured from ``earliest`` to ``latest``, s):
        late ones (or recovered), then admission and the windows' bounds, in arrival
        order."""
        windows = self._windows
        assert isinstance(windows, ColumnarWindows)
        w = self.settings.window_s
        first, last = math.floor(earliest / w), math.floor(latest / w)
        index: IntArray | int
        if first == last:
            index = first
        else:
            index = np.floor(times / w).astype(np.intp)
        if first <= windows.closed_through:
            if isinstance(index, int):
                index = np.full(len(vehicles), index, dtype=np.intp)
            late = index <= windows.closed_through
            self._batch_late(ap_id, vehicles, values, times, late, causes)
            live = np.flatnonzero(~late)
            if not len(live):
                return
            vehicles = [vehicles[n] for n in live.tolist()]
            values, times, index = values[live], times[live], index[live]
        kept = self._kept_slot
        slots = np.fromiter(map(kept.get, vehicles, repeat(NO_SLOT)), np.intp, len(vehicles))
        code = self._ap_codes[ap_id]
        if slots.min() > NO_SLOT:  # every vehicle is kept: no admission
            self._batch_add(index, slots, code, values, times, causes)
            return
        if isinstance(index, int):
            index = np.full(len(vehicles), index, dtype=np.intp)
        # New vehicles one at a time, in order; an eviction splits the batch there (the
        # samples before it go in first, so that it drops them as observe would).
        start = 0
        eligible = slots > NO_SLOT
        pending = np.flatnonzero(~eligible).tolist()
        position = 0
        while position < len(pending):
            n = pending[position]
            position += 1
            vehicle = vehicles[n]
            slot = kept.get(vehicle, NO_SLOT)
            if slot != NO_SLOT:  # admitted earlier in this batch
                slots[n] = slot
                eligible[n] = True
                continue
            refused, evicted = self._admit_one(vehicle, ap_id, float(times[n]))
            if refused is not None:
                causes[refused] += 1
                continue
            slots[n] = kept[vehicle]
            eligible[n] = True
            if evicted:
                head = np.flatnonzero(eligible[start:n]) + start
                self._batch_add(index[head], slots[head], code, values[head], times[head], causes)
                self._evict(evicted)
                start = n
                # The evicted vehicles' later samples are new vehicles' again.
                rest = np.arange(n + 1, len(vehicles))
                slots[rest] = np.fromiter(
                    map(kept.get, [vehicles[m] for m in rest.tolist()], repeat(NO_SLOT)),
                    np.intp,
                    len(rest),
                )
                eligible[rest] = slots[rest] > NO_SLOT
                pending = rest[~eligible[rest]].tolist()
                position = 0
        tail = np.flatnonzero(eligible[start:]) + start
        self._batch_add(index[tail], slots[tail], code, values[tail], times[tail], causes)

    def _batch_late(
        self,
        ap_id: str,
        vehicles: Sequence[str],
        values: npt.NDArray[np.float64],
        times: npt.NDArray[np.float64],
        late: BoolArray,
        causes: Counter[str],
    ) -> None:
        """A batch's samples of closed windows: kept for recovery where
        :meth:`Recovery.recoverable <service.engine.recovery.Recovery.recoverable>` says so,
        else ``late``. One at a time, by recovery's own rule (late samples are rare, and
        one rule cannot drift from the one :meth:`observe` applies)."""
        recovery = self._recovery
        now = self._now
        recoverable = recovery.recoverable
        rows = np.flatnonzero(late)
        plain = 0
        for n, value, at in zip(
            rows.tolist(), values[rows].tolist(), times[rows].tolist(), strict=True
        ):
            if not recoverable(at, now):
                plain += 1
                continue
            cause = recovery.add(vehicles[n], ap_id, value, at, now)
            if cause is None:
                self.stats.recovered_samples += 1
            else:
                causes[cause] += 1
        if plain:
            causes["late"] += plain

    def _batch_add(
        self,
        index: IntArray | int,
        slots: IntArray,
        code: int,
        values: npt.NDArray[np.float64],
        times: npt.NDArray[np.float64],
        causes: Counter[str],
    ) -> None:
        """Add samples of kept vehicles to their open windows (``index``: one window
        index for all, or one per sample)."""
        if not len(slots):
            return
        windows = self._windows
        assert isinstance(windows, ColumnarWindows)
        refused = windows.add_many(index, slots, code, values, times)
        if refused:
            causes["overflow"] += refused
        self.stats.accepted += len(slots) - refused

    # -- admission -------------------------------------------------------------------

    def _admit(self, vehicle: str, ap_id: str, ts: float) -> str | None:
        """Admit a vehicle not kept yet (evicting others if need be); the refusal's cause,
        or None."""
        refused, evicted = self._admit_one(vehicle, ap_id, ts)
        if evicted:
            self._evict(evicted)
        return refused

    def _admit_one(self, vehicle: str, ap_id: str, ts: float) -> tuple[str | None, list[str]]:
        """Admission's verdict on a new vehicle; an admitted one gets its slot (the
        evicted ones are the caller's to drop)."""
        refused, evicted = self._admission.admit(vehicle, ap_id, ts)
        if refused is None and self._columnar:
            self._keep(vehicle)
        return refused, evicted

    def _keep(self, vehicle: str) -> int:
        """The columnar path's record that admission keeps ``vehicle``: its slot."""
        slot = self._slots.assign(vehicle)
        self._kept_slot[vehicle] = slot
        capacity = self._slots.capacity
        windows = self._windows
        assert isinstance(windows, ColumnarWindows)
        if windows.capacity < capacity:
            windows.fit(max(capacity, 2 * windows.capacity))
            for table in self._track_tables.values():
                table.fit(windows.capacity)
        return slot

    def _evict(self, evicted: list[str]) -> None:
        """Vehicles admission evicted: their open windows and tracks go."""
        self._drop(evicted)
        self.stats.vehicles_evicted += len(evicted)

    # -- windows → fixes -------------------------------------------------------------

    def advance(self, now: float) -> list[PositionFix]:
        """Close every window whose end plus grace is before ``now``; return their fixes.

        Fixes come in window order; within a window, the heard vehicles in MAC order (each
        in method order), then, with tracking, the predictions for alive vehicles nobody
        heard, in MAC order. A window heard only by APs that belong to no subgrid gives no
        fix (counted in ``stats.windows_unplaced``). Tracks idle for longer than
        ``track_idle_s`` are forgotten (checked every tenth of that time).
        """
        w, g = self.settings.window_s, self.settings.grace_s
        # The highest window index whose deadline has passed, opened or not.
        closed = math.floor((now - g) / w) - 1
        while (closed + 2) * w + g < now:
            closed += 1
        while (closed + 1) * w + g >= now:
            closed -= 1
        fixes: list[PositionFix] = []
        if self._recovery.live_start is None and self._windows.lowest is not None:
            # The first close with windows open: earlier windows, closed empty, are the
            # engine's past, and their samples the recovery path's. So are late samples of
            # the windows closing now and of the next few: when a restarted centre's
            # subscription starts, the agents' live batches and their resent history
            # interleave, and a window closed from the first may still lack vehicles the
            # second brings (each then gets a recovered fix; the history keeps one per key).
            settling = math.ceil((self._recovery.settle_s + g) / w)
            self._recovery.live_start = closed + 1 + settling
        self._now = max(self._now, now)
        # With tracking every window index counts, heard or not: alive vehicles that
        # nobody heard get a prediction.
        tracking = self.settings.tracking
        open_windows = self._windows
        if isinstance(open_windows, ColumnarWindows):
            for index, columns in open_windows.close_through(closed, tracking):
                fixes.extend(self._close_columns(index, columns))
        else:
            for index, windows in open_windows.close_through(closed, tracking):
                fixes.extend(self._close_index(index, windows))
        settled = self._recovery.settled(now)
        for index, windows in settled:
            if self._columnar:
                fixes.extend(self._recover_columns(index, windows))
            else:
                fixes.extend(self._recover_index(index, windows))
        if settled and not self._recovery.by_index:
            self._recovery_tracks.clear()
            self._recovery_slots = VehicleSlots()
            self._recovery_tables = {m: TrackTable(1) for m in self._window_methods}
        # Pruning walks every track: do it every tenth of the idle time (at most 5 s), so a
        # track is forgotten between track_idle_s and 1.1·track_idle_s after its last sample.
        if now - self._last_prune >= min(self.settings.track_idle_s / 10.0, 5.0):
            self._prune(now)
        return fixes

    def prepare(self, now: float, limit: int | None = None) -> int:
        """Draft the fixes of the next window to close, ahead of its deadline.

        Closing a window costs the Gaussian filter, the subgrid choice, the ranging and the
        fusion of every vehicle heard in it, all at the deadline, so the last fix of a busy
        window waits for every other one. During the second half of the grace period
        (``now ≥ (index + 1)·window_s + grace_s / 2``, when the agents' batches of that
        window have normally arrived) this computes each vehicle's result of the lowest
        open window ahead, without changing any state; :meth:`advance` then uses a draft
        as it is when nothing it came from has changed (see
        :class:`~service.engine.windows.Draft`) and recomputes it otherwise, so the fixes
        are exactly those of a close without drafts. A window is drafted once: a sample
        arriving after its draft costs one recomputation at close.

        Drafts at most ``limit`` windows per call (``None``: all), so that a caller on an
        event loop can spread the work; returns how many it drafted. Tracking's own step
        (the particle filter) stays at the close.

        The columnar path drafts nothing (returns 0): it closes a window on all its
        vehicles at once, for less than a draft would save.
        """
        if self._columnar:
            return 0
        index = self._windows.lowest
        if index is None:
            return 0
        w, g = self.settings.window_s, self.settings.grace_s
        # Every earlier window must be closed (samples for them late): their close would
        # change the tracks a draft reads.
        if index - 1 > self._windows.closed_through or now < (index + 1) * w + g / 2.0:
            return 0
        drafted = 0
        assert isinstance(self._windows, OpenWindows)
        for mac, window in self._windows.by_index[index].items():
            if window.draft is not None:
                continue
            window.draft = self._draft(index, mac, window)
            drafted += 1
            if limit is not None and drafted >= limit:
                break
        return drafted

    def _draft(self, index: int, mac: str, window: Window) -> Draft:
        """A window's result from its samples and the current state; changes no state."""
        ts = window.ts
        if not any(ap_id in self._subgrids_of_ap for ap_id in window.rssi):
            # Heard by APs of no subgrid (registered, not yet in one): nothing to fuse.
            return Draft(window.count, self._epoch, (), ts, None, {}, {})
        filtered, means = filter_window(window.rssi, self.settings.filter_bounds)
        fixes: dict[Method, PositionFix] = {}
        lams: list[tuple[SubgridState, float]] = []
        for m in self.methods:
            if m not in _ROAD_METHODS:
                track = self._tracks[m].get(mac, NO_TRACK)
                fix, state = resolve_window(
                    m,
                    mac,
                    index,
                    ts,
                    filtered,
                    track,
                    self._subgrids_of_ap,
                    self._roads,
                    self.settings,
                )
                fixes[m] = fix
                lams.append((state, state.lam))
        return Draft(window.count, self._epoch, tuple(lams), ts, filtered, means, fixes)

    def _draft_valid(self, draft: Draft, window: Window) -> bool:
        if draft.count != window.count or draft.epoch != self._epoch:
            return False
        return all(state.lam == lam for state, lam in draft.lams)

    def _commit(self, mac: str, draft: Draft) -> bool:
        """Apply a window's result to the vehicle's tracks (what ``_draft`` left out);
        returns whether an earlier window of the vehicle had closed."""
        established = self._admission.heard(mac, draft.ts) > 0
        for method, fix in draft.fixes.items():
            tracks = self._tracks[method]
            track = tracks.get(mac)
            if track is None:
                track = tracks[mac] = Track(last_seen=fix.ts)
            track.last_seen = max(track.last_seen, fix.ts)
            if fix.x is not None and fix.y is not None:
                update_track(track, (fix.x, fix.y), fix.ts, fix.subgrid_id, self.settings)
        return established

    def _recover_index(self, index: int, windows: dict[str, Window]) -> list[PositionFix]:
        """Recovered fixes of a window from before the engine started: the per-window
        methods on its samples, each with the k = 1 history of the recovered windows
        only, and ``bayes`` for a tracking engine; no tracking. Changes no live state."""
        cfg = self.settings
        out: list[PositionFix] = []
        heard: dict[str, HeardWindow] = {}
        for mac in sorted(windows):
            window = windows[mac]
            if not any(ap_id in self._subgrids_of_ap for ap_id in window.rssi):
                self.stats.windows_unplaced += 1
                continue
            self.stats.windows_recovered += 1
            filtered, means = filter_window(window.rssi, cfg.filter_bounds)
            ts = window.ts
            for method in self.methods:
                if method in _ROAD_METHODS:
                    continue
                tracks = self._recovery_tracks.setdefault(method, {})
                track = tracks.get(mac)
                if track is None:
                    track = tracks[mac] = Track(last_seen=ts)
                fix, _state = resolve_window(
                    method, mac, index, ts, filtered, track, self._subgrids_of_ap, self._roads, cfg
                )
                if fix.x is not None and fix.y is not None:
                    update_track(track, (fix.x, fix.y), ts, fix.subgrid_id, cfg)
                out.append(replace(fix, recovered=True))
            if self._recover_bayes:
                state, labels = choose_subgrid(filtered, self._subgrids_of_ap, None)
                ap_ids = tuple(filtered)
                heard[mac] = HeardWindow(
                    state.info.road_id,
                    state.info.subgrid_id,
                    ts,
                    ap_ids,
                    tuple(means[a] for a in ap_ids),
                    tuple(filtered[a][1] for a in ap_ids),
                    None,
                )
                out.append(
                    replace(
                        self._bayes_fix(mac, index, ts, state, labels, filtered), recovered=True
                    )
                )
        if heard:
            assert self._trackers is not None
            posteriors = self._trackers.bayes(heard, None)
            out = [
                _with_posterior(f, posteriors.get(f.mac), None)
                if f.method == Method.BAYES.value
                else f
                for f in out
            ]
        for fix in out:
            self.stats.fixes[f"{fix.method}:{fix.case}"] += 1
        return out

    def _close_index(self, index: int, windows: dict[str, Window]) -> list[PositionFix]:
        """Fixes of every vehicle heard in window ``index``, then, with tracking, the
        predictions for alive vehicles that no AP heard in it."""
        closed: list[_Closed] = []
        per_mac: list[dict[Method, PositionFix]] = []
        established: set[str] = set()
        drafts = self.stats.drafts
        for mac in sorted(windows):
            window = windows[mac]
            self.stats.windows_closed += 1
            draft = window.draft
            if draft is not None and self._draft_valid(draft, window):
                drafts["used"] += 1
            else:
                if draft is not None:
                    drafts["stale"] += 1
                draft = self._draft(index, mac, window)
            if draft.filtered is None:
                self.stats.windows_unplaced += 1
                continue
            if self._commit(mac, draft):
                established.add(mac)
            closed.append((mac, draft.ts, draft.filtered, draft.means))
            per_mac.append(draft.fixes)
        out: list[PositionFix] = []
        if self._trackers is None:
            for fixes in per_mac:
                out.extend(fixes.values())
        else:
            out = self._road_index(index, closed, per_mac, established)
        for fix in out:
            self.stats.fixes[f"{fix.method}:{fix.case}"] += 1
        return out

    def _close_columns(self, index: int, window: WindowColumns | None) -> list[PositionFix]:
        """The columnar close of window ``index``: the fixes of every vehicle heard in it,
        all at once (in MAC order, each in method order), then, with tracking, the
        predictions for alive vehicles that no AP heard in it."""
        trackers = self._trackers
        if window is None or not window.n:
            out = [] if trackers is None else self._road_index(index, [], [], set())
            self._count(out)
            return out
        slots, codes, rssi, ts = window.columns()
        groups = window_groups(
            self._slots.names,
            np.flatnonzero(window.samples),
            slots,
            codes,
            rssi,
            ts,
            len(self._ap_codes),
            self.settings,
        )
        resolved = resolve_groups(
            index, groups, self._columns, self._window_methods, self._track_tables, self.settings
        )
        placed = resolved.placed
        names = [name for name, p in zip(groups.names, placed.tolist(), strict=True) if p]
        self.stats.windows_closed += len(groups.names)
        self.stats.windows_unplaced += len(groups.names) - len(names)
        heard = self._admission.heard
        established = {
            name
            for name, at in zip(names, groups.ts[placed].tolist(), strict=True)
            if heard(name, at) > 0
        }
        # A vehicle forgotten while its window was open is kept again: it is being heard.
        kept = self._kept_slot
        for name, slot in zip(names, groups.slots[placed].tolist(), strict=True):
            kept[name] = slot
        per_method = [resolved.fixes[m] for m in self._window_methods]
        if trackers is None:
            for method, cases in resolved.cases.items():
                counted = np.bincount(cases)
                for code in np.flatnonzero(counted).tolist():
                    self.stats.fixes[f"{method.value}:{CASE_NAMES[code]}"] += int(counted[code])
            if len(per_method) == 1:
                return per_method[0]
            return [fix for fixes in zip(*per_method, strict=True) for fix in fixes]
        readings = self._group_readings(groups, placed)
        closed: list[_Closed] = [
            (name, at, filtered, means)
            for name, at, (filtered, means) in zip(
                names, groups.ts[placed].tolist(), readings, strict=True
            )
        ]
        per_mac = (
            [
                dict(zip(self._window_methods, fixes, strict=True))
                for fixes in zip(*per_method, strict=True)
            ]
            if per_method
            else [{} for _ in names]
        )
        out = self._road_index(index, closed, per_mac, established)
        self._count(out)
        return out

    def _count(self, fixes: list[PositionFix]) -> None:
        for fix in fixes:
            self.stats.fixes[f"{fix.method}:{fix.case}"] += 1

    def _group_readings(
        self, groups: WindowGroups, placed: BoolArray
    ) -> list[tuple[Filtered, dict[str, float]]]:
        """Per placed vehicle (MAC order), its filtered readings and plain means by AP id,
        in the order its APs were first heard (as the scalar path's window holds them)."""
        means = group_mean(groups.sample_group, groups.rssi, len(groups.code))
        order = np.lexsort((groups.first, groups.vehicle))
        names = self._columns.ap_names
        out: list[tuple[Filtered, dict[str, float]]] = [({}, {}) for _ in groups.names]
        for vehicle, code, value, n, mean in zip(
            groups.vehicle[order].tolist(),
            groups.code[order].tolist(),
            groups.filtered[order].tolist(),
            groups.counts[order].tolist(),
            means[order].tolist(),
            strict=True,
        ):
            filtered, plain = out[vehicle]
            ap_id = names[code]
            filtered[ap_id] = (value, n)
            plain[ap_id] = mean
        return [pair for pair, p in zip(out, placed.tolist(), strict=True) if p]

    def _recover_columns(self, index: int, windows: dict[str, Window]) -> list[PositionFix]:
        """:meth:`_recover_index` on the columnar path: the per-window methods on every
        recovered vehicle of window ``index`` at once, each with the k = 1 history of the
        recovered windows alone, then ``bayes`` for a tracking engine."""
        names = sorted(windows)
        codes = self._ap_codes
        group_codes: list[int] = []
        group_vehicle: list[int] = []
        sample_group: list[int] = []
        samples: list[float] = []
        for vehicle, name in enumerate(names):
            for ap_id, values in windows[name].rssi.items():
                sample_group.extend(repeat(len(group_codes), len(values)))
                samples.extend(values)
                group_codes.append(codes[ap_id])
                group_vehicle.append(vehicle)
        group = np.array(sample_group, dtype=np.intp)
        rssi = np.array(samples, dtype=np.float64)
        filtered, counts = group_filter(group, rssi, len(group_codes), self.settings.filter_bounds)
        slot_table = self._recovery_slots
        slots = np.array([slot_table.assign(name) for name in names], dtype=np.intp)
        for table in self._recovery_tables.values():
            table.fit(slot_table.capacity)
        groups = WindowGroups(
            names=names,
            slots=slots,
            ts=np.array([windows[name].ts for name in names], dtype=np.float64),
            vehicle=np.array(group_vehicle, dtype=np.intp),
            code=np.array(group_codes, dtype=np.intp),
            filtered=filtered,
            counts=counts,
            first=np.arange(len(group_codes), dtype=np.intp),
            sample_group=group,
            rssi=rssi,
        )
        resolved = resolve_groups(
            index,
            groups,
            self._columns,
            self._window_methods,
            self._recovery_tables,
            self.settings,
            recovered=True,
        )
        placed = resolved.placed
        placed_names = [n for n, p in zip(names, placed.tolist(), strict=True) if p]
        self.stats.windows_unplaced += len(names) - len(placed_names)
        self.stats.windows_recovered += len(placed_names)
        per_method = [resolved.fixes[m] for m in self._window_methods]
        rows: list[list[PositionFix]] = (
            [list(f) for f in zip(*per_method, strict=True)]
            if per_method
            else [[] for _ in placed_names]
        )
        out: list[PositionFix] = []
        if self._recover_bayes:
            heard: dict[str, HeardWindow] = {}
            placed_ts = groups.ts[placed].tolist()
            for name, at, (filtered_of, means), row in zip(
                placed_names, placed_ts, self._group_readings(groups, placed), rows, strict=True
            ):
                state, labels = choose_subgrid(filtered_of, self._subgrids_of_ap, None)
                ap_ids = tuple(filtered_of)
                heard[name] = HeardWindow(
                    state.info.road_id,
                    state.info.subgrid_id,
                    at,
                    ap_ids,
                    tuple(means[a] for a in ap_ids),
                    tuple(filtered_of[a][1] for a in ap_ids),
                    None,
                )
                bayes = self._bayes_fix(name, index, at, state, labels, filtered_of)
                row.append(replace(bayes, recovered=True))
            assert self._trackers is not None
            posteriors = self._trackers.bayes(heard, None)
            for row in rows:
                row[-1] = _with_posterior(row[-1], posteriors.get(row[-1].mac), None)
        for row in rows:
            out.extend(row)
        self._count(out)
        return out

    # -- tracking --------------------------------------------------------------------

    def _road_index(
        self,
        index: int,
        closed: list[_Closed],
        per_mac: list[dict[Method, PositionFix]],
        established: set[str],
    ) -> list[PositionFix]:
        """The road methods' part of window ``index``'s close: the Bayesian fix of every
        heard window (method ``bayes``), and, with tracking, the tracker's weighing of
        them (every fix then carries ``filtered``) and its predictions of the alive
        vehicles nobody heard in it."""
        trackers = self._trackers
        assert trackers is not None
        tracking = self.settings.tracking
        heard: dict[str, HeardWindow] = {}
        chosen: dict[str, tuple[SubgridState, dict[str, str]]] = {}
        for (mac, ts, filtered, means), fixes in zip(closed, per_mac, strict=True):
            state, labels = choose_subgrid(
                filtered, self._subgrids_of_ap, trackers.last_subgrid(mac)
            )
            chosen[mac] = (state, labels)
            # Unclamped: a vehicle entering the road is outside the first subgrid.
            hint = next((f.unclamped for f in fixes.values() if f.unclamped is not None), None)
            ap_ids = tuple(filtered)
            heard[mac] = HeardWindow(
                state.info.road_id,
                state.info.subgrid_id,
                ts,
                ap_ids,
                tuple(means[a] for a in ap_ids),
                tuple(filtered[a][1] for a in ap_ids),
                hint,
                mac in established,
            )
        live = self.live_aps((index + 1) * self.settings.window_s)
        posteriors = trackers.bayes(heard, live) if Method.BAYES in self.methods else {}
        estimates = trackers.step(heard, live) if tracking else {}
        out: list[PositionFix] = []
        for (mac, ts, filtered, _means), fixes in zip(closed, per_mac, strict=True):
            estimate = estimates.get(mac)
            for method in self.methods:
                if method is Method.TRACKER:
                    state, labels = chosen[mac]
                    out.append(self._tracker_fix(mac, index, ts, state, labels, filtered, estimate))
                elif method is Method.BAYES:
                    # Stateless: the subgrid without the previous fix's preference.
                    state, labels = choose_subgrid(filtered, self._subgrids_of_ap, None)
                    fix = self._bayes_fix(mac, index, ts, state, labels, filtered)
                    out.append(_with_posterior(fix, posteriors.get(mac), estimate))
                else:
                    out.append(replace(fixes[method], filtered=estimate))
        if tracking:
            out.extend(self._predictions(index, set(heard)))
        return out

    def _predictions(self, index: int, heard: set[str]) -> list[PositionFix]:
        """The tracker's predictions for window ``index`` of the alive vehicles nobody
        heard in it: a ``predicted`` fix of the first per-window method (if any) and a
        ``tracker_predicted`` one."""
        trackers = self._trackers
        assert trackers is not None
        out: list[PositionFix] = []
        silent_ts = (index + 0.5) * self.settings.window_s
        cfg = self.settings
        before = trackers.predictions_dropped
        silent = trackers.predict_silent(
            silent_ts, heard, cfg.predict_for_s, cfg.max_predictions_per_window
        )
        self.stats.predictions_dropped += trackers.predictions_dropped - before
        primary = next((m for m in self.methods if m is not Method.TRACKER), None)
        for mac in sorted(silent):
            road_id, subgrid_id, estimate = silent[mac]
            last = self._subgrids.get(subgrid_id)
            if last is None:
                continue  # the subgrid left the registry since the vehicle was heard
            if primary is not None:
                out.append(
                    PositionFix(
                        mac=mac,
                        ts=silent_ts,
                        window=index,
                        method=primary.value,
                        road_id=road_id,
                        subgrid_id=subgrid_id,
                        k=0,
                        case=FixCase.PREDICTED,
                        x=None,
                        y=None,
                        s=None,
                        t=None,
                        aps={},
                        lam=last.info.lambda0 if primary.fixed else last.lam,
                        a_dbm=last.info.a_dbm,
                        filtered=estimate,
                    )
                )
            if Method.TRACKER in self.methods:
                out.append(self._tracker_fix(mac, index, silent_ts, last, {}, {}, estimate))
        return out

    def _bayes_fix(
        self,
        mac: str,
        index: int,
        ts: float,
        state: SubgridState,
        labels: dict[str, str],
        filtered: Filtered,
    ) -> PositionFix:
        """The ``bayes`` fix before its posterior: the chosen subgrid's readings."""
        info = state.info
        _distances, aps = readings(state, labels, filtered, state.lam, self.settings)
        return PositionFix(
            mac=mac,
            ts=ts,
            window=index,
            method=Method.BAYES.value,
            road_id=info.road_id,
            subgrid_id=info.subgrid_id,
            k=len(labels),
            case=FixCase.BAYES_UNAVAILABLE,
            x=None,
            y=None,
            s=None,
            t=None,
            aps=aps,
            lam=state.lam,
            a_dbm=info.a_dbm,
        )

    def _tracker_fix(
        self,
        mac: str,
        index: int,
        ts: float,
        state: SubgridState,
        labels: dict[str, str],
        filtered: Filtered,
        estimate: TrackEstimate | None,
    ) -> PositionFix:
        """The tracker method's fix: the estimate's position, the chosen subgrid's
        readings."""
        info = state.info
        aps: dict[str, APReading]
        _distances, aps = readings(state, labels, filtered, state.lam, self.settings)
        if estimate is None:
            x = y = s = t = None
            case = FixCase.TRACKER_UNAVAILABLE
        else:
            x, y, s, t = estimate.x, estimate.y, estimate.s, estimate.t
            case = FixCase.TRACKER_PREDICTED if estimate.predicted else FixCase.TRACKER
        return PositionFix(
            mac=mac,
            ts=ts,
            window=index,
            method=Method.TRACKER.value,
            road_id=info.road_id,
            subgrid_id=info.subgrid_id,
            k=len(labels),
            case=case,
            x=x,
            y=y,
            s=s,
            t=t,
            aps=aps,
            lam=state.lam,
            a_dbm=info.a_dbm,
            filtered=estimate,
        )

    def _prune(self, now: float) -> None:
        """Forget the vehicles whose last closed window is ``track_idle_s`` old, and the
        calibration samples gone stale; free the slots nothing refers to any more."""
        self._last_prune = now
        stale = set(self._admission.forget_idle(now))
        if stale:
            if self._columnar:
                for vehicle in stale:
                    del self._kept_slot[vehicle]
            self._forget(stale)
            self.stats.tracks_forgotten += len(stale)
        self._calibrator.prune(now)
        if self._columnar:
            self._release_slots()

    def _release_slots(self) -> None:
        """Free the slots of vehicles that are not kept and have no open window and no
        track (a vehicle coming back takes a new one)."""
        windows = self._windows
        assert isinstance(windows, ColumnarWindows)
        capacity = self._slots.capacity
        unused = self._slots.assigned()
        unused[list(self._kept_slot.values())] = False
        unused &= ~windows.present()[:capacity]
        for table in self._track_tables.values():
            unused &= ~table.exists[:capacity]
        self._slots.release(np.flatnonzero(unused).tolist())

    def _drop(self, vehicles: list[str]) -> None:
        """Vehicles evicted by admission: their open windows and tracks go."""
        dropped = set(vehicles)
        windows = self._windows
        if isinstance(windows, ColumnarWindows):
            mask = np.zeros(windows.capacity, dtype=bool)
            mask[[self._slots.slot_of[v] for v in dropped]] = True
            for vehicle in dropped:
                self._kept_slot.pop(vehicle, None)
            windows.drop(mask)
        else:
            windows.drop(dropped)
        self._forget(dropped)

    def _forget(self, vehicles: set[str]) -> None:
        """Drop these vehicles' tracks, every method's and the tracker's."""
        if self._columnar:
            slot_of = self._slots.slot_of
            slots = np.array([slot_of[v] for v in vehicles if v in slot_of], dtype=np.intp)
            for table in self._track_tables.values():
                table.forget(slots)
        else:
            windows = self._windows
            assert isinstance(windows, OpenWindows)
            lowest = windows.lowest
            drafted = windows.by_index[lowest] if lowest is not None else {}
            for tracks in self._tracks.values():
                for mac in vehicles & tracks.keys():
                    del tracks[mac]
                    window = drafted.get(mac)
                    if window is not None and window.draft is not None:
                        # It was computed from the track just forgotten: stale (recomputed
                        # and counted at the close, and not drafted again).
                        window.draft.epoch = -1
        if self._trackers is not None:
            self._trackers.forget(vehicles)

    # -- calibration -----------------------------------------------------------------

    def defer_calibration(self, start: float) -> None:
        """Subgrids never attempted count as attempted at ``start`` (s): their first
        attempt comes one calibration interval later, once their samples can cover it.
        (The tracker's road radio fit is still tried at every :meth:`calibrate_due` until
        it succeeds.)"""
        for state in self._subgrids.values():
            if state.last_attempt == -math.inf:
                state.last_attempt = start

    def calibrate_due(self, now: float) -> list[CalibrationAttempt]:
        """Recalibrate every subgrid whose last attempt is ``calibration_interval_s`` old.

        With tracking on, each road with a subgrid due also refits the tracker's radio
        model (:meth:`~service.engine.calibrator.Calibrator.road_radio`) from all its AP
        pairs' samples in the calibration window; a road without a fit yet tries at every
        call.
        """
        interval = self.settings.calibration_interval_s
        attempts = [
            self.calibrate(sid, now)
            for sid, state in self._subgrids.items()
            if now - state.last_attempt >= interval
        ]
        if self._trackers is not None:
            due = {self._subgrids[a.subgrid_id].info.road_id for a in attempts}
            # Until a road's first fit succeeds, try at every call: the tracker should not
            # wait a whole interval on its assumed σ once the samples are there.
            due |= {r.road_id for r in self.registry.roads if not self._trackers.has_fit(r.road_id)}
            for road_id in sorted(due):
                aps = {ap.ap_id: ap for ap in self.registry.aps if ap.road_id == road_id}
                subgrids = [s.info for s in self._subgrids.values() if s.info.road_id == road_id]
                fit = self._calibrator.road_radio(aps, subgrids, now)
                if fit is not None:
                    self._trackers.calibrated(road_id, fit)
        return attempts

    def calibrate(self, subgrid_id: str, now: float) -> CalibrationAttempt:
        """Calibrate one subgrid now from its reference AP's samples of its peers.

        Uses the samples captured in ``[now − calibration_window_s, now]``. An accepted λ
        replaces the subgrid's current one; a rejected attempt keeps it. Raises
        ``KeyError`` for an unknown subgrid.
        """
        attempt = self._calibrator.calibrate(self._subgrids[subgrid_id], self._aps, now)
        self.stats.calibrations["accepted" if attempt.result.accepted else "rejected"] += 1
        return attempt
