"""Issue 7's fault-injection run: loss, a lost robot and corrupted frames, end to end.

20 robots, 30 % packet loss, robot 7 lost mid-run, 5 % of the frames corrupted
on the way: the decoder refuses exactly the corrupted frames, screening reports
exactly the lost robot, nothing else is flagged, and the solver still reaches
a unique configuration that is right.
"""

import numpy as np
import pytest

from shoal.eval import evaluate
from shoal.io.ingest import load_heartbeats
from shoal.io.tables import Table
from shoal.io.wire import encode, write_frames
from shoal.sim import default_scenario, simulate
from shoal.solve import solve

LOST = 7


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    sc = default_scenario().with_updates(
        duration_s=120.0,
        acoustics={"loss_base": 0.3, "outlier_rate": 0.0},
        faults={"lost": [{"robot": LOST, "start_s": 60.0}]},
        schedule={"wire_codec": True})
    res = simulate(sc, rng=2024)
    layout = res.wire_layout()
    hbs = res.heartbeats
    rng = np.random.default_rng(7)
    frames = [encode(h, layout) for h in hbs]
    bad = set(rng.choice(len(frames), size=round(0.05 * len(frames)), replace=False).tolist())
    sent = []
    for k, f in enumerate(frames):
        if k in bad:
            f = bytearray(f)
            for bit in rng.choice(8 * len(f), size=int(rng.integers(1, 4)), replace=False):
                f[bit // 8] ^= 0x80 >> (bit % 8)
            f = bytes(f)
        sent.append((hbs[k].t + 0.03, f))
    d = tmp_path_factory.mktemp("faults")
    path = d / "frames.bin"
    write_frames(path, layout, sent)
    ing = load_heartbeats(path, rejects=d / "rejects.jsonl")
    return res, hbs, bad, ing, d


def test_loss_is_what_was_configured(run):
    res = run[0]
    pings = res.pings
    loss = 1.0 - pings["heard"].mean()
    assert loss == pytest.approx(pings["p_loss"].mean(), abs=0.01) and loss > 0.28


def test_counts_of_rejected_input_match_what_was_injected(run):
    res, hbs, bad, ing, d = run
    assert ing.n_read == len(hbs)
    assert ing.counts() == {"checksum": len(bad), "vanished": 1}
    assert [f.robot for f in ing.screen.flags if f.kind == "vanished"] == [LOST]
    assert len(ing.heartbeats) == len(hbs) - len(bad)
    lines = (d / "rejects.jsonl").read_text().splitlines()
    assert len(lines) == len(bad) + 1  # every refused frame and the flag are written aside


def test_the_solver_still_commits_and_is_right(run):
    res, hbs, bad, ing, d = run
    sol = solve(ing.heartbeats, method="speed")
    assert sol.first_unique_cycle is not None
    est = sol.to_estimate_table()
    truth = res.truth()
    ev = evaluate(Table(dict(est)), Table(truth), origin=sol.origin, outside="drop")
    assert ev.rmse_m < 0.5
    assert ev.wrong_commit_rate < 0.02  # rows > 1 m off: far robots in the first committed cycle, not ghosts
    t = np.asarray(est["t"])
    ids = np.asarray(est["id"])
    st = np.asarray(est["status"])
    # no committed cycle is a wrong candidate (a mirror or rotated ghost: > 3 m RMS from the truth)
    P = res.positions_at(t, ids)
    O = res.positions_at(t, np.full_like(ids, sol.origin))
    err = np.hypot(np.asarray(est["north"]) - (P[:, 0] - O[:, 0]), np.asarray(est["east"]) - (P[:, 1] - O[:, 1]))
    for c in np.unique(t[st == "unique"]):
        m = (t == c) & (st == "unique")
        assert np.sqrt(np.mean(err[m] ** 2)) < 3.0, c
    # the lost robot is not given positions long after it vanished
    late = (ids == LOST) & (t > 60.0 + 3 * sol.period_s)
    assert not np.any(st[late] == "unique")
