"""Shared fixtures: a ``shoal live`` process on loopback ports, and a short simulated 20-robot mission."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest


class LiveProcess:
    """``shoal live`` in a subprocess on free loopback ports (port 0), read back from its start-up lines."""

    def __init__(self, *args: str, cwd: Path, timeout_s: float = 60.0):
        src = Path(__file__).resolve().parents[1] / "src"
        env = dict(os.environ, PYTHONPATH=f"{src}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
                   PYTHONUNBUFFERED="1", NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
        cmd = [sys.executable, "-m", "shoal", "live", "--listen", "udp://127.0.0.1:0", "--listen",
               "tcp://127.0.0.1:0", "--http", "127.0.0.1:0", *args]
        self.proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.lines: list[str] = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line.rstrip("\n"))
            if line.startswith("shoal live: ready"):
                break
        text = "\n".join(self.lines)
        m_udp = re.search(r"udp://127\.0\.0\.1:(\d+)", text)
        m_tcp = re.search(r"tcp://127\.0\.0\.1:(\d+)", text)
        m_http = re.search(r"http://127\.0\.0\.1:(\d+)/", text)
        if not (m_udp and m_tcp and m_http and self.lines[-1:] == ["shoal live: ready"]):
            self.kill()
            raise AssertionError("shoal live did not start:\n" + text + "\n" + (self.proc.stdout.read() or ""))
        self.udp = ("127.0.0.1", int(m_udp.group(1)))
        self.tcp = ("127.0.0.1", int(m_tcp.group(1)))
        self.http = f"http://127.0.0.1:{m_http.group(1)}"

    def get(self, path: str, timeout: float = 10.0):
        with urllib.request.urlopen(self.http + path, timeout=timeout) as r:
            return json.loads(r.read().decode("utf-8"))

    def wait_for(self, pred, timeout_s: float = 20.0, path: str = "/api/health"):
        """Poll ``path`` until ``pred(json)`` holds; the last body."""
        end = time.monotonic() + timeout_s
        body = None
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"shoal live exited ({self.proc.returncode}):\n" + self.stop())
            body = self.get(path)
            if pred(body):
                return body
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting on {path}: {json.dumps(body)[:2000]}")

    def kill(self, sig=signal.SIGKILL) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def stop(self) -> str:
        """SIGTERM, wait, and the rest of its output."""
        self.kill(signal.SIGTERM)
        rest = self.proc.stdout.read() or ""
        return "\n".join(self.lines) + "\n" + rest


@pytest.fixture
def live_process(tmp_path):
    """A factory of :class:`LiveProcess` in ``tmp_path``; every one started is killed at the end."""
    started: list[LiveProcess] = []

    def start(*args: str) -> LiveProcess:
        p = LiveProcess(*args, cwd=tmp_path)
        started.append(p)
        return p

    yield start
    for p in started:
        p.kill()


@pytest.fixture(scope="session")
def mission20(tmp_path_factory):
    """A short simulated mission of the default 20-robot scenario, its log and its frame file.

    Returns a dict: ``log`` (JSON Lines), ``frames`` (frame file), ``layout``,
    ``raw`` (the frames as ``(t, bytes)``), ``heartbeats``.
    """
    import shoal
    from shoal.io.wire import WireLayout, encode, write_frames

    folder = tmp_path_factory.mktemp("mission20")
    res = shoal.simulate(shoal.default_scenario().with_updates(duration_s=40.0), rng=1)
    hbs = list(res.heartbeats)
    log = folder / "heartbeats.jsonl"
    shoal.write_log(log, hbs)
    lay = WireLayout.from_heartbeats(hbs)
    raw = [(hb.t, encode(hb, lay)) for hb in hbs]
    frames = folder / "frames.wf"
    write_frames(frames, lay, raw)
    return {"log": log, "frames": frames, "layout": lay, "raw": raw, "heartbeats": hbs, "folder": folder}
