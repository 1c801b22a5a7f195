"""The dashboard of a running demo in headless Chromium: vehicles appear and move, the
truth overlay arrives, and a vehicle clicked on the map shows its range circles and case.

The browser is Debian's ``chromium`` package (``/usr/bin/chromium``), driven by
playwright-python through ``executable_path``: playwright never downloads a browser here.
Without it the test skips, except under CI (``CI=true``), where ``.ci/run`` installs it
and a missing browser is a failure. The page's final state is kept as a screenshot,
``artifacts/dashboard.png`` at the top of the source tree (ignored by git; CI keeps it).
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from browser_support import launch_chromium, need_chromium
from demo_support import FIRST_FIX_LINE, ROOT, start_demo

pytestmark = [pytest.mark.slow, pytest.mark.browser]

SCREENSHOT = ROOT / "artifacts" / "dashboard.png"

MARKER = '[data-testid="vehicle-marker"]'


def test_the_dashboard_of_a_running_demo_shows_vehicles_moving_and_a_selection(
    tmp_path: Path,
) -> None:
    need_chromium("the dashboard's browser test")
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import Page, sync_playwright

    def fix_positions(page: Page) -> dict[str, tuple[float, float]]:
        """Screen position of each vehicle's fix marker, by MAC."""
        found: dict[str, tuple[float, float]] = page.evaluate(
            """() => Object.fromEntries(
                [...document.querySelectorAll('[data-testid="vehicle-fix"]')]
                  .filter((c) => c.getAttribute("visibility") !== "hidden")
                  .map((c) => [c.dataset.mac, [Number(c.getAttribute("cx")),
                                                Number(c.getAttribute("cy"))]]))"""
        )
        return {mac: (float(x), float(y)) for mac, (x, y) in found.items()}

    def clickable(page: Page) -> list[str]:
        """MACs whose marker stands well inside the visible map (not under the side
        panel, where vehicles beyond the road's last APs can be drawn)."""
        box = page.locator('[data-testid="map"]').bounding_box()
        assert box is not None
        inside = []
        for mac, (x, y) in fix_positions(page).items():
            if 20 < x < box["width"] - 20 and 20 < y < box["height"] - 20:
                inside.append(mac)
        return inside

    demo = start_demo(tmp_path)
    page_errors: list[str] = []
    try:
        url = demo.dashboard_url(60)
        assert "truth=ws://127.0.0.1:" in url
        demo.wait_for(FIRST_FIX_LINE, 90)
        with sync_playwright() as playwright:
            browser = launch_chromium(playwright)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.on("pageerror", lambda error: page_errors.append(str(error)))
                page.goto(url)

                # Vehicles appear ...
                # Locator waits, not wait_for_function: the page's CSP (script-src 'self')
                # forbids the eval that a string predicate needs while it polls.
                page.locator(MARKER).nth(4).wait_for(state="attached", timeout=30_000)
                page.locator('[data-testid="connection-status"]').wait_for(timeout=10_000)
                # ... with the demo's truth beside them ...
                page.locator('[data-testid="truth-marker"]').nth(4).wait_for(
                    state="attached", timeout=15_000
                )
                assert page.get_attribute('[data-testid="truth-status"]', "data-state") == (
                    "connected"
                )
                # ... and move.
                before = fix_positions(page)
                assert len(before) >= 5, before
                moved: list[str] = []
                deadline = time.monotonic() + 15
                while not moved and time.monotonic() < deadline:
                    time.sleep(1.0)
                    after = fix_positions(page)
                    moved = [m for m in before if m in after and after[m] != before[m]]
                assert moved, f"no vehicle moved in 15 s: {before}"

                # Select a vehicle on the map: its range circles and case appear. A vehicle
                # listed may leave the map (and its marker the page) before its click: then
                # the next one, from a fresh list after eight.
                selected = ""
                tried: list[str] = []
                for _round in range(3):
                    for mac in clickable(page)[:8]:
                        tried.append(mac)
                        try:
                            page.locator(f'{MARKER}[data-mac="{mac}"] circle.hit').click(
                                force=True, timeout=2_000
                            )
                        except PlaywrightError:
                            continue
                        selected = (
                            page.get_attribute('[data-testid="selected-vehicle"]', "data-mac") or ""
                        )
                        if selected:
                            break
                    if selected:
                        break
                assert selected, f"clicking a vehicle selected nothing (tried {tried})"
                page.locator('[data-testid="range-circle"]').first.wait_for(
                    state="attached", timeout=15_000
                )
                panel = page.locator('[data-testid="selected-vehicle"]')
                assert panel.is_visible()
                case = page.text_content('[data-testid="selected-case"]') or ""
                assert re.fullmatch(r"[a-z0-9_]+", case), case
                assert page.text_content('[data-testid="selected-mac"]') == selected
                circles = page.locator('[data-testid="range-circle"]')
                for n in range(circles.count()):
                    assert float(circles.nth(n).get_attribute("r") or "0") > 0.0
                SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(SCREENSHOT))
                print(f"dashboard screenshot: {SCREENSHOT}")
            finally:
                browser.close()
    finally:
        status = demo.stop(60)
    assert page_errors == [], page_errors
    assert status == 0, demo.output()
    leftovers = demo.leftovers()
    assert leftovers == [], "still running:\n" + "\n".join(leftovers)
