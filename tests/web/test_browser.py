"""The dashboard in a real browser: Debian's headless Chromium driven by Playwright, against
``harvestd run --http`` on the simulated robot. The page loads and warns of its e-stop, a
command without the token is refused (nothing moves), the state shown follows a pick as it
runs, and the Stop button stops it.

``HARVESTD_DASHBOARD_SCREENSHOT=docs/dashboard.png`` also writes the screenshot of the docs
(a pick of what the camera sees, in its approach, after one pick at a point).
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.service.test_daemon import CONFIG, REACHABLE, status
from tests.web.served import HttpDaemon

if TYPE_CHECKING:
    from playwright.sync_api import Browser, Page

CHROMIUM = Path("/usr/bin/chromium")
# Without the networking flags Chromium keeps trying to reach hosts a closed network refuses.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TABLET = {"width": 1024, "height": 768}
WAIT_MS = 20_000  # for what the page shows, on a loaded 2-core machine
SCREENSHOT = os.environ.get("HARVESTD_DASHBOARD_SCREENSHOT")

pytestmark = [
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing: `make system-deps` installs Debian's chromium",
    ),
    pytest.mark.wallclock,  # a daemon and a browser on the wall clock (`make pytest`)
]


@pytest.fixture
def browser() -> Iterator[Browser]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        # A fresh temporary profile each launch; never Playwright's own browser download.
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True
        )
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[HttpDaemon]:
    with HttpDaemon(tmp_path) as d:
        yield d


def open_page(browser: Browser, url: str, errors: list[str]) -> Page:
    """``url`` in a context of its own (its own storage), on a tablet's screen; the page's
    script errors go to ``errors``."""
    page = browser.new_context(viewport=TABLET).new_page()
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.set_default_timeout(WAIT_MS)
    page.goto(url)
    return page


def test_the_dashboard_shows_a_pick_live_stops_it_and_refuses_commands_without_the_token(
    browser: Browser, daemon: HttpDaemon
) -> None:
    from playwright.sync_api import expect

    expect.set_options(timeout=WAIT_MS)
    errors: list[str] = []
    anonymous = open_page(browser, daemon.url, errors)
    expect(anonymous.locator("#state")).to_have_text("idle")
    expect(anonymous.locator(".warning")).to_contain_text(
        "This page's E-STOP is not the hardware e-stop."
    )
    expect(anonymous.locator("#link")).to_have_text("live")
    expect(anonymous.locator("#token-state")).to_contain_text(str(daemon.token_path))

    # No token: the button's request is refused, and nothing moves.
    before = status(daemon)
    anonymous.click("#btn-home")
    expect(anonymous.locator("#message")).to_contain_text("home refused (401 unauthorized)")
    anonymous.click("#btn-estop")
    expect(anonymous.locator("#message")).to_contain_text("estop refused (401 unauthorized)")
    after = status(daemon)
    assert (after["state"], after["counts"], after["busy"]) == ("idle", before["counts"], None)
    assert after["joints"]["pan_deg"] == before["joints"]["pan_deg"]

    # The token from the URL's fragment, which the page then takes out of the address bar.
    operator = open_page(browser, daemon.url + "#token=" + daemon.token, errors)
    expect(operator.locator("#token-state")).to_have_text("commands enabled")
    assert "#" not in operator.url
    operator.click("#pick-at summary")
    operator.fill("#at-x", str(REACHABLE[0]))
    operator.fill("#at-y", str(REACHABLE[1]))
    operator.fill("#at-z", str(REACHABLE[2]))
    operator.click("#btn-pick-at")
    # The state shown follows the pick as it runs (both pages: the stream needs no token).
    expect(operator.locator("#state")).to_have_text("approaching")
    expect(anonymous.locator("#state")).to_have_text("approaching")
    expect(operator.locator("#busy")).to_have_text("pick")
    operator.click("#btn-stop")
    expect(operator.locator("#state")).to_have_text("stopped")
    expect(operator.locator("#message")).to_contain_text(re.compile(r"(stop|pick).*stopped"))
    expect(operator.locator("#picks tr").first).to_have_attribute("data-outcome", "stopped")
    expect(anonymous.locator("#faults li").first).to_contain_text("stop: operator stop")
    s = status(daemon)
    assert (s["state"], s["last_record"]["outcome"]) == ("stopped", "stopped")
    assert s["last_record"]["fault"] == "stop: operator stop"
    assert errors == []

    daemon.close()
    assert daemon.proc.returncode == 0
    assert not daemon.token_path.exists()  # removed on shutdown


@pytest.mark.skipif(SCREENSHOT is None, reason="set HARVESTD_DASHBOARD_SCREENSHOT=FILE.png")
def test_screenshot_of_a_pick_in_its_approach(browser: Browser, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    assert SCREENSHOT is not None
    expect.set_options(timeout=WAIT_MS)
    d = HttpDaemon(tmp_path, CONFIG)  # three apples in view
    try:
        d.wait_listening()
        page = open_page(browser, d.url + "#token=" + d.token, [])
        page.click("#pick-at summary")
        page.click("#btn-pick-at")  # one pick at a point first: a record and its trace
        expect(page.locator("#picks tr")).to_have_count(1)
        expect(page.locator("#trace-position polyline")).to_have_count(4)
        page.click("#pick-at summary")
        page.click("#btn-pick")
        expect(page.locator("#state")).to_have_text("approaching")
        expect(page.locator("#frame")).to_have_attribute("src", re.compile("^blob:"))
        expect(page.locator("#target")).not_to_have_text("none")
        time.sleep(0.8)  # the arm halfway to the apple
        page.screenshot(path=SCREENSHOT)
        page.click("#btn-stop")
        expect(page.locator("#state")).to_have_text("stopped")
    finally:
        d.close()
