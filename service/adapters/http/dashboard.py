"""The dashboard at ``/``: static files, no build step, nothing fetched from elsewhere.

``service/static/`` holds the page (``index.html``) and its assets (``dashboard.js``,
``dashboard.css``, ``icon.svg``), flat, so the package data glob ``static/*`` ships them.
The page is served at ``/`` and the assets under ``/static/``; none of it is part of the
REST contract, so none of it appears in the OpenAPI schema. The files hold no data: the
page reads the registry and the fixes from ``/v1`` with the token of its own URL
(``/?token=...``), so serving them needs no token.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC_DIR = Path(__file__).resolve().parents[2] / "static"
"""``service/static``: the dashboard's files."""

_PAGE_HEADERS = {
    # The page's scripts and styles are its own files; it talks to the centre and, in the
    # demo, to a truth stream given on its URL (any ws: or wss: address).
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; "
        "connect-src 'self' ws: wss:; base-uri 'none'; form-action 'none'; "
        "frame-ancestors 'none'"
    ),
    # The URL may carry ?token=...: never hand it to another site.
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    # A new release of the page takes effect on the next load.
    "Cache-Control": "no-cache",
}


def mount_dashboard(app: FastAPI) -> None:
    """Serve the dashboard on ``app``: the page at ``/``, its assets under ``/static/``."""
    index = STATIC_DIR / "index.html"
    if not index.is_file():
        raise FileNotFoundError(f"the dashboard's page is missing: {index}")

    async def dashboard() -> FileResponse:
        return FileResponse(index, media_type="text/html; charset=utf-8", headers=_PAGE_HEADERS)

    app.add_api_route("/", dashboard, methods=["GET"], include_in_schema=False)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
