"""The dashboard's static files, served by ``mount_dashboard`` over real HTTP (ASGI).

Checks that ``/`` is the page and every asset it names is served with its content type,
that the dashboard stays out of the REST contract, that nothing in it points at another
host (no CDN, no map tiles), that its files fit the ``static/*`` package-data glob, and
that the script and the page agree on the element ids the script looks up.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from service.adapters.http.dashboard import STATIC_DIR, mount_dashboard
from service.app import create_app
from service.settings import CentreSettings

ROOT = Path(__file__).resolve().parents[3]

# Namespace names, not addresses: the SVG and XLink namespaces are URIs nobody fetches.
XML_NAMESPACES = frozenset({"http://www.w3.org/2000/svg", "http://www.w3.org/1999/xlink"})

CONTENT_TYPES = {
    ".html": ("text/html",),
    ".js": ("text/javascript", "application/javascript"),
    ".css": ("text/css",),
    ".svg": ("image/svg+xml",),
}


class _References(HTMLParser):
    """Every URL-valued attribute of a page, and every id."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self.ids: set[str] = set()
        self.testids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if value is None:
                continue
            if name in ("src", "href", "action", "poster", "data"):
                self.urls.append(value)
            elif name == "id":
                self.ids.add(value)
            elif name == "data-testid":
                self.testids.add(value)


def _page() -> _References:
    parser = _References()
    parser.feed((STATIC_DIR / "index.html").read_text(encoding="utf-8"))
    return parser


def _app() -> FastAPI:
    app = FastAPI()
    mount_dashboard(app)
    return app


def _client(app: FastAPI) -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://centre.test")


async def test_root_is_the_page_with_its_security_headers() -> None:
    async with _client(_app()) as client:
        response = await client.get("/")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    assert response.text == (STATIC_DIR / "index.html").read_text(encoding="utf-8")
    csp = response.headers["content-security-policy"]
    assert "script-src 'self'" in csp
    assert "default-src 'none'" in csp
    # The page URL may carry ?token=: it must not travel to other sites as a referrer.
    assert response.headers["referrer-policy"] == "no-referrer"
    assert response.headers["x-content-type-options"] == "nosniff"


async def test_every_asset_the_page_names_is_served_with_its_type() -> None:
    urls = _page().urls
    assert {"static/dashboard.js", "static/dashboard.css", "static/icon.svg"} <= set(urls)
    async with _client(_app()) as client:
        for url in sorted(set(urls)):
            # Relative to the page, so the dashboard also works behind a path prefix.
            assert not url.startswith(("/", "#")), url
            response = await client.get("/" + url)
            assert response.status_code == 200, url
            expected = CONTENT_TYPES[Path(url).suffix]
            assert response.headers["content-type"].startswith(expected), (url, response.headers)
            assert response.content == (STATIC_DIR / Path(url).name).read_bytes()


async def test_every_static_file_is_served_and_unknown_ones_are_404() -> None:
    async with _client(_app()) as client:
        for path in sorted(STATIC_DIR.iterdir()):
            response = await client.get(f"/static/{path.name}")
            assert response.status_code == 200, path.name
            assert response.headers["content-type"].startswith(CONTENT_TYPES[path.suffix])
        assert (await client.get("/static/missing.js")).status_code == 404
        assert (await client.get("/static/../settings.py")).status_code == 404


def test_the_dashboard_is_not_part_of_the_rest_contract() -> None:
    plain = create_app(CentreSettings.model_construct())
    with_dashboard = create_app(CentreSettings.model_construct())
    mount_dashboard(with_dashboard)
    assert with_dashboard.openapi() == plain.openapi()
    assert not [p for p in with_dashboard.openapi()["paths"] if not p.startswith("/v1/")]


def test_static_files_are_flat_and_covered_by_the_package_data_glob() -> None:
    with (ROOT / "pyproject.toml").open("rb") as file:
        package_data = tomllib.load(file)["tool"]["setuptools"]["package-data"]["service"]
    assert "static/*" in package_data
    files = sorted(STATIC_DIR.iterdir())
    assert {p.name for p in files} >= {"index.html", "dashboard.js", "dashboard.css", "icon.svg"}
    for path in files:
        # `static/*` matches files directly in static/, not in subdirectories.
        assert path.is_file(), f"{path} is not a file: the package-data glob would miss it"
        assert path.suffix in CONTENT_TYPES, path.name


_ABSOLUTE = re.compile(r"\b(?:https?|wss?|ftp):(?://)?[^\s\"'`)<>]*", re.IGNORECASE)
_PROTOCOL_RELATIVE = (
    # An attribute, a CSS url() or @import, or a string literal starting with "//host".
    re.compile(r"""(?:src|href|action|poster|data)\s*=\s*["']?\s*//""", re.IGNORECASE),
    re.compile(r"""url\(\s*["']?\s*//""", re.IGNORECASE),
    re.compile(r"""@import\s+["']\s*//""", re.IGNORECASE),
    re.compile(r"""["'`]//[A-Za-z0-9.-]+"""),
)


def test_no_static_file_refers_to_another_host() -> None:
    for path in sorted(STATIC_DIR.iterdir()):
        text = path.read_text(encoding="utf-8")
        for match in _ABSOLUTE.finditer(text):
            url = match.group(0)
            # A protocol name on its own ("ws:" when building the socket URL) is no address.
            if url.lower() in ("http:", "https:", "ws:", "wss:"):
                continue
            assert url in XML_NAMESPACES, f"{path.name} refers to {url}"
        for pattern in _PROTOCOL_RELATIVE:
            found = pattern.search(text)
            assert found is None, f"{path.name}: protocol-relative URL at {found.group(0)!r}"


def test_the_page_has_every_element_the_script_looks_up() -> None:
    script = (STATIC_DIR / "dashboard.js").read_text(encoding="utf-8")
    page = _page()
    looked_up = set(re.findall(r"""\$\(\s*"([A-Za-z0-9_-]+)"\s*\)""", script))
    assert looked_up, "the script looks up no element by id"
    assert looked_up <= page.ids, f"missing in index.html: {sorted(looked_up - page.ids)}"
    for name in ("connection-status", "last-message-age", "vehicle-list", "selected-case", "map"):
        assert name in page.testids, name
    for name in ("vehicle-marker", "range-circle", "ap-marker", "subgrid", "truth-marker"):
        assert f'"data-testid": "{name}"' in script, name


@pytest.mark.skipif(shutil.which("node") is None, reason="Node.js is not installed")
def test_the_script_parses() -> None:
    node = shutil.which("node")
    assert node is not None
    result = subprocess.run(
        [node, "--check", str(STATIC_DIR / "dashboard.js")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
