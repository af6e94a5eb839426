"""Bad and hostile input to the live service: refused and counted by reason, never journaled, never fatal;
memory bounded under a flood; the HTTP side serves its assets and the API only, and nothing that writes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import sqlite3
import time
import tracemalloc
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

KEY = bytes(range(32))


@pytest.fixture
def keyed(mission20, tmp_path):
    """A LiveService with the swarm key, and the mission's frames tagged with it."""
    from shoal.io.wire import encode
    from shoal.live import LiveService

    lay = mission20["layout"]
    frames = [(hb.t, encode(hb, lay, key=KEY)) for hb in mission20["heartbeats"]]
    svc = LiveService(tmp_path / "j", layout=lay, key=KEY)
    svc.start()
    yield svc, frames
    svc.stop()


def _feed(svc, frame, t):
    svc.clock.anchor = None          # the receiver's clock reads the frame's emission time
    svc.clock.start_s = t
    svc.submit(frame)
    assert svc.wait_idle()


def _tampered(frame: bytes) -> bytes:
    """One payload bit changed and the CRC made good again: only the tag can tell."""
    from shoal.io.wire import crc16

    b = bytearray(frame)
    b[2] ^= 0x01
    b[-2:] = crc16(bytes(b[:-2])).to_bytes(2, "big")
    return bytes(b)


def _journal_raw(svc):
    db = sqlite3.connect(f"file:{svc.journal.path}?mode=ro", uri=True)
    try:
        return [bytes(r) for (r,) in db.execute("SELECT raw FROM frames ORDER BY seq")]
    finally:
        db.close()


def test_each_kind_of_bad_frame_is_refused_by_its_reason_and_the_good_ones_still_go_through(keyed, mission20):
    from shoal.io.wire import encode

    svc, frames = keyed
    lay = mission20["layout"]
    good = frames[:40]
    for t, fr in good[:20]:
        _feed(svc, fr, t)
    t, fr = good[20]
    bad = {
        "truncated": [b"", b"\x55", fr[:3]],
        "oversized": [fr + bytes(300), bytes(4000)],
        "replay": [good[5][1], good[19][1]],
        "authentication": [encode(mission20["heartbeats"][20], lay, key=b"another key, 16+ bytes"),
                           encode(mission20["heartbeats"][20], lay),                # no tag, and a key is required
                           _tampered(fr)],
        "checksum": [bytes([fr[0]]) + bytes([fr[1] ^ 0x10]) + fr[2:]],
    }
    for kind, items in bad.items():
        for b in items:
            _feed(svc, b, t)
    svc.submit(json.dumps(mission20["heartbeats"][20].to_dict()).encode(), kind="json", source="tcp")
    bad["authentication"].append(b"a JSON line: no tag")
    for t_, fr_ in good[20:]:
        _feed(svc, fr_, t_)
    h = svc.health()
    by = h["rejected_by_reason"]
    for kind, items in bad.items():
        assert by[kind] == len(items), (kind, by)
    assert h["frames"]["accepted"] == len(good)
    assert h["frames"]["rejected"] == sum(len(v) for v in bad.values())
    assert {r["reason"] for r in h["recent_rejects"]} == set(bad)
    assert all(r["message"] for r in h["recent_rejects"])
    # the journal holds exactly the accepted frames, in order: nothing refused entered it
    assert _journal_raw(svc) == [fr_ for _, fr_ in good]


def test_random_garbage_never_enters_the_journal_and_never_stops_the_service(keyed):
    svc, frames = keyed
    rng = np.random.default_rng(17)
    for _ in range(400):
        n = int(rng.integers(0, 60))
        svc.submit(rng.bytes(n))
    assert svc.wait_idle(20.0)
    _feed(svc, frames[0][1], frames[0][0])      # still alive, still accepting
    h = svc.health()
    assert h["frames"]["accepted"] == 1 and h["frames"]["rejected"] == 400
    assert h["errors"] == 0
    assert _journal_raw(svc) == [frames[0][1]]


def test_bad_json_lines_are_refused_by_reason(mission20, tmp_path):
    from shoal.live import LiveService

    svc = LiveService(tmp_path / "j", layout=mission20["layout"])
    svc.start()
    try:
        hb = mission20["heartbeats"]
        ok = [json.dumps(h.to_dict()).encode() for h in hb[:30]]
        for line in ok:
            svc.submit(line, kind="json", source="tcp")
        bad = {
            "bad_line": [b"{not json", b"\xff\xfe", b'{"id": 1}', b'[1, 2]', b'{"id": -3, "t": 1.0}'],
            "duplicate": [ok[4], ok[17]],
            "unknown_robot": [json.dumps({"id": 999, "t": hb[30].t}).encode()],
            "clock_jump": [json.dumps({"id": 1, "t": 1e12}).encode()],
            "oversized": [b" " * (svc.max_line_bytes + 1)],
        }
        for items in bad.values():
            for b in items:
                svc.submit(b, kind="json", source="tcp")
        assert svc.wait_idle()
        h = svc.health()
        for kind, items in bad.items():
            assert h["rejected_by_reason"][kind] == len(items), (kind, h["rejected_by_reason"])
        assert h["frames"]["accepted"] == len(ok) and h["tracker"]["heartbeats"] == len(ok)
    finally:
        svc.stop()


def test_memory_stays_bounded_under_a_flood_of_garbage(mission20, tmp_path):
    from shoal.live import LiveService

    svc = LiveService(tmp_path / "j", layout=mission20["layout"], queue_max=256)
    svc.start()
    rng = np.random.default_rng(3)
    junk = [rng.bytes(int(k)) for k in rng.integers(1, 40, 6000)]
    try:
        tracemalloc.start()
        for b in junk[:1000]:
            svc.submit(b)
        assert svc.wait_idle(20.0)
        base, _ = tracemalloc.get_traced_memory()
        for b in junk[1000:]:
            svc.submit(b)
        assert svc.wait_idle(30.0)
        after, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        h = svc.health()
        assert h["frames"]["received"] == len(junk) and h["frames"]["accepted"] == 0
        assert h["frames"]["rejected"] == len(junk)
        assert after - base < 200_000          # 5000 more datagrams: no per-datagram growth (bytes)
        assert peak - base < 2_000_000         # a full queue of small items at most
        assert len(h["recent_rejects"]) <= 50
        assert svc.journal.frame_count() == 0
    finally:
        svc.stop()


def test_a_full_queue_refuses_rather_than_grows(mission20, tmp_path):
    from shoal.live import LiveService

    svc = LiveService(tmp_path / "j", layout=mission20["layout"], queue_max=10)   # worker not started
    queued = [svc.submit(b"\x00" * 8) for _ in range(100)]
    assert sum(queued) == 10
    assert svc.health()["rejected_by_reason"]["overload"] == 90
    svc.stop()


def test_a_journal_made_with_other_settings_or_a_refused_method_is_one_clear_error(mission20, tmp_path, capsys):
    from shoal.cli import main
    from shoal.live import LiveError, LiveService

    LiveService(tmp_path / "j", layout=mission20["layout"]).stop()
    with pytest.raises(LiveError, match="started with method 'speed'"):
        LiveService(tmp_path / "j", method="heading")
    with pytest.raises(LiveError, match="the tracker refuses: .*'method' parameter of Tracker"):
        LiveService(tmp_path / "k", method="nonsense")
    assert main(["live", "--journal", str(tmp_path / "m"), "--method", "nonsense", "--http", "127.0.0.1:0",
                 "--layout", str(mission20["frames"])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("shoal: error: the tracker refuses") and "nonsense" in err[0]
    assert main(["live", "--journal", str(tmp_path / "n"), "--http", "127.0.0.1:0"]) == 2   # frames need a layout
    assert "--layout" in capsys.readouterr().err


def _status(url: str, method: str = "GET") -> int:
    req = urllib.request.Request(url, method=method, data=b"x" if method in ("POST", "PUT") else None)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_over_the_network_hostile_input_is_counted_and_the_http_side_is_read_only(live_process, mission20,
                                                                                 tmp_path):
    live = live_process("--journal", str(tmp_path / "journal"), "--layout", str(mission20["frames"]))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(5)
    for _ in range(200):
        sock.sendto(rng.bytes(int(rng.integers(1, 50))), live.udp)
    sock.sendto(bytes(2000), live.udp)
    sock.close()
    with socket.create_connection(live.tcp) as c:
        c.sendall(b"garbage\n" + json.dumps(mission20["heartbeats"][0].to_dict()).encode() + b"\n"
                  + b"x" * 70000 + b"\n")
    h = live.wait_for(lambda h: h["frames"]["received"] >= 203 and h["queue"]["waiting"] == 0)
    assert h["frames"]["accepted"] == 1
    assert h["rejected_by_reason"]["oversized"] >= 2 and h["rejected_by_reason"]["bad_line"] == 1
    assert h["frames"]["rejected"] == h["frames"]["received"] - 1

    base = live.http
    for path in ("/api/estimate", "/api/health", "/", "/assets/console.js"):
        assert _status(base + path) == 200
        for m in ("POST", "PUT", "DELETE"):
            assert _status(base + path, m) == 405, (m, path)
    for path in ("/journal/journal.sqlite", "/assets/../journal/journal.sqlite", "/assets/%2e%2e%2fconftest.py",
                 "/assets/..%2f..%2fjournal%2fjournal.sqlite", "/assets/app.py", "/api/estimate/../../etc/passwd",
                 "/static/console.js"):
        assert _status(base + path) == 404, path
    assert _status(base + "/api/estimate?cycle=abc") == 400
    assert _status(base + "/api/estimate?cycle=999") == 404
    assert live.proc.poll() is None
    t0 = time.monotonic()
    live.stop()
    assert time.monotonic() - t0 < 10


def test_import_shoal_and_the_cli_do_not_load_the_web_stack():
    code = ("import sys, shoal, shoal.cli, shoal.live; "
            "print(sorted(m for m in ('starlette', 'uvicorn', 'anyio') if m in sys.modules))")
    src = Path(__file__).resolve().parents[1] / "src"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(src)})
    assert out.stdout.strip() == "[]"
