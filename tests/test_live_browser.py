"""The ``shoal live`` console in a real browser: headless Chromium (Debian's package) driven by Playwright.

A 20-robot mission whose motion is a uniform translation (it carries no
rotation information, so the configuration stays ambiguous with several
candidates) is sent to ``shoal live`` while the page is open; the page must
load with no request outside the service, show the 20 robots, follow the
updates as frames arrive, draw the ghost candidates and say why, and let the
time scrubber go back to an earlier cycle of the journal.

Needs ``playwright`` (Python) and ``/usr/bin/chromium`` (``.ci/run`` installs
it; never ``playwright install``).  Without them the test fails under CI
(``CI=true``) and is skipped elsewhere: a check that did not run must never
look like a pass in CI.
"""

from __future__ import annotations

import importlib.util
import re
import socket
import threading
import time
from pathlib import Path

import pytest

SPEED = 20.0


def _sibling(name: str):
    """A module of this folder (the suite imports test files by path, not as a package)."""
    spec = importlib.util.spec_from_file_location(f"_shoal_{name}", Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_report_browser = _sibling("test_report_browser")   # the same browser, launch options and skip rule
CHROMIUM, CHROMIUM_ARGS, _require_browser = (_report_browser.CHROMIUM, _report_browser.CHROMIUM_ARGS,
                                            _report_browser._require_browser)


@pytest.fixture(scope="module")
def translating(tmp_path_factory):
    """A 20-robot mission moving as one rigid body: its frames and the frame file holding its layout."""
    import shoal
    from shoal.io.wire import WireLayout, encode, write_frames

    sc = shoal.default_scenario().with_updates(
        duration_s=40.0, swarm={"heading_spread_deg": 0.0},
        motion={"mode": "formation", "speed_spread": 0.0, "speed_wander": 0.0, "wander_dps": 0.0,
                "migration_turn_dps": 0.0})
    res = shoal.simulate(sc, rng=1)
    lay = WireLayout.from_heartbeats(res.heartbeats)
    raw = [(hb.t, encode(hb, lay)) for hb in res.heartbeats]
    path = tmp_path_factory.mktemp("translating") / "frames.wf"
    write_frames(path, lay, raw)
    return path, raw


def _send(frames, addr):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    w0, t0 = time.monotonic(), frames[0][0]
    for t, fr in frames:
        wait = w0 + (t - t0) / SPEED - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        sock.sendto(fr, addr)
    sock.close()


def _cycle(page) -> int:
    m = re.match(r"cycle (\d+)", page.text_content("#cycle") or "")
    return int(m.group(1)) if m else -1


def test_console_shows_the_swarm_follows_updates_and_shows_the_ghosts_while_ambiguous(live_process, translating,
                                                                                       tmp_path):
    _require_browser()
    from playwright.sync_api import sync_playwright

    frames_path, raw = translating
    live = live_process("--journal", str(tmp_path / "journal"), "--layout", str(frames_path),
                        "--clock-rate", str(SPEED))
    base = live.http
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1300, "height": 900})
            outside, inside = [], []

            def guard(route):
                url = route.request.url
                if url.startswith(base + "/"):
                    inside.append(url)
                    route.continue_()
                else:
                    outside.append(url)
                    route.abort()

            context.route("**/*", guard)
            errors = []
            page = context.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/")
            page.wait_for_function("document.querySelector('#link dd') !== null")
            assert page.text_content("#status") == "waiting"
            assert page.locator("#robots .robot").count() == 0

            # one continuous stream, as a gateway sends it (a pause would freeze the replayed swarm's
            # clock while the receiver's runs on at 20x)
            sender = threading.Thread(target=_send, args=(raw, live.udp))
            sender.start()
            page.wait_for_function("/cycle [0-9]/.test(document.querySelector('#cycle').textContent)",
                                   timeout=20_000)
            first = _cycle(page)
            sender.join()
            last = live.wait_for(lambda h: h["frames"]["accepted"] == len(raw) and h["queue"]["waiting"] == 0)
            want = last["tracker"]["cycles"] - 1
            page.wait_for_function(f"document.querySelector('#cycle').textContent.startsWith('cycle {want},')",
                                   timeout=20_000)
            assert _cycle(page) == want > first              # the page followed the frames as they came
            assert live.get("/api/estimate")["t"] < raw[-1][0]

            est = live.get("/api/estimate")
            assert page.locator("#robots .robot").count() == 20
            assert page.locator("#robot-table tbody tr").count() == 20
            assert est["status"] == "ambiguous" and est["n_candidates"] >= 2
            assert page.text_content("#status") == "ambiguous"
            assert page.text_content("#reason") == est["message"]
            assert "no rotation information" in est["message"]
            ghosts = page.locator("#ghosts .ghost")
            assert ghosts.count() >= 19 * (est["n_candidates"] - 1)
            note = page.text_content("#ghost-note")
            assert f"{est['n_candidates']} configurations fit the data" in note and est["message"] in note
            assert page.locator("#statusline.status-ambiguous").count() == 1
            # link statistics are there
            assert page.text_content("#link dd[data-key='accepted']") == str(len(raw))

            # the time scrubber goes back to cycle 0 of the journal, and "back to live" returns
            page.eval_on_selector("#time", "e => { e.value = 0; e.dispatchEvent(new Event('input')); }")
            page.wait_for_function("document.querySelector('#cycle').textContent.startsWith('cycle 0,')")
            assert page.is_visible("#follow")
            page.click("#follow")
            page.wait_for_function(f"document.querySelector('#cycle').textContent.startsWith('cycle {want},')")
            page.screenshot(path=str(tmp_path / "console.png"), full_page=True)
            assert not errors, errors
            assert not outside, outside                      # nothing fetched from anywhere else
            assert any(u.endswith("/assets/console.js") for u in inside)
        finally:
            browser.close()
    live.stop()
