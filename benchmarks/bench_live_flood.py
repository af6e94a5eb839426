"""``shoal live`` under a flood of garbage datagrams: does it keep its memory and go on accepting?

Starts ``shoal live`` (a subprocess, loopback ports) on a short simulated
20-robot mission's layout, sends it ``--count`` random datagrams (1 to 60
bytes, and every 100th one oversized, 2 kB) over UDP as fast as the socket
takes them, then the mission's real frames.  Prints, and with ``--results`` writes:

* the service's resident memory (VmRSS, MiB) before the flood, after it, and
  after the real frames;
* datagrams sent, received by the service (the kernel drops what overflows
  its socket buffer: those never reach the service), refused by reason, and
  the rate the service handled them at;
* whether every real frame was accepted after the flood, and the journal's
  size (the flood must add nothing to it).

Run:  python benchmarks/bench_live_flood.py [--count 100000] [--results OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np


_SPEED = 50.0     # the mission is replayed at this rate after the flood, and the service's clock runs at it


def _rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _get(base: str, path: str) -> dict:
    with urllib.request.urlopen(base + path, timeout=10) as r:
        return json.loads(r.read())


def _settle(base: str, want_received: int, timeout_s: float = 120.0) -> dict:
    """Health once the queue is empty and nothing new arrived for a moment."""
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        h = _get(base, "/api/health")
        if h["queue"]["waiting"] == 0 and (h["frames"]["received"] >= want_received or
                                           (last is not None and h["frames"]["received"] == last)):
            return h
        last = h["frames"]["received"]
        time.sleep(0.3)
    return _get(base, "/api/health")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100_000, help="garbage datagrams to send")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--results", type=Path, default=None,
                    help="write a results file here (benchmarks/_results.py format)")
    args = ap.parse_args(argv)

    import shoal
    from shoal.io.wire import WireLayout, encode, write_frames
    from shoal.live.replay import replay

    work = Path(tempfile.mkdtemp(prefix="shoal-flood-"))
    res = shoal.simulate(shoal.default_scenario().with_updates(duration_s=40.0), rng=args.seed)
    lay = WireLayout.from_heartbeats(res.heartbeats)
    raw = [(hb.t, encode(hb, lay)) for hb in res.heartbeats]
    write_frames(work / "frames.wf", lay, raw)
    src = Path(__file__).resolve().parents[1] / "src"
    env = dict(os.environ, PYTHONPATH=f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "shoal", "live", "--journal", str(work / "journal"),
                             "--layout", str(work / "frames.wf"), "--listen", "udp://127.0.0.1:0",
                             "--http", "127.0.0.1:0", "--clock-rate", str(_SPEED)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines = []
    try:
        while True:
            line = proc.stdout.readline()
            if not line:
                raise SystemExit("shoal live did not start:\n" + "".join(lines))
            lines.append(line)
            if line.startswith("shoal live: ready"):
                break
        text = "".join(lines)
        udp = ("127.0.0.1", int(re.search(r"udp://127\.0\.0\.1:(\d+)", text).group(1)))
        base = "http://127.0.0.1:" + re.search(r"http://127\.0\.0\.1:(\d+)/", text).group(1)
        rss0 = _rss_mib(proc.pid)

        rng = np.random.default_rng(args.seed)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        t0 = time.perf_counter()
        for k in range(args.count):
            data = bytes(2000) if k % 100 == 99 else rng.bytes(int(rng.integers(1, 61)))
            try:
                sock.sendto(data, udp)
            except OSError:
                pass
            if k % 2000 == 1999:
                time.sleep(0.002)     # let the receiver's socket buffer drain a little
        t_send = time.perf_counter() - t0
        h1 = _settle(base, args.count)
        t_flood = time.perf_counter() - t0
        rss1 = _rss_mib(proc.pid)

        sock.close()
        replay(raw, udp, speed=_SPEED)   # the real mission after the flood, at the clock's rate
        h2 = _settle(base, h1["frames"]["received"] + len(raw))
        rss2 = _rss_mib(proc.pid)
        errs = [r for r in h2["recent_rejects"] if r["reason"] == "tracker"]
        if errs:
            print("worker errors, the last: " + errs[-1]["message"])
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
    jsize = sum(f.stat().st_size for f in (work / "journal").iterdir())
    fig = {
        "garbage_sent": args.count, "send_s": round(t_send, 2),
        "garbage_received": h1["frames"]["received"],
        "garbage_refused": h1["frames"]["rejected"], "garbage_accepted": h1["frames"]["accepted"],
        "refused_by_reason": {k: v for k, v in h1["rejected_by_reason"].items() if v},
        "handled_per_s": round(h1["frames"]["received"] / t_flood, 0),
        "rss_mib": {"before": round(rss0, 1), "after_flood": round(rss1, 1), "after_mission": round(rss2, 1)},
        "mission_frames": len(raw), "mission_accepted": h2["frames"]["accepted"],
        "mission_estimate_cycles": h2["tracker"]["cycles"],
        "journal_bytes": jsize, "errors": h2["errors"],
    }
    print(f"garbage datagrams: {fig['garbage_sent']} sent in {fig['send_s']} s, {fig['garbage_received']} "
          f"reached the service ({fig['handled_per_s']:.0f}/s handled), {fig['garbage_refused']} refused, "
          f"{fig['garbage_accepted']} accepted")
    print("refused by reason: " + ", ".join(f"{k} {v}" for k, v in fig["refused_by_reason"].items()))
    r = fig["rss_mib"]
    print(f"resident memory (MiB): {r['before']} before, {r['after_flood']} after the flood, "
          f"{r['after_mission']} after the mission")
    print(f"after the flood: {fig['mission_accepted']} of {fig['mission_frames']} mission frames accepted, "
          f"{fig['mission_estimate_cycles']} cycles solved; journal {jsize / 1024:.0f} KiB; errors {fig['errors']}")
    if args.results is not None:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _results import write_results

        write_results(args.results, __file__, argv, fig, [])
    return fig


if __name__ == "__main__":
    main()
