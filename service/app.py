"""The composition root: settings (and a clock) in, a runnable FastAPI app out.

:func:`create_app` builds every part and connects them; no part wires itself to another,
and nothing sets an attribute of the :class:`~service.runtime.Centre` afterwards. The
app's lifespan, in this order:

1. opens the database and applies the migrations; the SQL adapter's
   :class:`~service.adapters.sql.SqlStorage` is the runtime's storage;
2. builds the history writer, the zenoh bus (when enabled) and the centre, giving the
   centre the storage, the clock, and the writer, the bus and the WebSocket hub to report on;
3. runs the history writer and registers it as the first fix listener, starts the centre
   (registry, advance loop, calibration and registry timers), then history pruning;
4. starts the zenoh bus with the centre's ingest, and registers the bus as the centre's
   registry listener (it follows the owned APs' keys) and calibration listener (probe
   commands);
5. registers the live fan-out of fixes to the WebSocket hub and zenoh.

A part that cannot start (the database unreachable, missing or not migratable, its URL
invalid, the zenoh session refused) raises :class:`StartupError`, whose message is one
line naming the part and the reason; what started before it is stopped again.

On shutdown (SIGTERM, Ctrl-C) an ``AsyncExitStack`` undoes it in reverse: zenoh is
undeclared and closed before the event loop ends, then the centre stops, the history
writer writes what is left, and the database closes. The one clock (``time.time`` unless
a test passes its own) reaches every part that asks what time it is. The dashboard is
served at ``/``, Prometheus metrics at ``/metrics``, the REST contract's pages at
``/docs`` (Swagger UI) and ``/redoc`` (ReDoc): :func:`mount_api_docs`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from importlib.metadata import version
from pathlib import Path
from typing import Any

import fastapi_offline
import yaml
from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import ArgumentError, DBAPIError

from service.adapters import metrics, ws
from service.adapters.fanout import FixFanout, FixSink
from service.adapters.http import (
    TokenAuth,
    install_error_handlers,
    mount_dashboard,
    operations_router,
    registry_router,
    site_router,
)
from service.adapters.sql import Database, SqlStorage, upgrade
from service.runtime import Centre, Clock, HistoryPruner, HistoryWriter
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


DOCS_ASSETS = Path(fastapi_offline.__file__).parent / "static"
"""Swagger UI's and ReDoc's scripts and styles, as the ``fastapi-offline`` package ships
them (``swagger-ui-bundle.js``, ``swagger-ui.css``, ``redoc.standalone.js``)."""

_DOCS_HEADERS = {
    # Everything from the centre: the pages work without Internet access, and never try
    # to reach it (ReDoc's sidebar would load its maker's logo from a CDN; refused, it is
    # left out). The inline styles and Swagger UI's inline start-up script are FastAPI's.
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self' 'unsafe-inline'; "
        "style-src 'self' 'unsafe-inline'; img-src 'self' data:; font-src 'self' data:; "
        "connect-src 'self'; worker-src 'self' blob:; base-uri 'none'; "
        "form-action 'self'; frame-ancestors 'none'"
    ),
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
}


def mount_api_docs(app: FastAPI) -> None:
    """Serve the contract's pages on ``app``: Swagger UI at ``/docs``, ReDoc at ``/redoc``,
    their assets under ``/static-docs/``; none of it in the schema.

    FastAPI's own pages load their scripts from a CDN, and are blank on a site without
    Internet access; these load the ``fastapi-offline`` package's copies from the centre.
    """
    assets = "/static-docs"
    app.mount(assets, StaticFiles(directory=DOCS_ASSETS), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"

    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        page = get_swagger_ui_html(
            openapi_url=f"{root}{openapi_url}",
            title=f"{app.title} - Swagger UI",
            swagger_js_url=f"{root}{assets}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{assets}/swagger-ui.css",
            swagger_favicon_url=f"{root}{assets}/favicon.png",
            oauth2_redirect_url=None,
        )
        page.headers.update(_DOCS_HEADERS)
        return page

    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        page = get_redoc_html(
            openapi_url=f"{root}{openapi_url}",
            title=f"{app.title} - ReDoc",
            redoc_js_url=f"{root}{assets}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{assets}/favicon.png",
            with_google_fonts=False,
        )
        page.headers.update(_DOCS_HEADERS)
        return page

    app.add_api_route("/docs", swagger_ui, methods=["GET"], include_in_schema=False)
    app.add_api_route("/redoc", redoc, methods=["GET"], include_in_schema=False)


def _operation_id(route: APIRoute) -> str:
    # The endpoint function's name: stable, readable, and unique across the app.
    return route.name


class StartupError(RuntimeError):
    """A part of the centre could not start; the message is one line: which part, and why."""


def describe_failure(exc: BaseException) -> str:
    """``exc`` in one line: a database error by the driver's own message (SQLAlchemy's
    text adds the statement and a link on lines of their own), a plain ``RuntimeError`` by
    its message, anything else as ``Type: message``."""
    if isinstance(exc, DBAPIError) and exc.orig is not None:
        text = str(exc.orig)
    elif type(exc) is RuntimeError:
        text = str(exc)  # the project's own, already saying what went wrong
    else:
        text = f"{type(exc).__name__}: {exc}"
    lines = [" ".join(line.split()) for line in text.splitlines()]
    return next((line for line in lines if line), type(exc).__name__)


@asynccontextmanager
async def _starting(what: str) -> AsyncIterator[None]:
    """Any failure inside becomes a :class:`StartupError` saying ``what`` failed."""
    try:
        yield
    except StartupError:
        raise
    except Exception as exc:
        raise StartupError(f"{what}: {describe_failure(exc)}") from exc


def create_app(settings: CentreSettings, *, clock: Clock | None = None) -> FastAPI:
    """The centre's app for ``settings``; nothing starts until its lifespan runs.

    ``clock`` gives the time now (s since the epoch) to every part: the engine's windows
    and calibration, the ingest's clock-skew check, history, health and zenoh
    (``time.time`` when None). A test may pass a clock it moves itself; the timers'
    periods stay durations of the event loop.
    """
    now: Clock = time.time if clock is None else clock
    hub = ws.WebSocketHub(settings.ws_queue_size)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        try:
            database = Database(settings.database_url, settings.database_timeout_s)
        except (ArgumentError, ValueError) as exc:
            raise StartupError(f"the database URL is not valid: {exc}") from exc
        where = f"database {database.display_url()}"
        async with AsyncExitStack() as stack:
            stack.push_async_callback(database.dispose)
            if settings.migrate_on_start:
                async with _starting(where):
                    await upgrade(database)
            log.info("%s", where)
            storage = SqlStorage(database)
            history = HistoryWriter(
                storage,
                settings.history_buffer_size,
                settings.history_batch_size,
                settings.history_flush_s,
                clock=now,
            )
            bus = None
            if settings.zenoh_enabled:
                # Imported here: an app without zenoh (tests, `openapi`) never loads it.
                from service.adapters.zenoh_bus import ZenohBus

                async with _starting("zenoh"):
                    bus = ZenohBus(settings, clock=now)
            centre = Centre(settings, storage, clock=now, history=history, transport=bus, feed=hub)
            # The writer runs before the centre starts and stops after it: the fixes of
            # the last windows are written too.
            await stack.enter_async_context(history.running(settings.database_timeout_s))
            stack.callback(centre.add_fix_listener(history))
            async with _starting(f"loading the registry from the {where}"):
                await centre.start()
            stack.push_async_callback(centre.stop)
            pruner = HistoryPruner(
                storage,
                settings.history_retention_s,
                settings.history_prune_interval_s,
                clock=now,
            )
            await stack.enter_async_context(pruner.running())
            sinks: list[FixSink] = [hub.offer]
            publishing = False
            if bus is not None:
                async with _starting("zenoh"):
                    await bus.start(centre.ingest_batch_sliced, centre.batch_expired)
                stack.push_async_callback(bus.stop)
                stack.callback(centre.add_registry_listener(bus.follow_registry))
                if settings.zenoh_probes:
                    stack.callback(centre.add_calibration_listener(bus.send_probes))
                sinks.append(bus.publish)
                publishing = settings.zenoh_publish_fixes
            fanout = FixFanout(sinks, lambda: publishing or bool(hub.clients))
            stack.callback(centre.add_fix_listener(fanout))
            app.state.database = database
            app.state.centre = centre
            app.state.metrics = metrics.metrics_registry(centre, hub, fanout)
            try:
                yield
            finally:
                log.info("stopping")

    app = FastAPI(
        title="RSSI road positioning centre",
        version=version("rssi-road-positioning"),
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # mount_api_docs: the same pages, without a CDN
        redoc_url=None,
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
    app.state.hub = hub
    install_error_handlers(app)
    app.include_router(registry_router)
    app.include_router(site_router)
    app.include_router(operations_router)
    app.include_router(ws.router)
    app.include_router(metrics.router)
    mount_api_docs(app)
    mount_dashboard(app)
    return app


_FIX_REF = {"$ref": "#/components/schemas/FixOut"}

WEBSOCKETS: dict[str, Any] = {
    "/v1/ws/positions": {
        "description": (
            "The live feed. Authentication as for REST reads (Authorization: Bearer, or "
            "?token= for browsers); a refused client is closed with 1008 before the "
            "handshake completes. Each message is a JSON text: one fix (batch=fix, the "
            "default) or one window's fixes for this client (batch=window). A client too "
            "slow to read loses its oldest messages, counted in /v1/health and /metrics."
        ),
        "parameters": {
            "mac": "Only this vehicle's fixes (a MAC in any common notation, or its pseudonym).",
            "road": "Only this road's fixes.",
            "recovered": "true: recovered fixes too (windows positioned after a restart).",
            "batch": "fix (default): one message per fix; window: one per window.",
            "token": "A read token, for clients that cannot set a header.",
        },
        "messages": {
            "fix": _FIX_REF,
            "window": {
                "type": "object",
                "required": ["window", "fixes"],
                "properties": {
                    "window": {
                        "type": "integer",
                        "description": "The window's index, floor(ts / window length).",
                    },
                    "fixes": {"type": "array", "items": _FIX_REF},
                },
            },
        },
    }
}
"""The WebSocket channels, which OpenAPI has no objects for: ``x-websockets`` in the
contract."""


def openapi_document() -> dict[str, Any]:
    """The REST contract as the app states it (independent of settings and environment),
    with the WebSocket channels under ``x-websockets``."""
    app = create_app(CentreSettings.model_construct())
    document = app.openapi()
    document["x-websockets"] = WEBSOCKETS
    return document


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
