"""The running centre: the engine on a clock, fed by batches, handing out its fixes.

:class:`Centre` owns the :class:`~service.engine.Engine` and ties its parts together:

* the registry (:class:`~service.runtime.registry.RegistryKeeper`): loaded at start,
  replaced on every change (:meth:`Centre.apply_registry`) and reloaded on a timer;
* the ingest path (:class:`~service.runtime.ingest.Ingest`), :meth:`Centre.ingest_batch`;
* the advance loop: every ``advance_interval_s`` it closes the due windows and hands each
  batch of fixes to the fix listeners (:meth:`Centre.add_fix_listener`); between
  deadlines it drafts the next window's fixes (:meth:`~service.engine.Engine.prepare`),
  so a deadline costs little beyond output;
* calibration (:class:`~service.runtime.calibration.Calibrations`): the timer, manual
  calibration, persistence, the calibration listeners;
* ``/v1/health``: its own counters with the store's, the history writer's, the
  transport's and the live feed's, each passed in by the composition root.

Everything here runs on one event loop thread: the engine is single-threaded, and
transports living on other threads (zenoh) hand their payloads to the loop first. Fix
listeners are called on the loop and must not block: they enqueue.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable, Collection, Coroutine
from typing import Any

from service.engine import (
    SILENT_CASES,
    CalibrationAttempt,
    Engine,
    EngineLoop,
    PositionFix,
    Registry,
    SequenceTracker,
    with_wgs84,
)
from service.runtime.calibration import Calibrations
from service.runtime.ingest import Ingest, IngestReport, IngestStats, pseudonymiser
from service.runtime.interfaces import (
    CalibrationListener,
    Clock,
    FixListener,
    Listeners,
    RegistryListener,
    StatusReporter,
    Transport,
)
from service.runtime.logs import RateLimitedLog
from service.runtime.registry import RegistryKeeper
from service.settings import CentreSettings
from service.storage import Storage

log = logging.getLogger(__name__)

PREDICTED = "predicted"
"""Case of a tracking fix for a window in which no AP heard the vehicle."""

EXPIRY_MARGIN_S = 0.5
"""What a batch's newest capture time may run ahead of its AP's last clock lead (s) when
:meth:`Centre.batch_expired` judges it: the jitter of an agent's publishing and of the
network."""

_DRAFTS_PER_TICK = 200
"""Windows drafted per advance tick: about 10 ms of the loop at 50 µs a window, so ingest
and requests keep flowing; a grace half of 0.25 s at 10 ms ticks drafts about 5,000."""

_NO_HISTORY: dict[str, Any] = {
    "buffered": 0,
    "capacity": 0,
    "written": 0,
    "dropped": 0,
    "refused": 0,
    "failing": False,
    "error": None,
}


class Centre:
    """The engine on the clock with its timers, fed by :meth:`ingest_batch`.

    Every part it reports on or calls is given here, by the composition root
    (:func:`service.app.create_app`): ``storage`` (registry, calibrations, and the
    store's health), ``clock`` (s since the epoch), ``history`` (the history writer's
    counters), ``transport`` (APs online, the zenoh bus's counters) and ``feed`` (the
    WebSocket hub's counters). None of them is set afterwards.
    """

    def __init__(
        self,
        settings: CentreSettings,
        storage: Storage,
        *,
        clock: Clock = time.time,
        history: StatusReporter | None = None,
        transport: Transport | None = None,
        feed: StatusReporter | None = None,
    ) -> None:
        self.settings = settings
        self.storage = storage
        self.clock = clock
        self._history = history
        self._transport = transport
        self._feed = feed
        secret = settings.pseudonym_secret
        vehicle_id = (
            pseudonymiser(secret.get_secret_value().encode()) if secret is not None else None
        )
        self.engine = Engine(Registry(), settings.engine_settings(), (settings.method,), vehicle_id)
        self._registry = RegistryKeeper(self.engine, storage, settings.owned_roads, clock)
        self._ingest = Ingest(
            self.engine,
            self._registry,
            settings.max_clock_skew_s,
            clock,
            recovery_batches=settings.zenoh_history_samples,
        )
        self._calibrations = Calibrations(self.engine, storage, clock, settings.calibration_tick_s)
        self._loop = EngineLoop(
            self.engine, clock(), settings.calibration_tick_s, drafts_per_tick=_DRAFTS_PER_TICK
        )
        self.latest: dict[str, PositionFix] = {}
        """Latest fix per vehicle id, kept for ``vehicles_recent_s``."""
        self.heard_at: dict[str, float] = {}
        """Capture time (s) of each vehicle's latest fix made from readings, not predicted;
        kept as long as its latest fix. Older than ``stale_after_s``: the vehicle is stale."""
        self.last_advance = -math.inf
        self.started_at = math.nan
        self._fix_listeners: Listeners[list[PositionFix]] = Listeners("fix", log)
        self._stack: contextlib.AsyncExitStack | None = None
        self._last_latest_prune = -math.inf

    # -- the parts given ---------------------------------------------------------------

    @property
    def history(self) -> StatusReporter | None:
        """The history writer, for its counters (None: no history)."""
        return self._history

    @property
    def transport(self) -> Transport | None:
        """The transport (the zenoh bus), for APs online and its counters (None: none)."""
        return self._transport

    @property
    def feed(self) -> StatusReporter | None:
        """The live feed (the WebSocket hub), for its counters."""
        return self._feed

    # -- lifecycle -------------------------------------------------------------------

    async def start(self) -> None:
        """Load the registry, then start the advance loop and the timers, in that order."""
        await self._registry.load()
        self.started_at = self.clock()
        self.last_advance = self.started_at
        # The loop's clock starts now, with the registry loaded: the first calibration
        # round comes one interval later.
        self._loop = EngineLoop(
            self.engine,
            self.started_at,
            self.settings.calibration_tick_s,
            drafts_per_tick=_DRAFTS_PER_TICK,
        )
        stack = self._stack = contextlib.AsyncExitStack()
        try:
            self._start_task(stack, "advance loop", self._advance_loop())
            # Stopped after its task: what the last round produced is stored too.
            stack.push_async_callback(self._calibrations.persist)
            self._start_task(stack, "calibration store", self._calibrations.run())
            if self.settings.registry_refresh_s > 0:
                self._start_task(
                    stack,
                    "registry refresh",
                    self._registry.refresh(self.settings.registry_refresh_s),
                )
        except BaseException:
            await self.stop()
            raise
        registry = self._registry.registry
        log.info(
            "centre started: %d roads, %d APs, %d subgrids; method %s",
            len(registry.roads),
            len(registry.aps),
            len(registry.subgrids),
            self.settings.method.value,
        )

    async def stop(self) -> None:
        """Stop the timers and the advance loop, in reverse order."""
        stack, self._stack = self._stack, None
        if stack is not None:
            await stack.aclose()
        if self.engine.open_windows:
            log.info("stopped with %d open windows discarded", self.engine.open_windows)

    @staticmethod
    def _start_task(
        stack: contextlib.AsyncExitStack, name: str, coroutine: Coroutine[Any, Any, None]
    ) -> None:
        task = asyncio.create_task(coroutine, name=name)

        async def cancel() -> None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

        stack.push_async_callback(cancel)

    # -- registry --------------------------------------------------------------------

    @property
    def registry(self) -> Registry:
        """The whole registry in the store (the engine gets the owned roads' part)."""
        return self._registry.registry

    @property
    def registry_lock(self) -> asyncio.Lock:
        """Held from a registry change's transaction until the engine has the result."""
        return self._registry.lock

    def apply_registry(self, registry: Registry) -> None:
        """Hand the engine a new (validated) registry: the owned roads' part of it.

        λ, tracks, open windows and calibration samples carry over (``Engine.set_registry``).
        """
        self._registry.apply(registry)

    async def reload_registry(self) -> bool:
        """Load the registry from the store and apply it if it changed; True if it did."""
        return await self._registry.reload()

    def add_registry_listener(self, listener: RegistryListener) -> Callable[[], None]:
        """Call ``listener`` with the engine's registry now and on every change; returns
        its remover."""
        return self._registry.add_listener(listener)

    @property
    def aps_online(self) -> frozenset[str]:
        """Ids of the APs whose agents are online (liveliness), as the transport sees it."""
        return frozenset() if self._transport is None else self._transport.aps_online

    @property
    def owned_aps(self) -> frozenset[str]:
        """Ids of the APs this centre positions (all registered APs without owned_roads)."""
        return self._registry.owned_aps

    def lambda_of(self, subgrid_id: str) -> float | None:
        """The λ the engine ranges a subgrid with, or None when it does not position it."""
        try:
            return self.engine.lambda_of(subgrid_id)
        except KeyError:
            return None

    # -- ingest ----------------------------------------------------------------------

    def ingest_batch(
        self,
        payload: bytes | str | dict[str, Any],
        now: float | None = None,
        *,
        key_ap_id: str | None = None,
        allowed_ap_ids: Collection[str] | None = None,
    ) -> IngestReport:
        """Validate one observation batch and feed its good observations to the engine
        (:meth:`Ingest.ingest_batch <service.runtime.ingest.Ingest.ingest_batch>`);
        ``now`` (s since the epoch) is the clock's when None; ``key_ap_id``, the AP of the
        zenoh key it came on, and ``allowed_ap_ids``, those of the sender's bound token,
        must include the batch's AP when given."""
        return self._ingest.ingest_batch(
            payload, now, key_ap_id=key_ap_id, allowed_ap_ids=allowed_ap_ids
        )

    async def ingest_batch_sliced(
        self,
        payload: bytes | str | dict[str, Any],
        now: float | None = None,
        *,
        key_ap_id: str | None = None,
        allowed_ap_ids: Collection[str] | None = None,
        arrived_at: float | None = None,
    ) -> IngestReport:
        """:meth:`ingest_batch` as the transports call it, on the event loop: a large
        batch goes into the engine a slice at a time, the loop running between
        (:meth:`Ingest.ingest_batch_sliced
        <service.runtime.ingest.Ingest.ingest_batch_sliced>`); ``arrived_at``: when it
        arrived (s since the epoch), if it waited in a queue."""
        return await self._ingest.ingest_batch_sliced(
            payload,
            now,
            key_ap_id=key_ap_id,
            allowed_ap_ids=allowed_ap_ids,
            arrived_at=arrived_at,
        )

    def batch_expired(self, ap_id: str, arrived_at: float, now: float) -> bool:
        """Whether a batch of ``ap_id`` that arrived at ``arrived_at`` and still waits in a
        queue at ``now`` (s since the epoch) can feed no window any more: it has waited
        longer than a window and its grace (the centre is behind), every window its
        vehicle samples can be for has closed, and recovery takes nothing any more.

        Its samples were captured at most the AP's clock lead
        (:meth:`Ingest.clock_lead <service.runtime.ingest.Ingest.clock_lead>`) plus
        :data:`EXPIRY_MARGIN_S` after it arrived. Never before the AP has had a batch
        ingested. A batch that arrives is ingested at once whenever the centre keeps
        up, so its AP's lead stays current. What such a batch is lost with: its AP-to-AP
        frames (calibration), its AP's liveness (``ap_down_after_s``) and its sequence
        number (a gap, later)."""
        settings = self.settings
        if now - arrived_at <= settings.window_s + settings.grace_s:
            return False
        until = self.engine.closed_until()
        if until is None:
            return False
        lead = self._ingest.clock_lead(ap_id)
        return lead is not None and arrived_at + lead + EXPIRY_MARGIN_S < until

    @property
    def ingest_stats(self) -> IngestStats:
        """Batches, observations and rejects by cause since start."""
        return self._ingest.stats

    @property
    def sequences(self) -> SequenceTracker:
        """Gaps, recoveries and duplicates of the agents' batch sequences."""
        return self._ingest.sequences

    # -- fixes -----------------------------------------------------------------------

    def add_fix_listener(self, listener: FixListener) -> Callable[[], None]:
        """Call ``listener`` with every batch of fixes from now on; returns its remover."""
        return self._fix_listeners.add(listener)

    def advance(self, now: float) -> list[PositionFix]:
        """Close the windows due at ``now`` (s) and hand their fixes to the listeners."""
        fixes = self._loop.close(now)
        self.last_advance = now
        if fixes:
            anchor = self.engine.registry.anchor
            if anchor is not None:
                fixes = with_wgs84(fixes, anchor)
            latest = self.latest
            for fix in fixes:
                previous = latest.get(fix.mac)
                if fix.recovered:
                    # A window from before the restart: history, never the latest.
                    continue
                if fix.case not in SILENT_CASES:
                    self.heard_at[fix.mac] = fix.ts
                if fix.case == PREDICTED and previous is not None:
                    # Nobody heard the vehicle: its last fix stays what /v1/vehicles shows
                    # (and dates it), carrying the tracker's newer prediction.
                    latest[fix.mac] = dataclasses.replace(previous, filtered=fix.filtered)
                else:
                    latest[fix.mac] = fix
            self._fix_listeners(fixes, now)
        if now - self._last_latest_prune >= 5.0:
            self._last_latest_prune = now
            horizon = now - self.settings.vehicles_recent_s
            for mac in [m for m, f in self.latest.items() if f.ts < horizon]:
                del self.latest[mac]
                self.heard_at.pop(mac, None)
        return fixes

    @property
    def stale_after_s(self) -> float:
        """A vehicle no AP has heard for longer than this (s) is stale: the tracker has
        stopped predicting it (``predict_for_s``)."""
        return self.settings.predict_for_s

    def is_stale(self, mac: str, now: float) -> bool:
        """Whether the vehicle's latest heard fix is older than :attr:`stale_after_s` at
        ``now`` (s); a vehicle with only predicted fixes is."""
        return now - self.heard_at.get(mac, -math.inf) > self.stale_after_s

    def recent_vehicles(self, within_s: float, road_id: str | None = None) -> list[PositionFix]:
        """Latest fix of each vehicle seen in the last ``within_s`` seconds, by MAC."""
        horizon = self.clock() - within_s
        return [
            fix
            for mac, fix in sorted(self.latest.items())
            if fix.ts >= horizon and (road_id is None or fix.road_id == road_id)
        ]

    async def _advance_loop(self) -> None:
        interval = self.settings.advance_interval_s
        errors = RateLimitedLog(log)
        while True:
            now = self.clock()
            try:
                self.advance(now)
            except Exception:
                errors.warning("advance", now, "closing windows failed", exc_info=True)
            try:
                # Then calibrate what is due, and draft the next window during its grace
                # period, a slice per tick, so that at its deadline only the output is
                # left to do (Engine.prepare).
                follow = self._loop.follow_up(self.clock())
                self._calibrations.took(follow.attempts)
            except Exception:
                errors.warning("follow-up", now, "calibration or drafting failed", exc_info=True)
            await asyncio.sleep(interval)

    # -- calibration -----------------------------------------------------------------

    async def calibrate_now(self, subgrid_id: str) -> tuple[CalibrationAttempt, int | None] | None:
        """Calibrate one subgrid now and store the attempt; None if it is not positioned.

        Returns the attempt and its id in the store (None when the subgrid was deleted in
        the meantime). When the store fails the attempt waits with the timer's attempts
        (stored on the timer's next success) and the store's exception propagates.
        """
        return await self._calibrations.calibrate_now(subgrid_id)

    def add_calibration_listener(self, listener: CalibrationListener) -> Callable[[], None]:
        """Call ``listener`` with the attempts of every timer round; returns its remover."""
        return self._calibrations.add_listener(listener)

    @property
    def calibration_attempts(self) -> Counter[tuple[str, bool]]:
        """Attempts per ``(subgrid_id, accepted)`` since start, timer and manual."""
        return self._calibrations.attempts

    @property
    def calibrations_pending(self) -> deque[tuple[CalibrationAttempt, str]]:
        """Attempts (with their trigger) not stored yet, oldest first."""
        return self._calibrations.pending

    @property
    def calibrations_persisted(self) -> int:
        return self._calibrations.persisted

    @property
    def calibrations_dropped(self) -> int:
        return self._calibrations.dropped

    # -- health ----------------------------------------------------------------------

    async def health(self) -> dict[str, Any]:
        """Store reachability and latency, engine lag, ingest, calibration and history
        counters, and the transport's and the feed's.

        ``status`` is ``degraded`` when the store does not answer, windows are not closing
        on time, history writes are failing, or an owned AP's batches have kept arriving for
        ``ap_down_after_s`` with none of their observations accepted (all duplicates, key
        mismatches, late, ...: an AP silenced); ``reasons`` says which, one line each.
        """
        database: dict[str, Any] = {"backend": self.storage.backend}
        try:
            latency = await asyncio.wait_for(self.storage.ping(), self.settings.database_timeout_s)
        except Exception as exc:
            database.update(ok=False, latency_ms=None, error=f"{type(exc).__name__}: {exc}")
        else:
            database.update(ok=True, latency_ms=round(latency * 1000.0, 3), error=None)
        now = self.clock()
        lag = max(0.0, now - self.last_advance)
        engine_ok = lag < max(1.0, 10 * self.settings.advance_interval_s)
        stats = self.engine.stats
        online = self.aps_online
        ingest = self.ingest_stats
        sequences = self.sequences
        owned = self.owned_aps
        history = dict(_NO_HISTORY) if self._history is None else self._history.status()
        reasons: list[str] = []
        if not database["ok"]:
            reasons.append(f"database unreachable: {database['error']}")
        if not engine_ok:
            reasons.append(f"engine: windows last closed {lag:.1f} s ago")
        if history["failing"]:
            reasons.append(f"history writes failing: {history['error']}")
        for silenced in self._ingest.unaccepted(now, self.settings.ap_down_after_s):
            reasons.append(silenced.describe(now))
        return {
            "status": "degraded" if reasons else "ok",
            "reasons": reasons,
            "time": now,
            "uptime_s": now - self.started_at,
            "database": database,
            "engine": {
                "ok": engine_ok,
                "lag_s": lag,
                "method": self.settings.method.value,
                "open_windows": self.engine.open_windows,
                "tracks": self.engine.track_count(self.settings.method),
                "roads": len(self.engine.registry.roads),
                "aps": len(self.engine.registry.aps),
                "subgrids": len(self.engine.registry.subgrids),
                "windows_closed": stats.windows_closed,
                "vehicles": self.engine.vehicles,
                "vehicles_evicted": stats.vehicles_evicted,
                "predictions_dropped": stats.predictions_dropped,
                "windows_recovered": stats.windows_recovered,
            },
            "ingest": {
                "batches": ingest.batches,
                "observations": ingest.observations,
                "rejected": dict(sorted(ingest.rejected.items())),
                "sequence_gaps": sequences.gaps,
                "sequence_recovered": sequences.recovered,
                "sequence_duplicates": sequences.duplicates,
            },
            "calibrations": {
                "accepted": stats.calibrations["accepted"],
                "rejected": stats.calibrations["rejected"],
                "persisted": self.calibrations_persisted,
                "pending": len(self.calibrations_pending),
                "dropped": self.calibrations_dropped,
            },
            "history": history,
            "aps_online": sorted(online),
            "agents": {
                "registered": len(self._registry.all_aps),
                "owned": len(owned),
                "online": len(online),
                "owned_online": len(online & owned),
            },
            "zenoh": {"enabled": False} if self._transport is None else self._transport.status(),
            "websocket": {} if self._feed is None else self._feed.status(),
        }
