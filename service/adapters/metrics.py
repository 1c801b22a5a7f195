"""``/metrics`` in the Prometheus text format (prometheus-client).

Nothing on the hot path is instrumented: :class:`CentreCollector` reads the counters the
runtime, the zenoh bus and the WebSocket hub keep anyway, at scrape time. Each app has a
:class:`~prometheus_client.CollectorRegistry` of its own (never the global one), so a
process can run several apps (tests do). No label ever holds a vehicle MAC: labels are
causes, fusion cases, methods, subgrid and road ids.

Metrics (all prefixed ``rssi_``): observations and batches accepted and rejected by
cause (every :class:`~ap_agent.wire.RejectCause` from the start, at 0 until it happens),
batch sequence gaps, recoveries and duplicates, unrecoverable zenoh misses, fixes by
method and case, windows, the zenoh ingest queue and publisher, calibration attempts and
λ per subgrid, the tracker's learnt exponent shift per road, probe commands, WebSocket
clients and drops, fixes the live stream could not serialize, the history buffer, APs
online.
"""

from __future__ import annotations

from collections.abc import Iterator

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from ap_agent.wire import RejectCause
from service.adapters.fanout import FixFanout
from service.adapters.http import CentreDep, Read
from service.adapters.ws import WebSocketHub
from service.runtime import Centre


class CentreCollector(Collector):
    """Collects the centre's counters when Prometheus scrapes (the app must be running)."""

    def __init__(self, centre: Centre, hub: WebSocketHub, fanout: FixFanout) -> None:
        self._centre = centre
        self._hub = hub
        self._fanout = fanout

    def collect(self) -> Iterator[Metric]:
        centre = self._centre
        stats = centre.ingest_stats
        engine = centre.engine.stats

        batches = CounterMetricFamily(
            "rssi_batches_accepted", "Observation batches ingested (zenoh and HTTP)."
        )
        batches.add_metric([], stats.batches)
        yield batches
        accepted = CounterMetricFamily(
            "rssi_observations_accepted", "Observations the engine took (vehicles and AP-to-AP)."
        )
        accepted.add_metric([], stats.observations)
        yield accepted
        rejected = CounterMetricFamily(
            "rssi_rejected",
            "Rejects by cause: whole batches for bad_json, bad_version, bad_schema, "
            "unknown_ap, not_owned and duplicate; single observations for the others.",
            labels=["cause"],
        )
        # Every cause from the start, at 0 until it happens: a rate or an alert on a cause
        # needs the series before its first reject.
        counts = stats.rejected
        for cause in [*RejectCause, *sorted(set(counts) - set(RejectCause))]:
            rejected.add_metric([str(cause)], counts.get(cause, 0))
        yield rejected

        sequences = centre.sequences
        for name, value, text in (
            (
                "rssi_sequence_gaps",
                sequences.gaps,
                "Batches lost for good: missing, and past the agents' recovery horizon.",
            ),
            ("rssi_sequence_recovered", sequences.recovered, "Missing batches that came later."),
            ("rssi_sequence_duplicates", sequences.duplicates, "Batches received again."),
        ):
            family = CounterMetricFamily(name, text)
            family.add_metric([], value)
            yield family
        outstanding = GaugeMetricFamily(
            "rssi_sequence_outstanding", "Missing batches not recovered (yet)."
        )
        outstanding.add_metric([], sequences.outstanding)
        yield outstanding

        fixes = CounterMetricFamily(
            "rssi_fixes", "Fixes emitted by method and fusion case.", labels=["method", "case"]
        )
        for key, count in sorted(engine.fixes.items()):
            method, _, case = key.partition(":")
            fixes.add_metric([method, case], count)
        yield fixes
        windows = CounterMetricFamily("rssi_windows_closed", "Vehicle windows closed.")
        windows.add_metric([], engine.windows_closed)
        yield windows
        # What admission, the track bounds and restart recovery did (EngineStats).
        for name, value, text in (
            (
                "rssi_vehicles_evicted",
                engine.vehicles_evicted,
                "Vehicles evicted, least-evidenced first, to make room under max_vehicles.",
            ),
            (
                "rssi_tracks_forgotten",
                engine.tracks_forgotten,
                "Vehicles forgotten after track_idle_s unheard.",
            ),
            (
                "rssi_predictions_dropped",
                engine.predictions_dropped,
                "Predictions not made: more vehicles were due than max_predictions_per_window.",
            ),
            (
                "rssi_windows_unplaced",
                engine.windows_unplaced,
                "Closed windows heard only by APs of no subgrid: no fix.",
            ),
            (
                "rssi_recovered_samples",
                engine.recovered_samples,
                "Samples resent after a restart for windows from before it, kept for recovery.",
            ),
            (
                "rssi_windows_recovered",
                engine.windows_recovered,
                "Windows from before a restart positioned afterwards (recovered fixes).",
            ),
        ):
            family = CounterMetricFamily(name, text)
            family.add_metric([], value)
            yield family
        kept = GaugeMetricFamily("rssi_vehicles", "Vehicles kept (admitted) now.")
        kept.add_metric([], centre.engine.vehicles)
        yield kept
        drafts = CounterMetricFamily(
            "rssi_window_drafts",
            "Windows drafted ahead of their close, by outcome: used as drafted, or stale "
            "(recomputed at the close: a sample arrived, or λ or the registry changed).",
            labels=["outcome"],
        )
        for outcome in ("used", "stale"):
            drafts.add_metric([outcome], engine.drafts[outcome])
        yield drafts
        open_windows = GaugeMetricFamily("rssi_open_windows", "Vehicle windows open now.")
        open_windows.add_metric([], centre.engine.open_windows)
        yield open_windows
        lag = GaugeMetricFamily("rssi_engine_lag_seconds", "Time since windows were closed.")
        lag.add_metric([], max(0.0, centre.clock() - centre.last_advance))
        yield lag

        yield from self._zenoh()
        yield from self._calibration()
        yield from self._websocket()
        yield from self._history()

        online = GaugeMetricFamily("rssi_aps_online", "APs whose agent holds a liveliness token.")
        online.add_metric([], len(centre.aps_online))
        yield online
        registered = GaugeMetricFamily(
            "rssi_aps_registered",
            "APs in the registry, and those this centre positions.",
            labels=["scope"],
        )
        registered.add_metric(["registered"], len(centre.registry.aps))
        registered.add_metric(["owned"], len(centre.owned_aps))
        yield registered

    def _zenoh(self) -> Iterator[Metric]:
        status = self._centre.transport.status() if self._centre.transport is not None else {}
        for name, key, text in (
            ("rssi_zenoh_batches_received", "batches_received", "Batches taken from zenoh."),
            ("rssi_zenoh_queue_dropped", "queue_dropped", "Batches dropped: ingest queue full."),
            ("rssi_zenoh_batches_missed", "batches_missed", "Batches lost beyond recovery."),
            (
                "rssi_zenoh_queue_expired",
                "queue_expired",
                "Batches dropped unread: they waited in the ingest queue until every window "
                "they could feed had closed.",
            ),
            ("rssi_zenoh_puts", "puts", "Fixes and probe commands put on zenoh."),
            ("rssi_zenoh_publish_dropped", "publish_dropped", "Puts dropped: publisher full."),
            ("rssi_zenoh_publish_errors", "publish_errors", "Puts that failed."),
            ("rssi_probes_sent", "probes_sent", "Probe commands sent to APs."),
        ):
            family = CounterMetricFamily(name, text)
            family.add_metric([], status.get(key, 0))
            yield family
        for name, key, text in (
            ("rssi_zenoh_queue_depth", "queue_depth", "Batches waiting to be ingested."),
            ("rssi_zenoh_queue_capacity", "queue_capacity", "Ingest queue bound."),
            ("rssi_zenoh_publish_queue", "publish_queue", "Puts waiting for the publisher."),
            ("rssi_zenoh_subscriptions", "subscriptions", "Observation keys subscribed."),
        ):
            gauge = GaugeMetricFamily(name, text)
            gauge.add_metric([], status.get(key, 0))
            yield gauge

    def _calibration(self) -> Iterator[Metric]:
        centre = self._centre
        attempts = CounterMetricFamily(
            "rssi_calibration_attempts",
            "Calibration attempts per subgrid (timer and manual).",
            labels=["subgrid_id", "result"],
        )
        for (subgrid_id, ok), count in sorted(centre.calibration_attempts.items()):
            attempts.add_metric([subgrid_id, "accepted" if ok else "rejected"], count)
        yield attempts
        lam = GaugeMetricFamily(
            "rssi_calibration_lambda",
            "λ each positioned subgrid is ranged with now.",
            labels=["subgrid_id"],
        )
        for subgrid in centre.engine.registry.subgrids:
            value = centre.lambda_of(subgrid.subgrid_id)
            if value is not None:
                lam.add_metric([subgrid.subgrid_id], value)
        yield lam
        shift = GaugeMetricFamily(
            "rssi_tracker_exponent_shift",
            "How far the tracker's path-loss exponent, learnt from its well-localised "
            "vehicles, is from the calibration's, per road (a large shift: the calibration "
            "does not fit the road's vehicles).",
            labels=["road_id"],
        )
        for road_id, value in sorted(centre.engine.tracker_exponent_shifts().items()):
            shift.add_metric([road_id], value)
        yield shift
        pending = GaugeMetricFamily(
            "rssi_calibrations_pending", "Calibration attempts not yet stored."
        )
        pending.add_metric([], len(centre.calibrations_pending))
        yield pending

    def _websocket(self) -> Iterator[Metric]:
        hub = self._hub
        clients = GaugeMetricFamily("rssi_ws_clients", "WebSocket clients connected now.")
        clients.add_metric([], len(hub.clients))
        yield clients
        for name, value, text in (
            ("rssi_ws_connections", hub.connected, "WebSocket clients accepted."),
            ("rssi_ws_refused", hub.refused, "WebSocket clients refused (token, filters)."),
            ("rssi_ws_messages_sent", hub.sent, "Fixes sent to WebSocket clients."),
            ("rssi_ws_dropped", hub.dropped, "Fixes dropped for slow WebSocket clients."),
        ):
            family = CounterMetricFamily(name, text)
            family.add_metric([], value)
            yield family
        encode_errors = CounterMetricFamily(
            "rssi_fix_encode_errors",
            "Fixes left out of the live stream (WebSocket and zenoh): a non-finite number, "
            "or a value JSON cannot carry.",
        )
        encode_errors.add_metric([], self._fanout.encode_errors)
        yield encode_errors

    def _history(self) -> Iterator[Metric]:
        writer = self._centre.history
        history = {} if writer is None else writer.status()
        for name, key, text in (
            ("rssi_history_buffered", "buffered", "Fixes waiting to be written."),
            ("rssi_history_capacity", "capacity", "History buffer bound."),
        ):
            gauge = GaugeMetricFamily(name, text)
            gauge.add_metric([], history.get(key, 0))
            yield gauge
        for name, key, text in (
            ("rssi_history_written", "written", "Fixes written to the history."),
            ("rssi_history_dropped", "dropped", "Fixes dropped: buffer full or stop."),
            ("rssi_history_refused", "refused", "Fix rows the database refused."),
        ):
            family = CounterMetricFamily(name, text)
            family.add_metric([], history.get(key, 0))
            yield family
        failing = GaugeMetricFamily("rssi_history_failing", "1 while history writes fail.")
        failing.add_metric([], 1.0 if history.get("failing") else 0.0)
        yield failing


def metrics_registry(centre: Centre, hub: WebSocketHub, fanout: FixFanout) -> CollectorRegistry:
    """A registry of its own with the centre's collector (the app's lifespan builds it)."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(CentreCollector(centre, hub, fanout))
    return registry


router = APIRouter()


@router.get("/metrics", dependencies=[Read], include_in_schema=False)
async def metrics(request: Request, _centre: CentreDep) -> Response:
    """The Prometheus exposition of the centre's counters (needs a read token when reads
    do; Prometheus sends it as ``Authorization: Bearer``)."""
    registry: CollectorRegistry = request.app.state.metrics
    return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)
