"""The composition root: settings in, a runnable FastAPI app out (STYLE.md 8).

:func:`create_app` builds everything; the app's lifespan opens the database, applies the
migrations, starts the :class:`~service.runtime.Centre` (engine, history writer, advance
loop, calibration, pruning and registry timers), then the zenoh bus
(:class:`~service.adapters.zenoh_bus.ZenohBus`) and the live fan-out of fixes to the
WebSocket hub and zenoh, and on shutdown (SIGTERM, Ctrl-C) stops them in reverse order:
zenoh is undeclared and closed before the event loop ends, then the centre, then the
database. The dashboard is served at ``/``, Prometheus metrics at ``/metrics``.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from importlib.metadata import version
from typing import Any

import yaml
from fastapi import FastAPI
from fastapi.routing import APIRoute

from service.adapters import metrics, ws
from service.adapters.fanout import FixFanout, FixSink
from service.adapters.http import operations, registry
from service.adapters.http.auth import TokenAuth
from service.adapters.http.dashboard import mount_dashboard
from service.adapters.http.errors import install_error_handlers
from service.adapters.sql.migrate import upgrade
from service.adapters.sql.session import Database
from service.runtime import Centre
from service.settings import CentreSettings

log = logging.getLogger(__name__)

DESCRIPTION = """\
Locates slow road vehicles from the Wi-Fi probe RSSI heard by roadside APs (the method of
CN109375168A). Keeps the road registry, recalibrates the path-loss exponent λ per subgrid
on a timer, and serves fixes and their history.

Authentication: `Authorization: Bearer <token>` or `?token=<token>`. Write endpoints need
a write token whenever any token is configured; reads need a read or write token whenever
a read token is configured. Errors are `{"detail": "..."}`.
"""


def _operation_id(route: APIRoute) -> str:
    # The endpoint function's name: stable, readable, and unique across the app.
    return route.name


def create_app(settings: CentreSettings) -> FastAPI:
    """The centre's app for ``settings``; nothing starts until its lifespan runs."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        database = Database(settings.database_url, settings.database_timeout_s)
        log.info("database %s", database.display_url())
        async with AsyncExitStack() as stack:
            stack.push_async_callback(database.dispose)
            if settings.migrate_on_start:
                await upgrade(database)
            centre = Centre(settings, database)
            await centre.start()
            stack.push_async_callback(centre.stop)
            app.state.centre = centre
            hub: ws.WebSocketHub = app.state.hub
            centre.feed = hub
            app.state.metrics = metrics.metrics_registry(centre, hub)
            sinks: list[FixSink] = [hub.offer]
            publishing = False
            if settings.zenoh_enabled:
                # Imported here: an app without zenoh (tests, `openapi`) never loads it.
                from service.adapters.zenoh_bus import ZenohBus

                bus = ZenohBus(settings, centre)
                await bus.start()
                stack.push_async_callback(bus.stop)
                sinks.append(bus.publish)
                publishing = settings.zenoh_publish_fixes
            fanout = FixFanout(sinks, lambda: publishing or bool(hub.clients))
            stack.callback(centre.add_fix_listener(fanout))
            try:
                yield
            finally:
                log.info("stopping")

    app = FastAPI(
        title="RSSI road positioning centre",
        version=version("rssi-road-positioning"),
        description=DESCRIPTION,
        lifespan=lifespan,
        generate_unique_id_function=_operation_id,
        max_body_size=settings.max_request_bytes,
        openapi_tags=[
            {"name": "registry", "description": "Roads, APs and subgrids."},
            {"name": "calibration", "description": "λ calibration history; calibrate now."},
            {"name": "vehicles", "description": "Latest fixes and tracks."},
            {"name": "ingest", "description": "Observation batches over HTTP."},
            {"name": "health", "description": "Is the centre working?"},
        ],
    )
    app.state.settings = settings
    app.state.auth = TokenAuth(settings.read_tokens, settings.write_tokens)
    app.state.hub = ws.WebSocketHub(settings.ws_queue_size)
    install_error_handlers(app)
    app.include_router(registry.router)
    app.include_router(operations.router)
    app.include_router(ws.router)
    app.include_router(metrics.router)
    mount_dashboard(app)
    return app


def openapi_document() -> dict[str, Any]:
    """The REST contract as the app states it (independent of settings and environment)."""
    app = create_app(CentreSettings.model_construct())
    return app.openapi()


class _ContractDumper(yaml.SafeDumper):
    """Multi-line strings as literal blocks, so descriptions read as they are written."""


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.Node:
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_ContractDumper.add_representer(str, _represent_str)


def openapi_yaml() -> str:
    """:func:`openapi_document` as YAML, byte-for-byte the same on every run."""
    return yaml.dump(
        openapi_document(),
        Dumper=_ContractDumper,
        sort_keys=False,
        allow_unicode=True,
        width=100,
        indent=2,
    )
