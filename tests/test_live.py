"""``shoal live`` end to end: a replayed 20-robot mission gives the same estimate as ``shoal solve --live``;
after ``kill -9`` mid-replay a restart loses no accepted heartbeat and goes on with identical estimates."""

from __future__ import annotations

import json
import socket
import sqlite3
import threading
import time

import numpy as np
import pytest

atol_m = 1e-6        # a micrometre: the estimate CSV's resolution


def _rows_by_id(rows):
    return {int(r["id"]): r for r in rows}


def test_the_live_estimate_equals_shoal_solve_live_at_the_same_cycle(live_process, mission20, tmp_path, capsys):
    from shoal.cli import main
    from shoal.io.tables import read_estimate

    live = live_process("--journal", str(tmp_path / "journal"), "--layout", str(mission20["frames"]),
                        "--clock-rate", "20")
    assert any("receiving heartbeat frames on udp://127.0.0.1:" in s for s in live.lines)
    assert any("read-only" in s for s in live.lines)
    t0 = time.monotonic()
    assert main(["replay", str(mission20["frames"]), "--to", f"udp://{live.udp[0]}:{live.udp[1]}",
                 "--speed", "20"]) == 0
    n = len(mission20["raw"])
    health = live.wait_for(lambda h: h["frames"]["accepted"] == n and h["queue"]["waiting"] == 0)
    assert time.monotonic() - t0 < 15.0
    assert health["frames"]["rejected"] == 0 and health["frames"]["received"] == n
    est = live.get("/api/estimate")
    assert set(est) >= {"t", "status", "message", "origin", "rows"}
    assert est["status"] == "unique" and len(est["rows"]) == 20

    out = tmp_path / "solve.csv"
    assert main(["solve", str(mission20["frames"]), "--live", "--no-screen", "--no-sound-speed", "--method",
                 "speed", "--out", str(out)]) == 0
    assert "live estimate" in capsys.readouterr().out
    tab = read_estimate(out)
    at = np.isclose(tab["t"], est["t"], atol=1e-6, rtol=0)
    assert at.sum() == 20                      # the same cycle is in the batch estimate
    got = _rows_by_id(est["rows"])
    cols = [c for c in est["rows"][0] if c not in ("id", "status")]
    for k in np.flatnonzero(at):
        r = got[int(tab["id"][k])]
        assert r["status"] == tab["status"][k]
        for c in cols:
            want = float(tab[c][k])
            if np.isnan(want):
                assert r[c] is None
            else:
                assert r[c] == pytest.approx(want, abs=atol_m), (c, r["id"])
    # the robots that moved are placed somewhere, not all at the origin
    assert max(abs(r["north"]) for r in est["rows"]) > 1.0

    cands = live.get("/api/candidates")
    assert cands["cycle"] == est["cycle"] and len(cands["candidates"]) == cands["n_candidates"] >= 1
    hist = live.get("/api/history")["cycles"]
    assert [c["cycle"] for c in hist] == list(range(est["cycle"] + 1))
    assert live.get(f"/api/estimate?cycle={hist[0]['cycle']}")["t"] == hist[0]["t"]
    live.stop()

    # the journal exported is a heartbeat log shoal solve reads: the same estimate again
    log = tmp_path / "export.jsonl"
    assert main(["journal", "export", str(tmp_path / "journal"), "--out", str(log)]) == 0
    assert len(log.read_text().splitlines()) == n
    out2 = tmp_path / "solve2.csv"
    assert main(["solve", str(log), "--live", "--no-screen", "--no-sound-speed", "--method", "speed",
                 "--out", str(out2)]) == 0
    tab2 = read_estimate(out2)
    at2 = np.isclose(tab2["t"], est["t"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(tab2["north"][at2], [got[int(i)]["north"] for i in tab2["id"][at2]], atol=atol_m)


def _send_paced(frames, addr, speed):
    """Send ``frames`` over UDP on the wall-clock schedule ``t / speed`` (the first at once)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    w0 = time.monotonic()
    t_first = frames[0][0]
    try:
        for t, fr in frames:
            wait = w0 + (t - t_first) / speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            sock.sendto(fr, addr)
    finally:
        sock.close()


def _journal(folder):
    db = sqlite3.connect(f"file:{folder / 'journal.sqlite'}?mode=ro", uri=True)
    try:
        frames = [(s, bytes(r), t) for s, r, t in db.execute("SELECT seq, raw, t FROM frames ORDER BY seq")]
        ests = dict(db.execute("SELECT cycle, record FROM estimates").fetchall())
        lines = [r[0] for r in db.execute("SELECT heartbeat FROM frames ORDER BY seq")]
    finally:
        db.close()
    return frames, ests, lines


@pytest.mark.slow   # two service starts (about 5 s each on a loaded 2-core machine) and a replay: 16-30 s
def test_kill_9_mid_replay_then_restart_loses_nothing_and_estimates_are_identical(live_process, mission20,
                                                                                   tmp_path):
    jdir = tmp_path / "journal"
    raw = mission20["raw"]
    sent = [fr for _, fr in raw]
    speed = 20.0
    a = live_process("--journal", str(jdir), "--layout", str(mission20["frames"]), "--clock-rate", str(speed),
                     "--checkpoint-every", "2")
    part = raw[: len(raw) * 3 // 5]
    sender = threading.Thread(target=_send_paced, args=(part, a.udp, speed))
    sender.start()
    a.wait_for(lambda h: h["tracker"]["cycles"] >= 3)   # mid-replay: cycles solved, frames still arriving
    accepted_before = a.get("/api/health")["frames"]["accepted"]
    a.kill()                                            # kill -9
    sender.join()
    kept, ests_a, _ = _journal(jdir)
    assert accepted_before <= len(kept) < len(part)    # every heartbeat it had accepted is on disk
    assert [fr for _, fr, _ in kept] == sent[: len(kept)]
    assert len(ests_a) >= 2      # the estimate of the cycle just closed may not be committed yet: recomputed

    # restart on the same journal (it keeps the layout); the gateway sends again from a little before
    # where the journal stops: the repeats are refused as replays, the rest accepted
    b = live_process("--journal", str(jdir), "--clock-rate", str(speed), "--clock-start", repr(kept[-1][2]))
    assert any("resumed" in s for s in b.lines), b.lines
    restart = b.get("/api/health")
    assert restart["frames"]["accepted"] == len(kept)
    assert restart["resumed"]["estimates_differing"] == 0
    again = 3
    _send_paced(raw[len(kept) - again:], b.udp, speed)
    n_rest = len(raw) - len(kept) + again
    h = b.wait_for(lambda h: h["queue"]["waiting"] == 0 and h["frames"]["received"] == n_rest)
    assert h["rejected_by_reason"]["replay"] == again and h["frames"]["rejected"] == again
    assert h["frames"]["accepted"] == len(raw)
    est_b = b.get("/api/estimate")
    b.stop()
    final, ests_b, lines = _journal(jdir)
    assert final[: len(kept)] == kept                   # nothing journaled before the crash was lost or changed
    assert [fr for _, fr, _ in final] == sent           # every frame exactly once, in order
    for cyc, rec in ests_a.items():                     # what was estimated before the crash still stands
        assert ests_b[cyc] == rec
    assert json.loads(ests_b[max(ests_b)])["rows"] == est_b["rows"]

    # an uninterrupted tracker over the same frames gives the same estimates, cycle by cycle, bit for bit
    import shoal
    from shoal.io.wire import read_frames

    tr = shoal.Tracker("speed", ids=mission20["layout"].ids)
    whole = [est for hb in read_frames(mission20["frames"]).heartbeats for est in tr.push(hb)]
    assert [e.cycle for e in whole] == sorted(ests_b) and len(whole) >= 8
    for e in whole:
        rec = json.loads(ests_b[e.cycle])
        assert (rec["status"], rec["n_candidates"], rec["message"], rec["t"]) == (e.status, e.n_candidates,
                                                                                 e.message, e.t)
        for col, arr in (("north", e.positions[:, 0]), ("east", e.positions[:, 1]), ("sigma_north", e.sigma[:, 0])):
            got = [r[col] for r in rec["rows"]]
            assert got == [None if np.isnan(x) else float(x) for x in arr], (e.cycle, col)


def _records(folder):
    db = sqlite3.connect(f"file:{folder / 'journal.sqlite'}?mode=ro", uri=True)
    try:
        return {c: json.loads(r) for c, r in db.execute("SELECT cycle, record FROM estimates")}
    finally:
        db.close()


def test_lat_lon_appear_once_a_member_surfaced_and_survive_a_restart(mission20, tmp_path):
    import dataclasses

    import shoal
    from shoal.live import LiveService
    from shoal.model import GpsFix
    from shoal import Solution

    # the origin robot at the surface with GPS for a few heartbeats, in the middle of the mission
    hbs = [dataclasses.replace(h, depth=0.3, gps=GpsFix(42.1 + 2e-6 * h.t, 12.2 - 1e-6 * h.t))
           if h.id == 1 and 14.0 < h.t < 26.0 else h for h in mission20["heartbeats"]]
    lines = [json.dumps(h.to_dict()).encode() for h in hbs]
    lay = mission20["layout"]

    def run(folder, items):
        svc = LiveService(folder, layout=lay, checkpoint_every=2)
        svc.start()
        for line in items:
            svc.submit(line, kind="json", source="local")
        assert svc.wait_idle(60.0)
        svc.stop()

    run(tmp_path / "whole", lines)
    half = len(lines) // 2 + 7
    run(tmp_path / "cut", lines[:half])            # stopped mid-mission, then resumed from its journal
    run(tmp_path / "cut", lines[half:])
    whole, cut = _records(tmp_path / "whole"), _records(tmp_path / "cut")
    assert whole == cut

    before = [c for c, r in whole.items() if r["t"] < 14.0]
    after = [c for c, r in whole.items() if r["t"] > 18.0]
    assert before and after
    assert all("lat" not in r for c in before for r in whole[c]["rows"])
    last = whole[max(whole)]
    placed = [r for r in last["rows"] if r["status"] == "unique"]
    assert len(placed) >= 15 and all(r["lat"] is not None and abs(r["lat"] - 42.1) < 1e-3 for r in placed)

    # the causal georeference of the whole live solution gives the same lat/lon at that cycle
    parsed = [shoal.io.log.parse_heartbeat(json.loads(x))[0] for x in lines]
    tr = shoal.Tracker("speed", ids=lay.ids)
    ests = [e for h in parsed for e in tr.push(h)]
    sol = Solution("speed", tr.ids, tr.origin, tr.period_s, tuple(ests), estimate="live")
    geo = shoal.georeference(sol, parsed, smooth=False)
    k = [e.cycle for e in ests].index(last["cycle"])
    got = np.array([np.nan if r["lat"] is None else r["lat"] for r in last["rows"]])
    np.testing.assert_allclose(got, geo.lat[k], atol=1e-8, equal_nan=True)   # 1e-8 deg: about a millimetre


def test_replay_sends_in_time_order_and_drops_and_corrupts_what_it_says(mission20):
    from shoal.live.replay import replay

    raw = mission20["raw"]
    got = []
    st = replay(list(reversed(raw)), ("127.0.0.1", 9), speed=float("inf"), send=got.append)
    assert st.sent == len(raw) and st.dropped == st.corrupted == 0 and got == [fr for _, fr in raw]
    got = []
    st = replay(raw, ("127.0.0.1", 9), speed=float("inf"), loss=0.25, corrupt=1.0, rng=4, send=got.append)
    assert st.dropped + st.sent == len(raw) and 25 < st.dropped < 75 and st.corrupted == st.sent == len(got)
    sent = {fr for _, fr in raw}
    for fr in got:   # one bit flipped in each, so none is a frame of the log
        assert fr not in sent
        assert min(bin(int.from_bytes(fr, "big") ^ int.from_bytes(o, "big")).count("1")
                   for _, o in raw if len(o) == len(fr)) == 1
    with pytest.raises(ValueError, match="'loss' parameter of replay"):
        replay(raw, ("127.0.0.1", 9), loss=1.5, send=got.append)


def test_a_port_in_use_is_one_clear_error(mission20, tmp_path, capsys):
    from shoal.cli import main

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        assert main(["live", "--journal", str(tmp_path / "j"), "--layout", str(mission20["frames"]),
                     "--listen", f"udp://127.0.0.1:{port}", "--http", "127.0.0.1:0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"shoal: error: cannot listen on udp 127.0.0.1:{port}: Address already in use"]
