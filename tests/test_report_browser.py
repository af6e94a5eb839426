"""The report page in a real browser: headless Chromium (Debian's package) driven by Playwright.

Opens ``report.html`` from a file:// URL with every network request blocked
(the page must work offline), checks that the plotly graph rendered and the
PNG figures loaded, moves the time slider by clicking one of its steps, checks
that the view changed, and saves a screenshot under pytest's ``tmp_path``.

Needs ``playwright`` (Python) and ``/usr/bin/chromium`` (``.ci/run`` installs
it; never ``playwright install``).  Without them the test fails under CI
(``CI=true``) and is skipped elsewhere: a check that did not run must never
look like a pass in CI.
"""

from __future__ import annotations

import os
import shutil
import time

import pytest

CHROMIUM = os.environ.get("SHOAL_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
#: The whole test (run, report, browser) should stay well under this (s).
BUDGET_S = 30.0


def _missing(what: str):
    msg = f"browser test cannot run: {what}"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(msg + " (CI=true: this check must run, so a missing browser is a failure)")
    pytest.skip(msg)


def _require_browser():
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        _missing("the playwright package is not installed (pip install 'shoal[browser]')")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        _missing(f"{CHROMIUM} not found (apt-get install -y chromium; .ci/run does this)")


@pytest.fixture(scope="module")
def page_path(tmp_path_factory):
    _require_browser()  # before the run is built: a missing browser says so at once
    for mod in ("matplotlib", "plotly"):
        try:
            __import__(mod)
        except ImportError:
            _missing(f"{mod} is not installed (pip install 'shoal[viz]')")
    from shoal.io.run import write_run
    from shoal.sim import default_scenario, simulate
    from shoal.viz.report import write_report

    res = simulate(default_scenario().with_updates(swarm={"n_robots": 6}, duration_s=40.0), rng=1)
    folder = tmp_path_factory.mktemp("browser-run")
    write_run(res, folder)
    return write_report(folder)


def test_report_renders_and_the_slider_changes_the_view(page_path, tmp_path):
    _require_browser()
    from playwright.sync_api import sync_playwright

    # the page works when copied alone
    alone = tmp_path / "report.html"
    shutil.copy(page_path, alone)
    t0 = time.monotonic()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1200, "height": 900})
            fetched = []

            def block(route):
                url = route.request.url
                if url.startswith(("file:", "data:")):
                    route.continue_()
                else:
                    fetched.append(url)
                    route.abort()

            context.route("**/*", block)
            page = context.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(alone.as_uri())
            page.wait_for_selector("#shoal-view .main-svg", timeout=20_000)

            # the plotly graph rendered: its SVG layers, the four traces, points on the map
            assert page.locator("#shoal-view .main-svg").count() >= 1
            assert page.locator("#shoal-view .scatterlayer .trace").count() == 4
            assert page.locator("#shoal-view .scatterlayer .point").count() > 0
            # the PNG figures loaded
            imgs = page.evaluate("() => [...document.images].map(i => [i.id, i.complete, i.naturalWidth])")
            assert sorted(i[0] for i in imgs) == ["img-candidates", "img-error", "img-ghosts", "img-tracks"]
            assert all(done and w > 0 for _, done, w in imgs), imgs
            assert page.locator("#figures-table th", has_text="RMSE").count() >= 1

            def view():
                return page.evaluate("""() => {
                    const gd = document.getElementById('shoal-view');
                    const pts = [...gd.querySelectorAll('.scatterlayer .trace')[2].querySelectorAll('.point')];
                    return {x: gd.data[2].x, y: gd.data[2].y, active: gd.layout.sliders[0].active,
                            label: gd.querySelector('.slider-group > text.slider-label').textContent,
                            title: gd.querySelector('.gtitle').textContent,
                            drawn: pts.map(p => p.getAttribute('transform'))};
                }""")

            before = view()
            n_steps = page.evaluate("() => document.getElementById('shoal-view').layout.sliders[0].steps.length")
            assert n_steps >= 5
            # click the slider's last-but-one step, as a user would
            rail = page.locator("#shoal-view rect.slider-rail-touch-rect")
            rail.scroll_into_view_if_needed()
            tick = page.locator("#shoal-view rect.slider-tick-rect").nth(n_steps - 2).bounding_box()
            box = rail.bounding_box()
            page.mouse.click(tick["x"] + tick["width"] / 2, box["y"] + box["height"] / 2)
            page.wait_for_function(
                "n => document.getElementById('shoal-view').layout.sliders[0].active === n", arg=n_steps - 2,
                timeout=5_000)
            page.wait_for_timeout(200)
            after = view()
            assert after["active"] == n_steps - 2 != before["active"]
            assert after["label"] != before["label"]
            assert after["title"] != before["title"] and after["title"].startswith(f"cycle {n_steps - 2},")
            assert (after["x"], after["y"]) != (before["x"], before["y"])  # the plotted data changed
            assert after["drawn"] != before["drawn"]                      # and so did what is drawn
            shot = tmp_path / "report-screenshot.png"           # the interactive view, slider moved
            page.locator("#shoal-view").screenshot(path=str(shot))
            assert shot.stat().st_size > 10_000
            page.screenshot(path=str(tmp_path / "report-page.png"), full_page=True)
            assert errors == [], errors
            assert fetched == [], f"the page tried to fetch {fetched} (it must work offline)"
        finally:
            browser.close()
    assert time.monotonic() - t0 < BUDGET_S
