"""A real browser for the console's tests: Debian's chromium driven by Playwright (its own
browser download cannot work here); the tests skip, saying why, where neither is at hand.
Screenshots go to ``$PATROL_SCREENSHOTS`` (default ``out/console-screens`` of the checkout)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

SCREENS = Path(os.environ.get("PATROL_SCREENSHOTS", Path(__file__).resolve().parent.parent / "out" / "console-screens"))


def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("no chromium on this machine (apt-get install chromium; .ci/run does): the console's browser tests need one")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e '.[test]')")
    return path


class Browser:
    """One chromium for a test; ``page()`` a fresh context (its own cookies) each time."""

    def __init__(self):
        from playwright.sync_api import sync_playwright

        self.pw = sync_playwright().start()
        self.chromium = self.pw.chromium.launch(executable_path=chromium_path(), args=["--no-sandbox", "--disable-gpu"])
        self.contexts = []

    def page(self, width: int = 1400, height: int = 900):
        ctx = self.chromium.new_context(viewport={"width": width, "height": height}, accept_downloads=True)
        self.contexts.append(ctx)
        page = ctx.new_page()
        page.set_default_timeout(30_000)
        page.errors = []
        page.on("pageerror", lambda e: page.errors.append(str(e)))
        return page

    def close(self) -> None:
        for c in self.contexts:
            c.close()
        self.chromium.close()
        self.pw.stop()


def api(page, url: str, method: str = "GET", data=None, headers: dict | None = None):
    """A request to the console's API from ``page``'s own script, as the console's page sends
    them: (status, JSON answer). Not Playwright's APIRequestContext: that one reuses a pooled
    socket after the server has closed it as idle (uvicorn, after 5 s) and fails with
    ECONNRESET, where a browser sends the request again on a new connection. ``page`` must be
    on the console's origin (``url``) for its cookies to go with the request."""
    status, text = page.evaluate(
        """async ([method, url, data, headers]) => {
            const init = {method, headers: {...headers}, credentials: "same-origin"};
            if (data !== null) { init.body = JSON.stringify(data); init.headers["Content-Type"] = "application/json"; }
            const r = await fetch(url, init);
            return [r.status, await r.text()];
        }""", [method, url, data, headers or {}])
    return status, json.loads(text)


def login(page, url: str, user: str, password: str) -> None:
    page.goto(url)
    page.get_by_label("User name").fill(user)
    page.get_by_label("Password").fill(password)
    page.get_by_role("button", name="Log in").click()
    page.get_by_role("button", name="Log out").wait_for()


def shot(page, name: str) -> Path:
    SCREENS.mkdir(parents=True, exist_ok=True)
    path = SCREENS / f"{name}.png"
    page.screenshot(path=str(path))
    return path
