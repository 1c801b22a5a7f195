"""The engine's side of the Bayesian estimators: per road, its radio likelihood, its
particle tracker (with tracking on) and the per-window Bayesian fix (method ``bayes``),
fed window by window.

Keeps which vehicles are alive (heard within ``track_idle_s``), builds each road's
:class:`~service.positioning.tracking.RoadModel` from the registry and from calibration,
and asks for a prediction for every alive vehicle that no AP heard in a closed window.
The road's extent is its AP extent along the road plus approach zones at both ends
(``approach_m``, a setting: how far beyond the first and last AP pairs vehicles drive
while they can be heard); which APs are up is the engine's to say (it learns it from the
data) and is handed on per road, so that only live APs' silence is weighed.

Radio parameters: once the road's AP-to-AP samples allow it, the tracker uses
:func:`~service.positioning.calibration.fit_road_radio` (λ without the Gaussian filter's
bias, a gain offset per AP, and the shadowing σ of the residuals); before that, each AP's
subgrid A and current λ and the configured σ.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Iterable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from service.engine.registry import Registry
from service.positioning.bayes import BayesConfig, BayesEstimate, bayes_fixes
from service.positioning.calibration import RoadRadioFit
from service.positioning.radio import RadioLikelihood
from service.positioning.tracking import (
    ParticleTracker,
    RoadModel,
    TrackerConfig,
    TrackEstimate,
    WindowReading,
)

MIN_SIGMA_DB = 0.5
"""Shadowing σ is never taken below this (dB): radios report whole dB, and a fit on a
perfect channel would otherwise claim certainty."""


@dataclass(slots=True)
class _Alive:
    road_id: str
    last_heard: float
    subgrid_id: str


@dataclass(frozen=True, slots=True)
class HeardWindow:
    """One vehicle's closed window as the tracker needs it."""

    road_id: str
    subgrid_id: str
    ts: float
    ap_ids: tuple[str, ...]
    mean_rssi: tuple[float, ...]
    samples: tuple[int, ...]
    hint: tuple[float, float] | None
    established: bool = True
    """Whether an earlier window of the vehicle has closed: a new track needs that, or
    ``min_aps`` APs in this window."""


class RoadTrackers:
    """The radio likelihood of every road, with the radio parameters calibration gives,
    and its particle tracker when ``tracking`` is on.

    The detection curve of a road is one model, learnt from the tracker's well-localised
    estimates, or, without tracking, from the Bayesian fix's.
    """

    def __init__(
        self,
        registry: Registry,
        config: TrackerConfig,
        sigma_db: float,
        approach_m: float,
        *,
        tracking: bool = True,
        bayes: BayesConfig | None = None,
        min_aps: int = 1,
    ) -> None:
        self.config = config
        self.default_sigma_db = sigma_db
        self.approach_m = approach_m
        self.tracking = tracking
        self.bayes_config = bayes or BayesConfig()
        self.min_aps = min_aps
        """A track starts on a window heard by this many APs, or on a second window."""
        self.predictions_dropped = 0
        """Predictions not made because a window had more than its limit, since start."""
        self._radio: dict[str, RoadRadioFit] = {}
        self._radios: dict[str, RadioLikelihood] = {}
        self._trackers: dict[str, ParticleTracker] = {}
        self._ap_index: dict[str, dict[str, int]] = {}
        self._alive: dict[str, _Alive] = {}
        self._dirty = False
        self.registry = registry
        self.set_registry(registry)

    def set_registry(self, registry: Registry) -> None:
        """Rebuild the road models; tracks and learnt detection models carry over."""
        self.registry = registry
        self._dirty = False
        for road in registry.roads:
            model, index = self._road_model(registry, road.road_id)
            if model is None:
                continue
            radio = self._radios.get(road.road_id)
            if radio is None:
                radio = RadioLikelihood(model, self.config.reading_model())
                self._radios[road.road_id] = radio
            else:
                radio.set_road(model)
            if self.tracking:
                tracker = self._trackers.get(road.road_id)
                if tracker is None:
                    # One random stream per road, in registry order: deterministic.
                    config = replace(self.config, seed=self.config.seed + len(self._trackers))
                    self._trackers[road.road_id] = ParticleTracker(model, config, radio.detection)
                else:
                    tracker.set_road(model)
            self._ap_index[road.road_id] = index

    def calibrated(self, road_id: str, fit: RoadRadioFit) -> None:
        """Take a road's fitted radio parameters; the road model is rebuilt once, before
        the next step."""
        self._radio[road_id] = fit
        self._dirty = True

    def exponent_shifts(self) -> dict[str, float]:
        """Per tracked road of the registry, how far the tracker's learnt path-loss
        exponent is from the calibration's (:attr:`ParticleTracker.exponent_shift`): a
        large shift says the calibration does not fit the road's vehicles."""
        trackers = self._trackers
        return {
            road.road_id: trackers[road.road_id].exponent_shift
            for road in self.registry.roads
            if road.road_id in trackers
        }

    def has_fit(self, road_id: str) -> bool:
        """Whether the road's radio parameters have been fitted yet."""
        return road_id in self._radio

    def last_subgrid(self, key: str) -> str | None:
        """The subgrid a vehicle was last heard in, if it is alive."""
        alive = self._alive.get(key)
        return None if alive is None else alive.subgrid_id

    def _road_model(
        self, registry: Registry, road_id: str
    ) -> tuple[RoadModel | None, dict[str, int]]:
        road = next(r for r in registry.roads if r.road_id == road_id)
        aps = [ap for ap in registry.aps if ap.road_id == road_id]
        subgrids = [sg for sg in registry.subgrids if sg.road_id == road_id]
        if not aps or not subgrids:
            return None, {}
        index = {ap.ap_id: n for n, ap in enumerate(aps)}
        a_sum = np.zeros(len(aps))
        lam_sum = np.zeros(len(aps))
        count = np.zeros(len(aps))
        for sg in subgrids:
            for ap_id in sg.ap_ids:
                i = index[ap_id]
                a_sum[i] += sg.a_dbm
                lam_sum[i] += sg.lambda_current or sg.lambda0
                count[i] += 1
        # An AP in no subgrid takes the road's average A and λ.
        safe = np.where(count > 0, count, 1.0)
        a_dbm = np.where(count > 0, a_sum / safe, a_sum.sum() / count.sum())
        lam = np.where(count > 0, lam_sum / safe, lam_sum.sum() / count.sum())
        sigma = np.full(len(aps), self.default_sigma_db)
        fit = self._radio.get(road_id)
        if fit is not None:
            lam = np.full(len(aps), fit.lam)
            a_dbm = a_dbm + np.array([fit.offsets_db.get(ap.ap_id, 0.0) for ap in aps])
            sigma = np.full(len(aps), max(fit.sigma_db, MIN_SIGMA_DB))
        u = road.u
        ap_s = np.empty(len(aps))
        ap_t = np.empty(len(aps))
        for n, ap in enumerate(aps):
            s, t = road.to_road(ap.x, ap.y)
            ap_s[n], ap_t[n] = s, t
        model = RoadModel(
            origin=(road.origin_x, road.origin_y),
            u=u,
            ap_s=ap_s,
            ap_t=ap_t,
            a_dbm=a_dbm,
            lam=lam,
            sigma_db=sigma,
            s_min=float(ap_s.min()) - self.approach_m,
            s_max=float(ap_s.max()) + self.approach_m,
            t_min=float(ap_t.min()),
            t_max=float(ap_t.max()),
        )
        return model, index

    def step(
        self, heard: dict[str, HeardWindow], live_aps: Collection[str] | None = None
    ) -> dict[str, TrackEstimate]:
        """Weigh the heard windows of many vehicles (one window index); per road a batch.

        ``live_aps`` holds the ids of the APs that are up (``None``: all of them).
        """
        if self._dirty:
            self.set_registry(self.registry)
        tracked: dict[str, HeardWindow] = {}
        for key, window in heard.items():
            if window.road_id not in self._trackers:
                continue
            alive = self._alive.get(key)
            if alive is None and not window.established and len(window.ap_ids) < self.min_aps:
                continue  # too little evidence to start a track on
            if alive is not None and alive.road_id != window.road_id:
                # Moved to another road: start afresh there.
                self._trackers[alive.road_id].forget(key)
            self._alive[key] = _Alive(window.road_id, window.ts, window.subgrid_id)
            tracked[key] = window
        estimates: dict[str, TrackEstimate] = {}
        for road_id, windows in self._by_road(tracked, self._trackers).items():
            mask = self._live_mask(road_id, live_aps)
            estimates.update(self._trackers[road_id].step(windows, mask))
        return estimates

    def bayes(
        self, heard: dict[str, HeardWindow], live_aps: Collection[str] | None = None
    ) -> dict[str, BayesEstimate]:
        """The per-window Bayesian fix of the heard windows (one window index); per road a
        batch. Without tracking, its well-localised fixes teach the detection curve."""
        if self._dirty:
            self.set_registry(self.registry)
        out: dict[str, BayesEstimate] = {}
        for road_id, windows in self._by_road(heard, self._radios).items():
            radio = self._radios[road_id]
            mask = self._live_mask(road_id, live_aps)
            readings = list(windows.values())
            estimates = bayes_fixes(radio, readings, mask, self.bayes_config)
            out.update(zip(windows, estimates, strict=True))
            if not self.tracking:
                live = np.ones(len(radio.road.ap_s), dtype=bool) if mask is None else mask
                radio.learn_detection(
                    readings,
                    np.arange(len(readings)),
                    np.array([e.s for e in estimates]),
                    np.array([e.t for e in estimates]),
                    np.array([e.std_m for e in estimates]),
                    live,
                )
        return out

    def _by_road(
        self, heard: dict[str, HeardWindow], roads: Collection[str]
    ) -> dict[str, dict[str, WindowReading]]:
        """The heard windows of the listed roads as the estimators take them, by road:
        only the road's APs' readings (by AP index), keyed as ``heard``."""
        by_road: dict[str, dict[str, WindowReading]] = {}
        for key, window in heard.items():
            if window.road_id not in roads:
                continue
            index = self._ap_index[window.road_id]
            positions = [n for n, a in enumerate(window.ap_ids) if a in index]
            if not positions:
                continue
            by_road.setdefault(window.road_id, {})[key] = WindowReading(
                ts=window.ts,
                ap_index=[index[window.ap_ids[n]] for n in positions],
                rssi_dbm=[window.mean_rssi[n] for n in positions],
                samples=[window.samples[n] for n in positions],
                hint=window.hint,
            )
        return by_road

    def _live_mask(
        self, road_id: str, live_aps: Collection[str] | None
    ) -> npt.NDArray[np.bool_] | None:
        """Per AP index of the road, whether it is up (``None``: all are)."""
        if live_aps is None:
            return None
        index = self._ap_index[road_id]
        mask = np.zeros(len(index), dtype=bool)
        mask[[n for ap_id, n in index.items() if ap_id in live_aps]] = True
        return mask

    def predict_silent(
        self, ts: float, heard: set[str], horizon_s: float, limit: int
    ) -> dict[str, tuple[str, str, TrackEstimate]]:
        """Predictions at ``ts`` for tracked vehicles not heard in this window: heard within
        ``horizon_s`` before it, but not in it; at most ``limit``, the most recently heard
        first (the others are counted in ``predictions_dropped``). A vehicle unheard for
        longer is still tracked (it may be heard again) but no longer predicted: it is
        stale.

        Returns per vehicle its road, last subgrid and the predicted estimate.
        """
        if self._dirty:
            self.set_registry(self.registry)
        due = [
            (alive.last_heard, key)
            for key, alive in self._alive.items()
            if key not in heard and ts - horizon_s <= alive.last_heard < ts
        ]
        if len(due) > limit:
            self.predictions_dropped += len(due) - limit
            due = heapq.nlargest(limit, due)
        by_road: dict[str, dict[str, WindowReading]] = {}
        for _last, key in due:
            alive = self._alive[key]
            by_road.setdefault(alive.road_id, {})[key] = WindowReading(ts, [], [], [])
        out: dict[str, tuple[str, str, TrackEstimate]] = {}
        for road_id, windows in by_road.items():
            for key, estimate in self._trackers[road_id].step(windows).items():
                out[key] = (road_id, self._alive[key].subgrid_id, estimate)
        return out

    def forget(self, keys: Iterable[str]) -> None:
        """Drop these vehicles' tracks (forgotten or evicted by the engine)."""
        for key in keys:
            alive = self._alive.pop(key, None)
            if alive is not None:
                self._trackers[alive.road_id].forget(key)

    def __len__(self) -> int:
        return len(self._alive)
