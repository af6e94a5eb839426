"""Two-file CSV logs (ranges; navigation): import, export, round trip, and one error per bad value."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from shoal import LogFormatError
from shoal.io.csvlog import read_csv_log, write_csv_log
from shoal.model import GpsFix, Heartbeat, Range
from shoal.solve import exact_log

P0 = np.array([[0.0, 0.0], [12.0, 3.0], [4.0, 14.0], [-9.0, 7.0]])
Z = np.array([10.0, 14.0, 8.0, 20.0])
V = np.array([[0.5, 0.2], [0.1, 0.6], [-0.3, 0.4], [0.6, -0.2]])
atol_deg = 1e-8   # lat/lon are written to 1e-9 deg (0.1 mm)


def _key(h: Heartbeat):
    """What the CSV keeps of a heartbeat: sender, time, navigation, and each range with its time (in time order)."""
    return (h.id, h.t, h.depth, h.heading, h.speed,
            sorted((t, r.id, r.r) for r, t in zip(h.ranges, h.range_times())))


def test_log_to_csv_and_back_keeps_every_heartbeat_and_range(tmp_path):
    hbs, _ = exact_log(P0, V, Z, n_cycles=4)
    hbs = [replace(h, heading=round(h.heading, 6), speed=round(h.speed, 6),   # the CSV's 1e-6 resolution
                   ranges=tuple(replace(r, r=round(r.r, 6), t=round(r.t, 6)) for r in h.ranges))
           for h in hbs]
    hbs[5] = replace(hbs[5], gps=GpsFix(42.14, 12.24), depth=None)     # a surfaced robot without depth
    hbs[6] = replace(hbs[6], ranges=hbs[6].ranges + (Range(hbs[6].ranges[0].id, 7.25, hbs[6].t - 0.5),))
    n_r, n_nav = write_csv_log(hbs, tmp_path / "ranges.csv", tmp_path / "nav.csv")
    assert (n_r, n_nav) == (sum(len(h.ranges) for h in hbs), len(hbs))
    back = read_csv_log(tmp_path / "ranges.csv", tmp_path / "nav.csv")
    assert [_key(h) for h in back] == [_key(h) for h in sorted(hbs, key=lambda h: (h.t, h.id))]
    g = next(h for h in back if h.gps is not None)
    assert (g.id, g.t) == (hbs[5].id, hbs[5].t)
    assert g.gps.lat == pytest.approx(42.14, abs=atol_deg) and g.gps.lon == pytest.approx(12.24, abs=atol_deg)


def test_hand_written_csv(tmp_path):
    (tmp_path / "r.csv").write_text("t,id,neighbour,r,snr\n"           # extra columns are ignored
                                    "1.2,1,2,10.5,30\n"
                                    "1.9,1,2,10.7,28\n"                  # again the same neighbour
                                    "2.5,2,1,10.6,31\n"
                                    "9.0,2,1,11.0,29\n")                 # after robot 2's last nav row
    (tmp_path / "n.csv").write_text("t,id,heading,depth,speed\n"
                                    "0.0,1,90,5.0,0.5\n"
                                    "2.0,1,91,,0.5\n"                    # depth not known
                                    "3.0,2,270,6.5,\n")                  # speed not known
    hbs = read_csv_log(tmp_path / "r.csv", tmp_path / "n.csv")
    assert [(h.id, h.t) for h in hbs] == [(1, 0.0), (1, 2.0), (2, 3.0), (2, 9.0)]
    assert hbs[1].ranges == (Range(2, 10.5, 1.2), Range(2, 10.7, 1.9)) and hbs[1].depth is None
    assert hbs[2].ranges == (Range(1, 10.6, 2.5),) and hbs[2].speed is None and hbs[2].heading == 270.0
    assert hbs[3].ranges == (Range(1, 11.0, 9.0),) and hbs[3].heading is None   # a heartbeat of its own


def test_ranges_alone(tmp_path):
    (tmp_path / "r.csv").write_text("t,id,neighbour,r\n2.0,1,2,5.0\n2.0,1,3,6.0\n4.0,1,2,5.1\n")
    hbs = read_csv_log(tmp_path / "r.csv")
    assert [(h.id, h.t, len(h.ranges)) for h in hbs] == [(1, 2.0, 2), (1, 4.0, 1)]


@pytest.mark.parametrize("which, text, line, field, words", [
    ("r", "t,id,r\n1,1,5\n", 1, None, "lacks column(s) neighbour"),
    ("r", "t,id,neighbour,r\n1,1,2,5\n2,1,2,-3\n", 3, "r", "-3 m; must be >= 0"),
    ("r", "t,id,neighbour,r\n1,1,2,5\n2,1,x,3\n", 3, "neighbour", "must be an integer"),
    ("r", "t,id,neighbour,r\n1,1,2,5\n2,1,1,3\n", 3, "neighbour", "range to itself"),
    ("r", "t,id,neighbour,r\n1,1,2,5\nsoon,1,2,3\n", 3, "t", "must be a number"),
    ("r", "t,id,neighbour,r\n1,1,2\n", 2, None, "has 3 fields"),
    ("n", "t,id,heading\n0,1,360\n", 2, "heading", "must be < 360"),
    ("n", "t,id,depth\n0,1,-2\n", 2, "depth", "must be >= 0"),
    ("n", "t,id,speed\n0,1,nan\n", 2, "speed", "must be finite"),
    ("n", "t,id,lat,lon\n0,1,42.1,12.2\n4,1,42.1,\n", 3, "lon", "both lat and lon"),
    ("n", "id,heading\n1,90\n", 1, None, "lacks column(s) t"),
])
def test_bad_csv_is_one_error_naming_file_line_and_column(tmp_path, which, text, line, field, words):
    r, n = tmp_path / "r.csv", tmp_path / "n.csv"
    r.write_text("t,id,neighbour,r\n1,1,2,5\n")
    n.write_text("t,id\n0,1\n")
    bad = r if which == "r" else n
    bad.write_text(text)
    with pytest.raises(LogFormatError) as ei:
        read_csv_log(r, n)
    err = ei.value
    assert (err.file, err.line, err.field) == (str(bad), line, field)
    assert words in err.message


def test_fast_navigation_decimated_to_a_period(tmp_path):
    """10 Hz navigation and ranges at their own times: one heartbeat per robot every 2 s, no range lost."""
    rows = ["t,id,heading,depth,speed"]
    for i in (1, 2):
        rows += [f"{k / 10:.1f},{i},{(10 * i + k) % 360},5,0.5" for k in range(0, 81)]
    (tmp_path / "n.csv").write_text("\n".join(rows) + "\n")
    rng = np.random.default_rng(3)
    rt = np.sort(rng.uniform(0.0, 8.0, 40))
    (tmp_path / "r.csv").write_text("t,id,neighbour,r\n" + "".join(f"{t:.3f},{1 + k % 2},{2 - k % 2},{10 + t:.3f}\n"
                                                                   for k, t in enumerate(rt)))
    full = read_csv_log(tmp_path / "r.csv", tmp_path / "n.csv")
    hbs = read_csv_log(tmp_path / "r.csv", tmp_path / "n.csv", period_s=2.0)
    assert len(full) == 162
    assert sorted((h.id, h.t) for h in hbs) == [(i, t) for i in (1, 2) for t in (0.0, 2.0, 4.0, 6.0, 8.0)]
    assert sorted((h.id, r.t) for h in hbs for r in h.ranges) == sorted((h.id, r.t) for h in full for r in h.ranges)
    assert all(r.t <= h.t for h in hbs for r in h.ranges)      # each carried by a heartbeat sent after it
