"""The documentation site in a real browser: headless Chromium (Debian's package) driven by Playwright.

Builds the site (``mkdocs build --strict`` into ``tmp_path``), serves it from
a local HTTP server on 127.0.0.1, opens the getting-started page and checks
its title, its heading, that its picture loaded and that the navigation links
to the CLI reference; every request to a host other than 127.0.0.1 is
blocked and counted (the site must work offline: no web fonts, no CDN).

Needs ``playwright`` (Python) and ``/usr/bin/chromium``, like
``tests/test_report_browser.py``: without them the test fails under CI
(``CI=true``) and is skipped elsewhere.
"""

from __future__ import annotations

import functools
import http.server
import importlib.util
import threading
from pathlib import Path
from urllib.parse import urlparse

import pytest


def _sibling(name: str):
    """A module of this folder (the suite imports test files by path, not as a package)."""
    spec = importlib.util.spec_from_file_location(f"_shoal_{name}", Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_report_browser = _sibling("test_report_browser")   # the same browser, launch options and skip rule
CHROMIUM, CHROMIUM_ARGS, _require_browser = (_report_browser.CHROMIUM, _report_browser.CHROMIUM_ARGS,
                                            _report_browser._require_browser)
build_site = _sibling("test_docs").build_site


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):   # the test's output is the assertions, not an access log
        pass


@pytest.fixture(scope="module")
def site_url(tmp_path_factory):
    _require_browser()  # before the build: a missing browser says so at once
    site = build_site(tmp_path_factory.mktemp("docs-site") / "site")
    handler = functools.partial(_QuietHandler, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@pytest.mark.slow
def test_getting_started_page_renders_offline(site_url, tmp_path):
    _require_browser()
    from playwright.sync_api import sync_playwright

    outside = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})

            def route(r):
                url = urlparse(r.request.url)
                if url.scheme == "data" or url.hostname == "127.0.0.1":
                    r.continue_()
                else:
                    outside.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.goto(f"{site_url}/getting-started/", wait_until="load")
            assert page.title() == "Getting started - shoal"
            assert page.locator("h1").first.inner_text().strip().rstrip("¶") == "Getting started"
            # the quick start's two commands are on the page
            text = page.locator("article").inner_text()
            assert 'pip install -e ".[dev]"' in text and "python -m pytest" in text
            # the navigation reaches the generated CLI reference, which lists the commands' options
            href = page.evaluate("() => [...document.querySelectorAll('nav a')]"
                                 ".find(a => a.textContent.trim() === 'Command line').href")
            assert href.startswith(site_url), href
            page.goto(href, wait_until="load")
            assert page.title() == "Command line - shoal"
            assert "--candidates" in page.locator("article").inner_text()
            # the home page's picture (made by the project) loaded
            page.goto(f"{site_url}/", wait_until="load")
            width = page.evaluate("() => document.querySelector('article img').naturalWidth")
            assert width > 100
            page.screenshot(path=str(tmp_path / "home.png"))
        finally:
            browser.close()
    assert not outside, f"the site asked for hosts other than 127.0.0.1: {outside}"
