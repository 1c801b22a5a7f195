"""The centre's zenoh side: batches in, fixes and probes out.

The keys and payloads are the wire contract (``docs/architecture.md``, "The wire contract").

:class:`ZenohBus` owns one zenoh session, configured from the settings
(:func:`session_config`), and on it

* the observation subscribers: one ``AdvancedSubscriber`` on ``rssi/v1/obs/**``, or, when
  the centre owns some roads, one per owned AP key (followed as the registry changes),
  with history for late and restarted agents (``detect_late_publishers``), heartbeat
  recovery of missed batches and subscriber detection, matching the agent's
  ``AdvancedPublisher`` (cache, miss detection, publisher detection). What cannot be
  recovered is reported by the miss listeners and counted;
* the liveliness subscriber on ``rssi/v1/ap/*`` (with history): the APs online;
* a publisher thread (:class:`Outbox`) that puts every fix on ``rssi/v1/pos/{mac}`` and
  the calibration rounds' probe commands on ``rssi/v1/probe/{ap_id}``, with congestion
  control BLOCK, so a slow zenoh link delays publication on that thread and never the
  event loop. Probe commands go before the fixes waiting, and a burst of fixes never
  pushes them out of the bounded queue.

Zenoh runs callbacks on its own threads. The sample callback only appends the key and the
payload to a deque bounded in batches (``zenoh_queue_size``) and in payload bytes
(``zenoh_queue_bytes``), dropping (and counting, by bound) a batch that would go beyond
either, and wakes the loop with ``call_soon_threadsafe`` when the deque was empty; a task
on the loop drains it into the ingest function given to :meth:`ZenohBus.start` (the
centre's ``ingest_batch``, the same code ``POST /v1/observations`` runs) with the AP id of
the key, so that a batch whose ``ap_id`` is not its key's is dropped (``key_mismatch``):
zenoh access control per key then binds an agent to its AP. A few milliseconds' worth per
turn of the loop, but one batch is ingested whole: a batch of 100,000 observations holds
the loop for its whole ingest (some 0.7 s of CPU).

The session must not be open to the network without zenoh authentication
(:func:`exposure_problem`): :meth:`ZenohBus.start` refuses a listener, a router or
multicast scouting beyond loopback unless the configuration file gives user/password or
mutual TLS, as the HTTP side refuses a non-loopback bind without tokens.

The bus knows nothing of the centre: the composition root (:func:`service.app.create_app`)
passes it the clock and the ingest function, registers :meth:`ZenohBus.follow_registry`
and :meth:`ZenohBus.send_probes` as the centre's listeners, :meth:`ZenohBus.publish` as a
sink of the fix fan-out, and gives the bus to the centre as its transport.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Final, Protocol

import zenoh
import zenoh.ext

from ap_agent.wire import (
    ap_id_from_key,
    liveliness_selector,
    obs_key,
    obs_selector,
    position_key,
    probe_key,
)
from ap_agent.zenoh_config import (
    configured_endpoints,
    describe_zenoh_error,
    endpoint_protocol,
    is_local_endpoint,
)
from ap_agent.zenoh_config import exposure_problem as config_exposure_problem
from ap_agent.zenoh_config import session_config as shared_session_config
from service.adapters.fanout import EncodedFix
from service.engine import CalibrationAttempt, Registry
from service.runtime import Clock, RateLimitedLog
from service.settings import CentreSettings

log = logging.getLogger(__name__)

_DRAIN_SLICE_S: Final = 0.004
"""Time (s) the drain task ingests for before it lets the other tasks of the loop run (the
advance loop, the WebSocket senders, HTTP): a backlog must not delay closing windows."""
_WAKE_FALLBACK_S: Final = 0.1
"""The drain task looks at the deque at least this often: a batch appended by one zenoh
thread while another saw the deque non-empty and the drain task emptied it in between
waits at most this long."""
_JSON: Final = zenoh.Encoding.APPLICATION_JSON
_BLOCK: Final = zenoh.CongestionControl.BLOCK


def session_config(settings: CentreSettings) -> zenoh.Config:
    """The session's configuration: the operator's file (if any) under the settings
    (:func:`ap_agent.zenoh_config.session_config`). Raises ``ValueError`` for an
    unreadable or invalid file or value."""
    explicit = settings.model_fields_set
    return shared_session_config(
        config_file=settings.zenoh_config_file,
        mode=settings.zenoh_mode,
        multicast_scouting=settings.zenoh_scouting,
        listen=settings.zenoh_listen,
        connect=settings.zenoh_connect,
        listen_explicit="zenoh_listen" in explicit,
    )


CONFIG_SETTING: Final = "RSSI_ZENOH_CONFIG_FILE (--zenoh-config-file)"


def exposure_problem(settings: CentreSettings) -> str | None:
    """Why the centre must not open zenoh as configured, in one line, or None when it may:
    a listener, a connect endpoint or multicast scouting beyond loopback without zenoh
    authentication (:func:`ap_agent.zenoh_config.exposure_problem`), or a configuration
    that does not load."""
    try:
        config = session_config(settings)
    except ValueError as exc:
        return f"invalid zenoh configuration: {exc}"
    return config_exposure_problem(config, CONFIG_SETTING)


def _plaintext_links(config: zenoh.Config) -> list[str]:
    """Endpoints beyond loopback that are not encrypted."""
    return [
        endpoint
        for key in ("listen/endpoints", "connect/endpoints")
        for endpoint in configured_endpoints(config, key)
        if not is_local_endpoint(endpoint) and endpoint_protocol(endpoint) not in ("tls", "quic")
    ]


class IngestFunction(Protocol):
    """The centre's ``ingest_batch_sliced``: one payload, the time, the AP id of its key
    and when the batch arrived; awaited, it may let the loop run while a large batch goes
    in."""

    def __call__(
        self, payload: bytes, now: float, *, key_ap_id: str, arrived_at: float
    ) -> Awaitable[object]: ...


ExpiredFunction = Callable[[str, float, float], bool]
"""The centre's ``batch_expired``: whether a batch of an AP (the id of its key) that
arrived at a time and still waits at another (s since the epoch) can feed no window."""


Put = Callable[[str, str], None]
"""Puts one ``(key, payload)`` sample (on the publisher thread; may block)."""


class Outbox:
    """A thread that puts ``(key, payload)`` pairs with ``put``: probe commands first, then
    fixes, each kind in its order.

    :meth:`offer_fixes` and :meth:`offer_probes` (on the loop) never block. At most
    ``capacity`` puts wait; beyond it the oldest fixes are dropped (counted), and probe
    commands only when nothing but probe commands waits.
    """

    def __init__(self, put: Put, capacity: int) -> None:
        self._put = put
        self._capacity = capacity
        self._fixes: deque[tuple[str, str]] = deque()
        self._probes: deque[tuple[str, str]] = deque()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self.published = 0
        self.dropped = 0
        self.errors = 0
        self._failing = False
        self._thread = threading.Thread(target=self._run, name="rssi-centre-zenoh-put")
        self._thread.start()

    @property
    def depth(self) -> int:
        """Puts waiting."""
        return len(self._fixes) + len(self._probes)

    def offer_fixes(self, items: Sequence[tuple[str, str]]) -> None:
        """Queue fixes' ``(key, payload)`` pairs behind those waiting."""
        with self._lock:
            self._fixes.extend(items)
            self._trim()
        self._wake.set()

    def offer_probes(self, items: Sequence[tuple[str, str]]) -> None:
        """Queue probe commands' ``(key, payload)`` pairs ahead of the fixes waiting."""
        with self._lock:
            self._probes.extend(items)
            self._trim()
        self._wake.set()

    def _trim(self) -> None:
        """Drop the oldest fixes, then the oldest probe commands, beyond the capacity."""
        excess = len(self._fixes) + len(self._probes) - self._capacity
        if excess <= 0:
            return
        self.dropped += excess
        for queue in (self._fixes, self._probes):
            n = min(excess, len(queue))
            for _ in range(n):
                queue.popleft()
            excess -= n

    def _run(self) -> None:
        fixes, probes = self._fixes, self._probes
        put = self._put
        while True:
            self._wake.wait()
            self._wake.clear()
            while True:
                with self._lock:
                    if probes:
                        key, payload = probes.popleft()
                    elif fixes:
                        key, payload = fixes.popleft()
                    else:
                        break
                try:
                    put(key, payload)
                except zenoh.ZError as exc:
                    self.errors += 1
                    if not self._failing:
                        self._failing = True
                        log.warning("zenoh put failing: %s", describe_zenoh_error(exc))
                    continue
                if self._failing:
                    self._failing = False
                    log.info("zenoh put recovered")
                self.published += 1
            if self._stop:
                return

    def close(self, timeout_s: float) -> None:
        """Put what waits (for at most ``timeout_s`` s), then end the thread; what is left
        then is dropped and counted (a put in progress is waited for)."""
        self._stop = True
        self._wake.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            with self._lock:
                left = len(self._fixes) + len(self._probes)
                self._fixes.clear()
                self._probes.clear()
            self.dropped += left
            log.warning("zenoh publisher stopped with %d puts unsent", left)
            self._thread.join()


class ZenohBus:
    """The centre's zenoh session and everything declared on it (see the module)."""

    def __init__(self, settings: CentreSettings, clock: Clock = time.time) -> None:
        """Nothing opens before :meth:`start`; ``clock`` gives the time now (s since the
        epoch) for ingest, probe commands and logs."""
        self.settings = settings
        self._clock = clock
        self._prefix = settings.key_prefix
        self._capacity = settings.zenoh_queue_size
        self._byte_budget = settings.zenoh_queue_bytes
        self._max_batch_bytes = settings.zenoh_max_batch_bytes
        self._queue: deque[tuple[str, bytes, float]] = deque()
        """Key, payload and arrival time (s since the epoch) of each batch waiting."""
        # Payload bytes queued are ``_bytes_in - _bytes_out``: the callbacks add (under
        # ``_lock``), the drain task alone subtracts, so neither waits for the other; a
        # callback that reads ``_bytes_out`` a moment stale only sees the deque fuller.
        self._bytes_in = 0
        self._bytes_out = 0
        self._obs_prefix = obs_key("", settings.key_prefix)
        self._event = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session: zenoh.Session | None = None
        self._outbox: Outbox | None = None
        self._subscribers: dict[str, tuple[Any, Any]] = {}
        self._alive_subscriber: Any = None
        self._online: set[str] = set()
        self._online_frozen: frozenset[str] = frozenset()
        self._drain_task: asyncio.Task[None] | None = None
        self._lock = threading.Lock()
        self._errors = RateLimitedLog(log)
        self.received = 0
        """Batches taken from the deque: ingested, or expired (below)."""
        self.dropped = 0
        """Batches dropped by the callback: too large, or the deque was full, in batches or
        in bytes."""
        self.dropped_full = 0
        """Of those, batches dropped because ``zenoh_queue_size`` batches waited."""
        self.dropped_bytes = 0
        """Of those, batches whose payload would have taken the bytes waiting beyond
        ``zenoh_queue_bytes`` (a payload larger than that alone included)."""
        self.dropped_too_large = 0
        """Of those, batches larger than ``zenoh_max_batch_bytes`` on their own."""
        self.dropped_payload_bytes = 0
        """The payload bytes of every batch dropped."""
        self.missed = 0
        """Batches the miss listeners reported as lost for good (not recoverable)."""
        self.expired = 0
        """Batches dropped unread by the drain: they waited until every window they could
        feed had closed (the centre's ``batch_expired``)."""
        self.probes_sent = 0
        self.fixes_offered = 0

    # -- lifecycle -----------------------------------------------------------------------

    async def start(self, ingest: IngestFunction, expired: ExpiredFunction | None = None) -> None:
        """Open the session, declare the liveliness subscriber, start the publisher thread
        and the drain task, which hands every batch received to ``ingest(payload, now,
        key_ap_id=..., arrived_at=...)``, except those that ``expired(key_ap_id,
        arrived_at, now)`` says can feed no window any more (dropped unread and counted: a
        centre that has fallen behind spends its time on batches that still count).

        The observation subscribers follow :meth:`follow_registry`, which the composition
        root registers with the centre once this has returned. Raises ``RuntimeError``
        when the configuration would open zenoh to the network without authentication
        (:func:`exposure_problem`) or the session cannot be opened.
        """
        self._loop = asyncio.get_running_loop()
        problem = exposure_problem(self.settings)
        if problem is not None:
            raise RuntimeError(problem)
        config = session_config(self.settings)
        for endpoint in _plaintext_links(config):
            log.warning(
                "zenoh link %s is not encrypted: batches and fixes cross the network in the "
                "clear (authenticated, but readable); use tls/ endpoints",
                endpoint,
            )
        try:
            session = await asyncio.to_thread(zenoh.open, config)
        except zenoh.ZError as exc:
            raise RuntimeError(f"cannot open zenoh: {describe_zenoh_error(exc)}") from None
        self._session = session
        try:
            self._outbox = Outbox(self.put, self.settings.zenoh_publish_queue_size)
            self._alive_subscriber = session.liveliness().declare_subscriber(
                liveliness_selector(self._prefix), self._on_alive, history=True
            )
            self._drain_task = asyncio.create_task(
                self._drain(ingest, expired), name="zenoh ingest"
            )
        except BaseException:
            await self.stop()
            raise
        log.info(
            "zenoh %s session open: listening on %s, connecting to %s; %s",
            self.settings.zenoh_mode,
            ", ".join(self.settings.zenoh_listen) or "nothing",
            ", ".join(self.settings.zenoh_connect) or "nothing",
            "all observation keys" if self.settings.owned_roads is None else "the owned APs' keys",
        )

    async def stop(self) -> None:
        """Undeclare everything, stop the drain task and the publisher, close the session.

        Runs before the event loop closes (zenoh's callback threads must not outlive it).
        Fixes and probe commands still waiting are put for at most ``zenoh_stop_timeout_s``.
        """
        for key in list(self._subscribers):
            self._undeclare_subscriber(key)
        if self._alive_subscriber is not None:
            self._undeclare(self._alive_subscriber)
            self._alive_subscriber = None
        if self._drain_task is not None:
            self._drain_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._drain_task
            self._drain_task = None
        if self._outbox is not None:
            outbox, self._outbox = self._outbox, None
            await asyncio.to_thread(outbox.close, self.settings.zenoh_stop_timeout_s)
        session, self._session = self._session, None
        if session is not None:
            await asyncio.to_thread(session.close)
            log.info("zenoh session closed")

    # -- observations --------------------------------------------------------------------

    def follow_registry(self, registry: Registry) -> None:
        """Subscribe to the keys this centre should hear: all, or the owned APs' (a
        registry listener, on the loop)."""
        if self._session is None:
            return
        if self.settings.owned_roads is None:
            wanted = {obs_selector(self._prefix)}
        else:
            wanted = {obs_key(ap.ap_id, self._prefix) for ap in registry.aps}
        current = set(self._subscribers)
        for key in sorted(current - wanted):
            self._undeclare_subscriber(key)
        for key in sorted(wanted - current):
            self._declare_subscriber(key)
        if current and current != wanted:
            log.info("zenoh: now subscribed to %d observation keys", len(wanted))

    def _declare_subscriber(self, key: str) -> None:
        assert self._session is not None
        subscriber = zenoh.ext.declare_advanced_subscriber(
            self._session,
            key,
            self._on_sample,
            history=zenoh.ext.HistoryConfig(
                detect_late_publishers=True, max_samples=self.settings.zenoh_history_samples
            ),
            recovery=zenoh.ext.RecoveryConfig(heartbeat=True, periodic_queries=None),
            subscriber_detection=True,
        )
        misses = subscriber.sample_miss_listener(self._on_miss)
        self._subscribers[key] = (subscriber, misses)

    def _undeclare_subscriber(self, key: str) -> None:
        subscriber, misses = self._subscribers.pop(key)
        self._undeclare(misses)
        self._undeclare(subscriber)

    @staticmethod
    def _undeclare(entity: Any) -> None:
        try:
            entity.undeclare()
        except zenoh.ZError as exc:
            log.debug("undeclare failed: %s", describe_zenoh_error(exc))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: append the key and payload, or drop them (counted) when the
        payload is larger than ``zenoh_max_batch_bytes``, the deque holds
        ``zenoh_queue_size`` batches or they would take it beyond ``zenoh_queue_bytes``;
        wake the loop if the deque was empty. Never waits: the lock is held for this
        bookkeeping only (by the callbacks; the loop never takes it on the hot path), and
        the payload is copied outside it."""
        payload = sample.payload
        size = len(payload)
        queue = self._queue
        with self._lock:
            if size > self._max_batch_bytes:
                # Not one batch of an agent (its max_batch observations fit), and decoding
                # it would hold the loop: the HTTP body limit, on zenoh.
                self.dropped += 1
                self.dropped_too_large += 1
                self.dropped_payload_bytes += size
                return
            full = len(queue) >= self._capacity
            if full or self._bytes_in - self._bytes_out + size > self._byte_budget:
                self.dropped += 1
                self.dropped_payload_bytes += size
                if full:
                    self.dropped_full += 1
                else:
                    self.dropped_bytes += 1
                return
            self._bytes_in += size  # reserved before the copy, which is outside the lock
        item = (str(sample.key_expr), payload.to_bytes(), self._clock())
        was_empty = not queue
        queue.append(item)
        if was_empty:
            self._wake()

    def _wake(self) -> None:
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(self._event.set)

    def _on_miss(self, miss: zenoh.ext.Miss) -> None:
        """Zenoh thread: samples of one publisher lost for good (beyond its cache)."""
        with self._lock:
            self.missed += miss.nb
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._log_miss, miss.nb)

    def _log_miss(self, count: int) -> None:
        self._errors.warning(
            "miss",
            self._clock(),
            "zenoh: %d observation batches could not be recovered from their agent",
            count,
        )

    async def _drain(self, ingest: IngestFunction, expired: ExpiredFunction | None) -> None:
        queue = self._queue
        event = self._event
        clock = self._clock
        timer = time.perf_counter
        prefix = self._obs_prefix
        cut = len(prefix)
        while True:
            if not queue:
                event.clear()
                if not queue:
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(_WAKE_FALLBACK_S):
                            await event.wait()
                continue
            now = clock()
            until = timer() + _DRAIN_SLICE_S
            count = 0
            while queue:
                key, payload, arrived_at = queue.popleft()
                self._bytes_out += len(payload)
                count += 1
                # What follows {prefix}/v1/obs/: an AP id, or (a deeper key) no AP's.
                key_ap_id = key[cut:] if key.startswith(prefix) else key
                if expired is not None and expired(key_ap_id, arrived_at, now):
                    self.expired += 1
                else:
                    try:
                        await ingest(payload, now, key_ap_id=key_ap_id, arrived_at=arrived_at)
                    except Exception:
                        self._errors.warning(
                            "ingest", now, "ingesting a batch failed", exc_info=True
                        )
                if count % 8 == 0 and timer() >= until:
                    break
            self.received += count
            await asyncio.sleep(0)

    @property
    def queue_depth(self) -> int:
        return len(self._queue)

    @property
    def queue_bytes(self) -> int:
        """Payload bytes waiting in the deque."""
        return self._bytes_in - self._bytes_out

    # -- liveliness ----------------------------------------------------------------------

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: an agent's token appeared or went; the loop updates the set."""
        ap_id = ap_id_from_key(str(sample.key_expr))
        online = sample.kind == zenoh.SampleKind.PUT
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._alive_changed, ap_id, online)

    def _alive_changed(self, ap_id: str, online: bool) -> None:
        if online and ap_id not in self._online:
            self._online.add(ap_id)
            log.info("AP %s online", ap_id)
        elif not online and ap_id in self._online:
            self._online.discard(ap_id)
            log.info("AP %s offline", ap_id)
        else:
            return
        self._online_frozen = frozenset(self._online)

    @property
    def aps_online(self) -> frozenset[str]:
        """Ids of the APs whose agents hold a liveliness token now."""
        return self._online_frozen

    # -- fixes and probes ----------------------------------------------------------------

    def put(self, key: str, payload: str) -> None:
        """Put one JSON sample with congestion control BLOCK (on the publisher thread)."""
        session = self._session
        if session is None:
            raise zenoh.ZError("the zenoh session is closed")
        session.put(key, payload, encoding=_JSON, congestion_control=_BLOCK)

    def publish(self, encoded: Sequence[EncodedFix]) -> None:
        """Queue each fix for ``rssi/v1/pos/{mac}`` (on the loop; never blocks)."""
        outbox = self._outbox
        if outbox is None or not self.settings.zenoh_publish_fixes:
            return
        prefix = self._prefix
        outbox.offer_fixes([(position_key(fix.mac, prefix), text) for fix, text in encoded])
        self.fixes_offered += len(encoded)

    def send_probes(self, attempts: Sequence[CalibrationAttempt]) -> None:
        """A calibration round: ask each calibrated subgrid's peer APs to transmit probe
        frames now (a ``put`` on ``rssi/v1/probe/{ap_id}``), once per AP per round, so
        the reference APs have fresh AP-to-AP samples for the next round."""
        outbox = self._outbox
        if outbox is None:
            return
        subgrids_of: dict[str, list[str]] = {}
        for attempt in attempts:
            for ap_id in attempt.peer_ap_ids.values():
                subgrids_of.setdefault(ap_id, []).append(attempt.subgrid_id)
        at = self._clock()
        items = [
            (
                probe_key(ap_id, self._prefix),
                json.dumps({"ap_id": ap_id, "subgrids": sorted(subgrids), "at": at}),
            )
            for ap_id, subgrids in sorted(subgrids_of.items())
        ]
        outbox.offer_probes(items)
        self.probes_sent += len(items)
        log.debug("probe commands sent to %d APs", len(items))

    # -- health --------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The session's links and the bus's counters, for ``/v1/health``."""
        session = self._session
        links = {"router": 0, "peer": 0, "client": 0}
        if session is not None:
            with contextlib.suppress(zenoh.ZError):
                for transport in session.info.transports():
                    kind = str(transport.whatami).lower()
                    links[kind] = links.get(kind, 0) + 1
        outbox = self._outbox
        return {
            "enabled": True,
            "mode": self.settings.zenoh_mode,
            "session_open": session is not None,
            "routers": links["router"],
            "peers": links["peer"],
            "clients": links["client"],
            "subscriptions": len(self._subscribers),
            "batches_received": self.received,
            "queue_depth": len(self._queue),
            "queue_capacity": self._capacity,
            "queue_dropped": self.dropped,
            "queue_dropped_full": self.dropped_full,
            "queue_dropped_bytes": self.dropped_bytes,
            "queue_dropped_too_large": self.dropped_too_large,
            "queue_dropped_payload_bytes": self.dropped_payload_bytes,
            "queue_bytes": self.queue_bytes,
            "queue_bytes_capacity": self._byte_budget,
            "batches_missed": self.missed,
            "queue_expired": self.expired,
            "fixes_offered": self.fixes_offered,
            "puts": 0 if outbox is None else outbox.published,
            "publish_queue": 0 if outbox is None else outbox.depth,
            "publish_dropped": 0 if outbox is None else outbox.dropped,
            "publish_errors": 0 if outbox is None else outbox.errors,
            "probes_sent": self.probes_sent,
        }
