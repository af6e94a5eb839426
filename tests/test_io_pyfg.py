"""PyFactorGraph text files: a hand-written one read, log -> .pyfg -> log, and one error per bad line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shoal import LogFormatError
from shoal.io.pyfg import LANDMARK_ID0, pose_graph, read_pyfg, write_pyfg
from shoal.model import Heartbeat
from shoal.solve import EXACT_SPEED_NOISE, exact_log, solve

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]])
atol_m = 1e-6      # the file's 9 decimals, rounded once more by the log
atol_deg = 1e-4    # headings: the odometry's rotations (7 decimals of a radian) added up

COV3 = "0.010000 0.000000 0.000000 0.010000 0.000000 0.040000"
SMALL = f"""VERTEX_SE2 0.0 A0 0.0 0.0 0.0
VERTEX_SE2 2.0 A1 1.0 0.0 1.5707963
VERTEX_SE2 4.0 A2 1.0 1.0 1.5707963
VERTEX_SE2 0.5 B0 5.0 0.0 3.1415927
VERTEX_SE2 2.5 B1 4.0 0.0 3.1415927
VERTEX_XY L0 3.0 -2.0
VERTEX_SE2:PRIOR 0.0 A0 0.0 0.0 0.0 {COV3}
EDGE_SE2 2.0 A0 A1 1.0 0.0 1.5707963 {COV3}
EDGE_SE2 4.0 A1 A2 1.0 0.0 0.0 {COV3}
EDGE_SE2 2.5 B0 B1 1.0 0.0 0.0 {COV3}
EDGE_SE2 4.0 A2 A0 -1.0 1.0 -1.5707963 {COV3}
EDGE_RANGE 2.0 A1 B0 4.0 0.01
EDGE_RANGE 2.0 A1 B1 3.0 0.01
EDGE_RANGE 2.5 L0 B1 2.236 0.04
"""


def test_hand_written_pyfg(tmp_path):
    p = tmp_path / "small.pyfg"
    p.write_text(SMALL)
    res = read_pyfg(p)
    assert res.dim == 2 and res.robots == {"A": 0, "B": 1, "L0": LANDMARK_ID0}
    assert (res.n_loop_closures, res.n_priors) == (1, 1)         # A2 -> A0 is no odometry; the prior is not kept
    by = {(h.id, h.t): h for h in res.heartbeats}
    a0, a1, a2 = by[(0, 0.0)], by[(0, 2.0)], by[(0, 4.0)]
    # heading: the first vertex's, then the odometry's rotations; move: odometry turned to north/east
    assert a0.heading == 0.0 and a0.move is None and a0.speed == pytest.approx(0.5)   # the speed that follows
    assert a1.heading == pytest.approx(90.0) and a1.speed == pytest.approx(0.5)
    assert (a1.move.north, a1.move.east, a1.move.dt) == pytest.approx((1.0, 0.0, 2.0))
    assert (a2.move.north, a2.move.east) == pytest.approx((0.0, 1.0), abs=1e-6)   # "forward" is east now
    assert [(r.id, r.r, r.t) for r in a1.ranges] == [(1, 4.0, 2.0), (1, 3.0, 2.0)]   # two ranges to B
    assert a0.depth is None                                        # a 2-D file has no depth
    b1 = by[(1, 2.5)]
    assert b1.heading == pytest.approx(180.0, abs=atol_deg) and (b1.move.north, b1.move.east) == pytest.approx((-1.0, 0.0), abs=1e-6)
    assert [(r.id, r.r, r.t) for r in b1.ranges] == [(LANDMARK_ID0, 2.236, 2.5)]   # the landmark end is the neighbour
    beacon = by[(LANDMARK_ID0, 2.5)]
    assert (beacon.speed, beacon.heading, beacon.ranges) == (0.0, 0.0, ())
    tr = res.truth
    k = int(np.flatnonzero((tr["id"] == 0) & (tr["t"] == 4.0))[0])
    assert (tr["north"][k], tr["east"][k], tr["down"][k]) == (1.0, 1.0, 0.0)


def _ranges(hbs):
    return sorted((h.id, round(t, 6), round(r.id, 6), round(r.r, 6)) for h in hbs
                  for r, t in zip(h.ranges, h.range_times()))


def test_log_to_pyfg_and_back(tmp_path):
    hbs, truth = exact_log(P0, V, Z, n_cycles=6, ids=[0, 1, 2, 3])
    p = tmp_path / "log.pyfg"
    g = write_pyfg(p, hbs)
    text = p.read_text()
    assert text.startswith("VERTEX_SE3:QUAT ") and "EDGE_SE3:QUAT " in text   # depths known: 3-D
    # a pose at every heartbeat and at every ping's arrival: four robots, three arrivals per cycle each
    assert g.n_poses == len(hbs) + sum(len(h.ranges) for h in hbs)
    back = read_pyfg(p)
    assert _ranges(back.heartbeats) == _ranges(hbs)                     # every range, at its own time
    by = {(h.id, round(h.t, 6)): h for h in back.heartbeats}
    for h in hbs:                                                        # every heartbeat's navigation
        b = by[(h.id, round(h.t, 6))]
        assert b.depth == pytest.approx(h.depth, abs=atol_m)
        assert abs((b.heading - h.heading + 180.0) % 360.0 - 180.0) < atol_deg
        if b.speed is not None:
            assert b.speed == pytest.approx(h.speed, rel=1e-5)
    # one heartbeat a cycle again, and the solver finds the shape
    cyc = read_pyfg(p, period_s=4.0)
    assert sorted((h.id, h.t) for h in cyc.heartbeats) == sorted((h.id, h.t) for h in hbs)
    sol = solve(cyc.heartbeats, noise=EXACT_SPEED_NOISE)
    assert sol.status[-1] == "unique"
    c = sol.cycles[-1]
    assert np.max(np.linalg.norm(c.positions - (truth(c.t) - truth(c.t)[0]), axis=1)) < 0.01


def test_two_dimensional_export_makes_ranges_horizontal(tmp_path):
    hbs, _ = exact_log(P0, V, Z, n_cycles=2, ids=[0, 1, 2, 3])
    p = tmp_path / "flat.pyfg"
    g = write_pyfg(p, hbs, dim=2)
    back = read_pyfg(p)
    assert back.dim == 2 and all(h.depth is None for h in back.heartbeats)   # depth is lost ...
    got = sorted(r.r for h in back.heartbeats for r in h.ranges)
    assert got == pytest.approx(sorted(g.range_horizontal), abs=atol_m)      # ... into horizontal ranges
    assert all(hz < r for hz, r in zip(g.range_horizontal, g.range_r))


def test_pose_graph_odometry_reproduces_the_track():
    hbs, truth = exact_log(P0, V, Z, n_cycles=3)
    g = pose_graph(hbs)
    i = 1                                        # robot 2: chain its odometry from its first pose
    rows = np.flatnonzero(g.pose_robot == i)
    x = np.zeros(2)
    th = g.pose_heading[rows[0]]
    for a in rows[:-1]:
        k = int(np.flatnonzero(g.odo_from == a)[0])
        dx, dy, dth = g.odo_delta[k]
        x = x + [math.cos(th) * dx - math.sin(th) * dy, math.sin(th) * dx + math.cos(th) * dy]
        th += dth
    t0, t1 = g.pose_t[rows[0]], g.pose_t[rows[-1]]
    assert x == pytest.approx(truth(t1)[i] - truth(t0)[i], abs=1e-6)


@pytest.mark.parametrize("text, line, field, words", [
    ("VERTEX_SE2 0.0 A0 0 0 0\nVERTEX_FOO 1 2\n", 2, "type", "unknown line type 'VERTEX_FOO'"),
    ("VERTEX_SE2 0.0 A0 0 0\n", 1, None, "VERTEX_SE2 has 4 fields; expected 5"),
    ("VERTEX_SE2 0.0 A0 0 x 0\n", 1, "field 4", "is 'x'; must be a number"),
    ("VERTEX_SE2 0.0 L0 0 0 0\n", 1, "field 2", "not a pose name"),
    ("VERTEX_SE2 0.0 A0 0 0 0\nVERTEX_XYZ L0 0 0 0\n", 2, "type", "3-D line in a 2-D file"),
    ("VERTEX_SE2 0.0 A0 0 0 0\nVERTEX_SE2 1.0 B0 0 0 0\nEDGE_RANGE 0.0 A0 B0 -2 0.01\n", 3, "field 4", ">= 0"),
    ("VERTEX_SE2 0.0 A0 0 0 0\nVERTEX_SE2 1.0 B0 0 0 0\nEDGE_RANGE 0.0 A0 B0 2 0\n", 3, "field 5", "> 0"),
    ("VERTEX_SE2 0.0 A0 0 0 0\nEDGE_RANGE 0.0 A0 C4 2 0.01\n", 2, "field 3", "neither a pose nor a landmark"),
    ("VERTEX_SE3:QUAT 0.0 A0 0 0 -3 0 0 0 1\n", 1, "field 5", "z as depth"),
])
def test_bad_pyfg_is_one_error_naming_file_line_and_field(tmp_path, text, line, field, words):
    p = tmp_path / "bad.pyfg"
    p.write_text(text)
    with pytest.raises(LogFormatError) as ei:
        read_pyfg(p)
    err = ei.value
    assert (err.file, err.line, err.field) == (str(p), line, field)
    assert words in err.message


def test_more_robots_than_letters_is_refused(tmp_path):
    hbs = [Heartbeat(i, 0.1 * i) for i in range(26)] + [Heartbeat(i, 4.0 + 0.1 * i) for i in range(26)]
    with pytest.raises(ValueError, match="at most 25 robots"):
        write_pyfg(tmp_path / "x.pyfg", hbs)
