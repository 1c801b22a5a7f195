"""The running centre: the engine on the real clock, fed by batches, fanning out its fixes.

:class:`Centre` owns

* the :class:`~service.engine.Engine`, built from the SQL registry and given a new registry
  whenever it changes (:meth:`Centre.apply_registry`, or the refresh timer for changes
  made by another centre sharing the database);
* the ingest path, :meth:`Centre.ingest_batch`, the one function every transport calls
  (``POST /v1/observations`` and the zenoh subscriber): it decodes a batch with
  :func:`ap_agent.wire.decode_raw_batch`, drops unknown APs and duplicate batches, checks
  each capture time against the clock, feeds the engine, and counts every reject by cause;
* the advance loop, closing due windows every ``advance_interval_s`` and handing each batch
  of fixes to the fix listeners (:meth:`Centre.add_fix_listener`): the history writer,
  the WebSocket hub and the zenoh publisher; between deadlines it drafts the next window's
  fixes (:meth:`~service.engine.Engine.prepare`), so a deadline costs little beyond output;
* the calibration timer, persisting every attempt and each accepted λ and telling the
  calibration listeners (:meth:`Centre.add_calibration_listener`: the zenoh bus sends
  the next round's probe commands);
* the registry listeners (:meth:`Centre.add_registry_listener`: the zenoh bus follows
  the owned APs' keys), and what a transport reports for health
  (:attr:`Centre.transport`: APs online, queue and link counters);
* the history writer (:class:`HistoryWriter`) and the pruning timer.

Everything here runs on one event loop thread: the engine is single-threaded, and
transports living on other threads (zenoh) hand their payloads to the loop first
(STYLE.md 5). Fix listeners are called on the loop and must not block: they enqueue.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hashlib
import hmac
import itertools
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Protocol

from sqlalchemy.exc import DataError, IntegrityError

from ap_agent.wire import BatchRejectedError, decode_raw_batch
from service.adapters.fixjson import history_row, is_finite
from service.adapters.sql import repository
from service.adapters.sql.models import CalibrationRow
from service.adapters.sql.session import Database
from service.engine import CalibrationAttempt, Engine, PositionFix, Registry, SequenceTracker
from service.engine.sequence import SeqVerdict
from service.settings import CentreSettings

log = logging.getLogger(__name__)

Clock = Callable[[], float]

BATCH_CAUSES = frozenset(
    {"bad_json", "bad_version", "bad_schema", "unknown_ap", "not_owned", "duplicate"}
)
"""Reject causes that drop a whole batch; the others drop single observations."""

CLIENT_OBSERVATION_CAUSES = frozenset(
    {"bad_observation", "bad_mac", "bad_rssi", "bad_ts", "clock_skew"}
)
"""Observation causes that are the sender's fault (``late`` and ``overflow`` are not)."""

PREDICTED = "predicted"
"""Case of a tracking fix for a window in which no AP heard the vehicle."""

_MAX_REPORT_ERRORS = 20
_MAX_PENDING_CALIBRATIONS = 10_000
_LOG_INTERVAL_S = 60.0
_DRAFTS_PER_TICK = 200
"""Windows drafted per advance tick: about 10 ms of the loop at 50 µs a window, so ingest
and requests keep flowing; a grace half of 0.25 s at 10 ms ticks drafts about 5,000."""


class FixListener(Protocol):
    """Receives every batch of fixes the engine emits, on the event loop; must not block."""

    def __call__(self, fixes: Sequence[PositionFix], /) -> None: ...


class CalibrationListener(Protocol):
    """Receives the attempts of each timer round, on the event loop; must not block."""

    def __call__(self, attempts: Sequence[CalibrationAttempt], /) -> None: ...


class RegistryListener(Protocol):
    """Told, on the event loop, whenever the engine gets a new registry; must not block."""

    def __call__(self, registry: Registry, /) -> None: ...


class Transport(Protocol):
    """What a transport (the zenoh bus) reports about the agents and itself."""

    @property
    def aps_online(self) -> frozenset[str]:
        """Ids of the APs whose agents hold a liveliness token now."""
        ...

    def status(self) -> dict[str, Any]:
        """Counters and state for ``/v1/health`` (JSON-ready)."""
        ...


class StatusReporter(Protocol):
    """A part of the app (the WebSocket hub) with counters for ``/v1/health``."""

    def status(self) -> dict[str, Any]: ...


class RateLimitedLog:
    """Logs a message per key at most once per ``interval_s``, with the count in between."""

    def __init__(self, logger: logging.Logger, interval_s: float = _LOG_INTERVAL_S) -> None:
        self._log = logger
        self._interval = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def warning(
        self, key: str, now: float, message: str, *args: object, exc_info: bool = False
    ) -> bool:
        """Log ``message`` for ``key`` unless it was logged less than the interval ago."""
        last = self._last.get(key)
        if last is not None and now - last < self._interval:
            self._suppressed[key] += 1
            return False
        self._last[key] = now
        suppressed = self._suppressed.pop(key, 0)
        if suppressed:
            message += " (%d more since the last report)"
            args = (*args, suppressed)
        self._log.warning(message, *args, exc_info=exc_info)
        return True


class FailureState:
    """Logs the start of a run of failures once and the recovery once (STYLE.md 10)."""

    def __init__(self, logger: logging.Logger, what: str) -> None:
        self._log = logger
        self._what = what
        self.failures = 0
        self.last_error: str | None = None

    @property
    def failing(self) -> bool:
        return self.failures > 0

    def failed(self, exc: BaseException) -> None:
        self.failures += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        if self.failures == 1:
            self._log.error("%s failing: %s", self._what, self.last_error)

    def succeeded(self) -> None:
        if self.failures:
            self._log.info("%s recovered after %d failed attempts", self._what, self.failures)
        self.failures = 0
        self.last_error = None


def _layout(registry: Registry) -> tuple[object, ...]:
    """A registry without the stored λ of its subgrids (which the engine keeps itself)."""
    return (
        registry.roads,
        registry.aps,
        tuple(dataclasses.replace(s, lambda_current=None) for s in registry.subgrids),
    )


def pseudonymiser(secret: bytes) -> Callable[[str], str]:
    """Keyed hash of a vehicle MAC, shaped as a locally administered unicast MAC."""

    @lru_cache(maxsize=65536)
    def pseudonym(mac: str) -> str:
        digest = hmac.new(secret, mac.encode(), hashlib.sha256).digest()
        octets = bytearray(digest[:6])
        octets[0] = (octets[0] | 0x02) & 0xFE
        return ":".join(f"{o:02x}" for o in octets)

    return pseudonym


@dataclass(slots=True)
class IngestReport:
    """What became of one batch: observations taken, rejects by cause, why."""

    ap_id: str | None
    observations: int = 0
    """Valid observations the batch carried (after the wire checks)."""
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    batch_cause: str | None = None
    """Set when the whole batch was dropped: its cause."""
    detail: str | None = None
    errors: list[str] = field(default_factory=list)

    @property
    def duplicate(self) -> bool:
        return self.batch_cause == "duplicate"

    @property
    def client_error(self) -> bool:
        """The sender's fault: a rejected envelope or AP, or no usable observation at all."""
        if self.batch_cause is not None:
            return self.batch_cause != "duplicate"
        if self.accepted:
            return False
        client = sum(n for c, n in self.rejected.items() if c in CLIENT_OBSERVATION_CAUSES)
        return client > 0 and client == sum(self.rejected.values())


@dataclass
class IngestStats:
    """Ingest counters since start: batches and observations, rejects by cause."""

    batches: int = 0
    observations: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    """Batches for the batch causes, observations for the others."""


class HistoryWriter:
    """Writes fixes to the history behind the hot path, in batches (a fix listener).

    Calling it enqueues the fixes in a bounded buffer (turned into rows only when written,
    off the window deadline's path); when the buffer is full the oldest are dropped and
    counted. :meth:`run` writes them in transactions of at most
    ``batch_size`` rows, at least every ``flush_s`` while rows wait; when the database
    fails, the rows go back to the front of the buffer and writing is retried with
    back-off, so a slow or absent database delays history, never positioning.
    """

    def __init__(self, database: Database, capacity: int, batch_size: int, flush_s: float) -> None:
        self._database = database
        self.capacity = capacity
        self._batch_size = batch_size
        self._flush_s = flush_s
        self._buffer: deque[PositionFix] = deque()
        self._wake = asyncio.Event()
        self._stopping = False
        self._in_flight = 0
        self.written = 0
        self.dropped = 0
        self.refused = 0
        """Rows the database refused outright (bad data): dropped, never retried."""
        self.state = FailureState(log, "history writes")
        self._refused_log = RateLimitedLog(log)

    @property
    def buffered(self) -> int:
        """Fixes not yet written: in the buffer, or in a write that has not committed."""
        return len(self._buffer) + self._in_flight

    def __call__(self, fixes: Sequence[PositionFix], /) -> None:
        buffer = self._buffer
        for fix in fixes:
            if not is_finite(fix):
                # Refused as the live stream refuses it: a JSON column cannot hold NaN.
                self.refused += 1
                continue
            if len(buffer) >= self.capacity:
                buffer.popleft()
                self.dropped += 1
            buffer.append(fix)
        if len(buffer) >= self._batch_size:
            self._wake.set()

    async def _write(self, rows: list[dict[str, Any]]) -> None:
        async with self._database.sessions() as session, session.begin():
            await repository.insert_fixes(session, rows)

    def _requeue(self, fixes: list[PositionFix]) -> None:
        """Put unwritten fixes back at the front of the buffer, as many as fit."""
        room = self.capacity - len(self._buffer)
        keep = fixes[len(fixes) - room :] if room < len(fixes) else fixes
        self.dropped += len(fixes) - len(keep)
        self._buffer.extendleft(reversed(keep))

    async def flush_once(self) -> bool:
        """Write one batch; return False when the database failed (rows kept)."""
        count = min(self._batch_size, len(self._buffer))
        fixes = [self._buffer.popleft() for _ in range(count)]
        rows = [history_row(fix) for fix in fixes]
        self._in_flight = count
        try:
            await self._write(rows)
        except (DataError, IntegrityError) as exc:
            # The database refuses what is in these rows, and would every time: write them
            # one by one and drop (count) the ones it refuses, instead of retrying forever.
            written = refused = 0
            rest: list[PositionFix] = []
            for n, row in enumerate(rows):
                try:
                    await self._write([row])
                except (DataError, IntegrityError):
                    refused += 1
                except Exception:
                    rest = fixes[n:]  # the database itself is failing now: retry these
                    break
                else:
                    written += 1
            self._in_flight = 0
            self.written += written
            self.refused += refused
            self._refused_log.warning(
                "refused", time.time(), "the database refused %d fix rows: %s", refused, exc
            )
            if not rest:
                return True
            self._requeue(rest)
            return False
        except Exception as exc:
            self._in_flight = 0
            self.state.failed(exc)
            self._requeue(fixes)
            return False
        self._in_flight = 0
        self.state.succeeded()
        self.written += count
        return True

    async def run(self) -> None:
        """Write until :meth:`stop`; then write what is left (bounded by the stop timeout)."""
        backoff = 0.25
        while not self._stopping:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self._flush_s)
            self._wake.clear()
            while self._buffer and not self._stopping:
                if await self.flush_once():
                    backoff = 0.25
                else:
                    await asyncio.sleep(backoff)
                    backoff = min(backoff * 2.0, 2.0)

    async def stop(self, task: asyncio.Task[None], timeout_s: float) -> None:
        """End :meth:`run` and write the remaining rows, giving up after ``timeout_s``."""
        self._stopping = True
        self._wake.set()
        await task
        deadline = time.monotonic() + timeout_s
        while self._buffer and time.monotonic() < deadline:
            if not await self.flush_once():
                break
        if self._buffer:
            log.warning("history writer stopped with %d fixes unwritten", len(self._buffer))
            self.dropped += len(self._buffer)
            self._buffer.clear()


class Centre:
    """The engine on the real clock with its timers, fed by :meth:`ingest_batch`."""

    def __init__(
        self, settings: CentreSettings, database: Database, clock: Clock = time.time
    ) -> None:
        self.settings = settings
        self.database = database
        self.clock = clock
        secret = settings.pseudonym_secret
        self._vehicle_id = (
            pseudonymiser(secret.get_secret_value().encode()) if secret is not None else None
        )
        self.engine = Engine(
            Registry(), settings.engine_settings(), (settings.method,), self._vehicle_id
        )
        self.registry = Registry()
        """The whole registry in the database (the engine gets the owned roads' part)."""
        self.registry_lock = asyncio.Lock()
        """Held from a registry change's transaction until the engine has the result."""
        self.sequences = SequenceTracker()
        self.ingest_stats = IngestStats()
        self.history = HistoryWriter(
            database,
            settings.history_buffer_size,
            settings.history_batch_size,
            settings.history_flush_s,
        )
        self.latest: dict[str, PositionFix] = {}
        """Latest fix per vehicle id, kept for ``vehicles_recent_s``."""
        self.last_advance = -math.inf
        self.started_at = math.nan
        self.calibrations_pending: deque[tuple[CalibrationAttempt, str]] = deque()
        self.calibrations_persisted = 0
        self.calibrations_dropped = 0
        self._calibration_lock = asyncio.Lock()
        self._listeners: list[FixListener] = []
        self._calibration_listeners: list[CalibrationListener] = []
        self._registry_listeners: list[RegistryListener] = []
        self.transport: Transport | None = None
        """Set by the zenoh bus while it runs; health and the AP routes read it."""
        self.feed: StatusReporter | None = None
        """Set by the WebSocket hub; health reads it."""
        self.calibration_attempts: Counter[tuple[str, bool]] = Counter()
        """Attempts per ``(subgrid_id, accepted)`` since start, timer and manual."""
        self._listener_log = RateLimitedLog(log)
        self._reject_log = RateLimitedLog(log)
        self._engine_aps: frozenset[str] = frozenset()
        self._all_aps: frozenset[str] = frozenset()
        self._calibration_state = FailureState(log, "calibration persistence")
        self._prune_state = FailureState(log, "history pruning")
        self._refresh_state = FailureState(log, "registry refresh")
        self._stack: contextlib.AsyncExitStack | None = None
        self._last_latest_prune = -math.inf

    # -- lifecycle -------------------------------------------------------------------

    async def start(self) -> None:
        """Load the registry, then start the history writer and the timers, in that order."""
        async with self.database.sessions() as session, session.begin():
            registry = await repository.load_registry(session)
        self.apply_registry(registry)
        self.started_at = self.clock()
        self.last_advance = self.started_at
        stack = self._stack = contextlib.AsyncExitStack()
        try:
            history_task = asyncio.create_task(self.history.run(), name="history writer")
            stack.push_async_callback(
                self.history.stop, history_task, self.settings.database_timeout_s
            )
            self.add_fix_listener(self.history)
            self._start_task(stack, "advance loop", self._advance_loop())
            # Stopped after its timer: what the last round produced is stored too.
            stack.push_async_callback(self._persist_calibrations)
            self._start_task(stack, "calibration timer", self._calibration_loop())
            self._start_task(stack, "history pruning", self._pruning_loop())
            if self.settings.registry_refresh_s > 0:
                self._start_task(stack, "registry refresh", self._refresh_loop())
        except BaseException:
            await self.stop()
            raise
        log.info(
            "centre started: %d roads, %d APs, %d subgrids; method %s",
            len(self.registry.roads),
            len(self.registry.aps),
            len(self.registry.subgrids),
            self.settings.method.value,
        )

    async def stop(self) -> None:
        """Stop the timers, the advance loop and the history writer, in reverse order."""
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

    def apply_registry(self, registry: Registry) -> None:
        """Hand the engine a new (validated) registry: the owned roads' part of it.

        λ, tracks, open windows and calibration samples carry over (``Engine.set_registry``).
        """
        self.registry = registry
        owned = self.settings.owned_roads
        if owned is not None:
            keep = set(owned)
            subgrids = tuple(s for s in registry.subgrids if s.road_id in keep)
            registry = Registry(
                tuple(r for r in registry.roads if r.road_id in keep),
                tuple(a for a in registry.aps if a.road_id in keep),
                subgrids,
                {s.subgrid_id: registry.geometry[s.subgrid_id] for s in subgrids},
            )
        owned_aps = {a.ap_id for a in registry.aps}
        self.engine.set_registry(
            registry, (a.mac for a in self.registry.aps if a.ap_id not in owned_aps)
        )
        self._engine_aps = frozenset(a.ap_id for a in registry.aps)
        self._all_aps = frozenset(a.ap_id for a in self.registry.aps)
        for listener in tuple(self._registry_listeners):
            try:
                listener(registry)
            except Exception:
                name = getattr(listener, "__qualname__", type(listener).__qualname__)
                self._listener_log.warning(
                    name, self.clock(), "registry listener %s failed", name, exc_info=True
                )

    @property
    def aps_online(self) -> frozenset[str]:
        """Ids of the APs whose agents are online (liveliness), as the transport sees it."""
        return frozenset() if self.transport is None else self.transport.aps_online

    @property
    def owned_aps(self) -> frozenset[str]:
        """Ids of the APs this centre positions (all registered APs without owned_roads)."""
        return self._engine_aps

    def add_registry_listener(self, listener: RegistryListener) -> Callable[[], None]:
        """Call ``listener`` with the engine's registry now and on every change; returns
        its remover."""
        self._registry_listeners.append(listener)
        listener(self.engine.registry)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._registry_listeners.remove(listener)

        return remove

    async def reload_registry(self) -> bool:
        """Load the registry from the database and apply it if it changed; True if it did."""
        async with self.registry_lock:
            async with self.database.sessions() as session, session.begin():
                registry = await repository.load_registry(session)
            if _layout(registry) == _layout(self.registry):
                return False  # at most a stored λ moved: the engine keeps its own
            self.apply_registry(registry)
            log.info(
                "registry reloaded: %d roads, %d APs, %d subgrids",
                len(registry.roads),
                len(registry.aps),
                len(registry.subgrids),
            )
            return True

    def lambda_of(self, subgrid_id: str) -> float | None:
        """The λ the engine ranges a subgrid with, or None when it does not position it."""
        try:
            return self.engine.lambda_of(subgrid_id)
        except KeyError:
            return None

    # -- ingest ----------------------------------------------------------------------

    def ingest_batch(
        self, payload: bytes | str | dict[str, Any], now: float | None = None
    ) -> IngestReport:
        """Validate one observation batch and feed its good observations to the engine.

        The batch is dropped as a whole for a bad envelope (``bad_json``, ``bad_version``,
        ``bad_schema``), an AP that is not registered (``unknown_ap``) or not on an owned
        road (``not_owned``), and a repeated ``(ap_id, boot, seq)`` (``duplicate``). Single
        observations are dropped for the wire causes (``bad_observation``, ``bad_mac``,
        ``bad_rssi``, ``bad_ts``), a capture time further than ``max_clock_skew_s`` from
        ``now`` (``clock_skew``) and the engine's causes (``late``, ``overflow``). Every
        cause is counted and logged at most once a minute.
        """
        now = self.clock() if now is None else now
        stats = self.ingest_stats
        try:
            batch = decode_raw_batch(payload)
        except BatchRejectedError as exc:
            return self._reject_batch(None, exc.cause, exc.detail, now)
        except RecursionError:
            # json.loads gives up on absurdly deep nesting with RecursionError, not ValueError.
            return self._reject_batch(None, "bad_json", "payload nests too deeply", now)
        ap_id = batch.ap_id
        if ap_id not in self._engine_aps:
            if ap_id in self._all_aps:
                why = f"ap_id: AP {ap_id!r} is on a road this centre does not position"
                return self._reject_batch(ap_id, "not_owned", why, now)
            return self._reject_batch(ap_id, "unknown_ap", f"ap_id: AP {ap_id!r} is unknown", now)
        if self.sequences.check(ap_id, batch.boot, batch.seq) is SeqVerdict.DUPLICATE:
            why = f"batch (boot {batch.boot}, seq {batch.seq}) of AP {ap_id!r} was seen before"
            return self._reject_batch(ap_id, "duplicate", why, now)
        report = IngestReport(ap_id, len(batch.obs), 0, batch.rejected)
        report.errors.extend(batch.errors[:_MAX_REPORT_ERRORS])
        skew = self.settings.max_clock_skew_s
        observe = self.engine.observe
        accepted = 0
        rejected = report.rejected
        lo, hi = now - skew, now + skew
        for mac, rssi, ts in batch.obs:
            if not lo <= ts <= hi:
                rejected["clock_skew"] += 1
                if len(report.errors) < _MAX_REPORT_ERRORS:
                    report.errors.append(
                        f"ts {ts!r} is {ts - now:+.1f} s from the centre's clock "
                        f"(limit ±{skew:g} s)"
                    )
                continue
            cause = observe(ap_id, mac, rssi, ts)
            if cause is None:
                accepted += 1
            else:
                rejected[cause] += 1
        report.accepted = accepted
        stats.batches += 1
        stats.observations += accepted
        for cause, count in rejected.items():
            stats.rejected[cause] += count
            # An example only when it cannot belong to another cause of this batch.
            example = f": {report.errors[0]}" if len(rejected) == 1 and report.errors else ""
            self._reject_log.warning(
                cause, now, "rejected %d observations of AP %s (%s)%s", count, ap_id, cause, example
            )
        return report

    def _reject_batch(self, ap_id: str | None, cause: str, detail: str, now: float) -> IngestReport:
        self.ingest_stats.rejected[cause] += 1
        self._reject_log.warning(
            cause,
            now,
            "rejected a batch from %s (%s): %s",
            ap_id or "an unknown sender",
            cause,
            detail,
        )
        report = IngestReport(ap_id, batch_cause=cause, detail=detail)
        report.rejected[cause] += 1
        return report

    # -- fixes -----------------------------------------------------------------------

    def add_fix_listener(self, listener: FixListener) -> Callable[[], None]:
        """Call ``listener`` with every batch of fixes from now on; returns its remover."""
        self._listeners.append(listener)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._listeners.remove(listener)

        return remove

    def advance(self, now: float) -> list[PositionFix]:
        """Close the windows due at ``now`` and hand their fixes to the listeners."""
        fixes = self.engine.advance(now)
        self.last_advance = now
        if fixes:
            latest = self.latest
            for fix in fixes:
                previous = latest.get(fix.mac)
                if fix.case == PREDICTED and previous is not None:
                    # Nobody heard the vehicle: its last fix stays what /v1/vehicles shows
                    # (and dates it), carrying the tracker's newer prediction.
                    latest[fix.mac] = dataclasses.replace(previous, filtered=fix.filtered)
                else:
                    latest[fix.mac] = fix
            for listener in tuple(self._listeners):
                try:
                    listener(fixes)
                except Exception:
                    name = getattr(listener, "__qualname__", type(listener).__qualname__)
                    self._listener_log.warning(
                        name, now, "fix listener %s failed", name, exc_info=True
                    )
        if now - self._last_latest_prune >= 5.0:
            self._last_latest_prune = now
            horizon = now - self.settings.vehicles_recent_s
            for mac in [m for m, f in self.latest.items() if f.ts < horizon]:
                del self.latest[mac]
        return fixes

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
                # Draft the next window during its grace period, a slice per tick, so that
                # at its deadline only the output is left to do (Engine.prepare).
                self.engine.prepare(self.clock(), limit=_DRAFTS_PER_TICK)
            except Exception:
                errors.warning("advance", now, "closing windows failed", exc_info=True)
            await asyncio.sleep(interval)

    # -- calibration -----------------------------------------------------------------

    async def calibrate_now(
        self, subgrid_id: str
    ) -> tuple[CalibrationAttempt, CalibrationRow | None] | None:
        """Calibrate one subgrid now and store the attempt; None if it is not positioned.

        Returns the attempt and its stored row (None when the subgrid was deleted in the
        meantime). When the database fails the attempt waits with the timer's attempts
        (stored on the timer's next success) and the database's exception propagates.
        """
        try:
            attempt = self.engine.calibrate(subgrid_id, self.clock())
        except KeyError:
            return None
        self._log_attempt(attempt, "manual")
        try:
            async with self.database.sessions() as session, session.begin():
                rows = await repository.record_calibrations(session, [attempt], "manual")
        except Exception:
            self._queue_attempt(attempt, "manual", logged=True)
            raise
        self.calibrations_persisted += 1
        return attempt, (rows[0] if rows else None)

    def add_calibration_listener(self, listener: CalibrationListener) -> Callable[[], None]:
        """Call ``listener`` with the attempts of every timer round; returns its remover."""
        self._calibration_listeners.append(listener)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._calibration_listeners.remove(listener)

        return remove

    def _queue_attempt(
        self, attempt: CalibrationAttempt, trigger: str, logged: bool = False
    ) -> None:
        if not logged:
            self._log_attempt(attempt, trigger)
        pending = self.calibrations_pending
        if len(pending) >= _MAX_PENDING_CALIBRATIONS:
            pending.popleft()
            self.calibrations_dropped += 1
        pending.append((attempt, trigger))

    def _log_attempt(self, attempt: CalibrationAttempt, trigger: str) -> None:
        result = attempt.result
        self.calibration_attempts[(attempt.subgrid_id, result.accepted)] += 1
        if result.accepted:
            log.info(
                "subgrid %s calibrated (%s): λ = %.3f", attempt.subgrid_id, trigger, result.lam
            )
        else:
            log.debug("subgrid %s calibration rejected: %s", attempt.subgrid_id, result.reason)

    async def _persist_calibrations(self, raise_errors: bool = False) -> None:
        async with self._calibration_lock:
            await self._persist_pending(raise_errors)

    async def _persist_pending(self, raise_errors: bool) -> None:
        pending = self.calibrations_pending
        if not pending:
            return
        items = list(pending)
        try:
            async with self.database.sessions() as session, session.begin():
                # In the order they were made, a run of one trigger at a time.
                for trigger, run in itertools.groupby(items, key=lambda item: item[1]):
                    attempts = [attempt for attempt, _trigger in run]
                    await repository.record_calibrations(session, attempts, trigger)
        except Exception as exc:
            self._calibration_state.failed(exc)
            if raise_errors:
                raise
            return
        self._calibration_state.succeeded()
        for _ in items:
            pending.popleft()
        self.calibrations_persisted += len(items)

    async def _calibration_loop(self) -> None:
        # The first round waits one interval, so the samples of a whole interval are there.
        await asyncio.sleep(self.settings.calibration_interval_s)
        tick = self.settings.calibration_tick_s
        while True:
            try:
                attempts = self.engine.calibrate_due(self.clock())
            except Exception:
                log.exception("calibration round failed")
                attempts = []
            for attempt in attempts:
                self._queue_attempt(attempt, "timer")
            if attempts:
                for listener in tuple(self._calibration_listeners):
                    try:
                        listener(attempts)
                    except Exception:
                        name = getattr(listener, "__qualname__", type(listener).__qualname__)
                        self._listener_log.warning(
                            name,
                            self.clock(),
                            "calibration listener %s failed",
                            name,
                            exc_info=True,
                        )
            await self._persist_calibrations()
            await asyncio.sleep(tick)

    # -- history and registry timers -------------------------------------------------

    async def prune_history(self) -> int:
        """Delete the fixes older than the retention; return how many."""
        cutoff = self.clock() - self.settings.history_retention_s
        async with self.database.sessions() as session, session.begin():
            deleted = await repository.prune_fixes(session, cutoff)
        if deleted:
            log.info("pruned %d fixes older than the retention", deleted)
        return deleted

    async def _pruning_loop(self) -> None:
        while True:
            try:
                await self.prune_history()
            except Exception as exc:
                self._prune_state.failed(exc)
            else:
                self._prune_state.succeeded()
            await asyncio.sleep(self.settings.history_prune_interval_s)

    async def _refresh_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.registry_refresh_s)
            try:
                await self.reload_registry()
            except Exception as exc:
                self._refresh_state.failed(exc)
            else:
                self._refresh_state.succeeded()

    # -- health ----------------------------------------------------------------------

    async def health(self) -> dict[str, Any]:
        """Database reachability and latency, engine lag, history and ingest counters."""
        database: dict[str, Any] = {"backend": self.database.backend}
        try:
            latency = await asyncio.wait_for(self.database.ping(), self.settings.database_timeout_s)
        except Exception as exc:
            database.update(ok=False, latency_ms=None, error=f"{type(exc).__name__}: {exc}")
        else:
            database.update(ok=True, latency_ms=round(latency * 1000.0, 3), error=None)
        now = self.clock()
        lag = max(0.0, now - self.last_advance)
        engine_ok = lag < max(1.0, 10 * self.settings.advance_interval_s)
        stats = self.engine.stats
        online = self.aps_online
        return {
            "status": "ok" if database["ok"] and engine_ok else "degraded",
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
            },
            "ingest": {
                "batches": self.ingest_stats.batches,
                "observations": self.ingest_stats.observations,
                "rejected": dict(sorted(self.ingest_stats.rejected.items())),
                "sequence_gaps": self.sequences.gaps,
                "sequence_recovered": self.sequences.recovered,
                "sequence_duplicates": self.sequences.duplicates,
            },
            "calibrations": {
                "accepted": stats.calibrations["accepted"],
                "rejected": stats.calibrations["rejected"],
                "persisted": self.calibrations_persisted,
                "pending": len(self.calibrations_pending),
                "dropped": self.calibrations_dropped,
            },
            "history": {
                "buffered": self.history.buffered,
                "capacity": self.history.capacity,
                "written": self.history.written,
                "dropped": self.history.dropped,
                "refused": self.history.refused,
                "failing": self.history.state.failing,
                "error": self.history.state.last_error,
            },
            "aps_online": sorted(online),
            "agents": {
                "registered": len(self._all_aps),
                "owned": len(self._engine_aps),
                "online": len(online),
                "owned_online": len(online & self._engine_aps),
            },
            "zenoh": {"enabled": False} if self.transport is None else self.transport.status(),
            "websocket": {} if self.feed is None else self.feed.status(),
        }
