"""The HTTP side of ``shoal live`` and its receivers: a Starlette app on uvicorn, asyncio sockets.

Read-only by construction: every route is ``GET``; the console's files are a
fixed table of the package's own assets (no path from the request ever
reaches the file system).

Routes::

    GET /                      the operator's console (assets/console.html)
    GET /assets/{name}         one of the console's files (console.js, console.css)
    GET /api/estimate          the latest estimate; ?cycle=K: that cycle's, from the journal
    GET /api/candidates        every candidate configuration of the latest (or ?cycle=K) cycle
    GET /api/health            frames received / accepted / rejected by reason, last heard, latency
    GET /api/history           (cycle, t, status) of every journaled estimate
    GET /api/events            push channel (Server-Sent Events): one "estimate" event per update

Starlette and uvicorn (the ``live`` extra) are imported here only.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import threading
from importlib import resources
from typing import Any, Callable, Sequence

__all__ = ["ASSETS", "Endpoint", "make_app", "parse_endpoint", "serve"]

#: The console's files: name -> media type.  Nothing else is ever served.
ASSETS = {"console.html": "text/html; charset=utf-8", "console.js": "text/javascript; charset=utf-8",
          "console.css": "text/css; charset=utf-8"}


class Endpoint:
    """A place to listen: ``udp://HOST:PORT`` (frames), ``tcp://HOST:PORT`` (JSON lines) or ``stdin``."""

    def __init__(self, scheme: str, host: str = "", port: int = 0):
        self.scheme, self.host, self.port = scheme, host, int(port)

    def __str__(self) -> str:
        return "stdin" if self.scheme == "stdin" else f"{self.scheme}://{self.host}:{self.port}"


def parse_endpoint(text: str, *, schemes: Sequence[str] = ("udp", "tcp", "stdin")) -> Endpoint:
    """``udp://127.0.0.1:5000`` -> Endpoint; ``ValueError`` naming what is wrong."""
    if text == "stdin" and "stdin" in schemes:
        return Endpoint("stdin")
    scheme, sep, rest = text.partition("://")
    if not sep or scheme not in schemes or scheme == "stdin":
        allowed = ", ".join(f"{s}://HOST:PORT" if s != "stdin" else "stdin" for s in schemes)
        raise ValueError(f"{text!r} is not an address to listen on; expected {allowed}")
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: expected {scheme}://HOST:PORT with a port 0-65535 (0: any free port)")
    return Endpoint(scheme, host, int(port))


def is_loopback(host: str) -> bool:
    """Whether ``host`` names the loopback interface only."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Hub:
    """Fan-out of updates to the push channel's clients (one bounded queue each; a slow client misses some)."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self.loop = loop
        self.clients: set[asyncio.Queue] = set()

    def publish_threadsafe(self, est: dict) -> None:
        text = json.dumps(est, allow_nan=False, separators=(",", ":"))
        self.loop.call_soon_threadsafe(self._broadcast, text)

    def _broadcast(self, text: str) -> None:
        for q in list(self.clients):
            if q.full():
                q.get_nowait()
            q.put_nowait(text)


def make_app(service, hub: _Hub | None = None):
    """The Starlette application serving ``service`` (a :class:`~shoal.live.service.LiveService`)."""
    from starlette.applications import Starlette
    from starlette.responses import JSONResponse, Response, StreamingResponse
    from starlette.routing import Route

    assets = {name: resources.files("shoal.live").joinpath("assets", name).read_bytes() for name in ASSETS}

    def _json(obj: Any, status: int = 200):
        return JSONResponse(obj, status_code=status, headers={"Cache-Control": "no-store"})

    def _cycle(request) -> int | None:
        q = request.query_params.get("cycle")
        if q is None:
            return None
        if not q.lstrip("-").isdigit():
            raise ValueError(f"cycle must be an integer; got {q[:40]!r}")
        return int(q)

    def _pick(request, latest: Callable[[], dict | None], part: str):
        try:
            k = _cycle(request)
        except ValueError as exc:
            return _json({"error": str(exc)}, 400)
        if k is None:
            obj = latest()
            if obj is None:
                return _json({"t": None, "status": "waiting", "message": "no cycle solved yet",
                              "origin": service.tracker.origin, "rows": [], "candidates": []})
            return _json(obj)
        rec = service.journaled(k)
        if rec is None:
            return _json({"error": f"no estimate of cycle {k} in the journal"}, 404)
        if part == "estimate":
            rec.pop("candidates", None)
        else:
            rec = {key: rec[key] for key in ("cycle", "t", "status", "state", "message", "n_candidates", "ids",
                                             "candidates")}
        return _json(rec)

    async def console(request):
        return Response(assets["console.html"], media_type=ASSETS["console.html"])

    async def asset(request):
        name = request.path_params["name"]
        if name not in assets:
            return Response("not found", status_code=404, media_type="text/plain")
        return Response(assets[name], media_type=ASSETS[name], headers={"Cache-Control": "no-cache"})

    async def estimate(request):
        return _pick(request, service.estimate, "estimate")

    async def candidates(request):
        return _pick(request, service.candidates, "candidates")

    async def health(request):
        return _json(service.health())

    async def history(request):
        return _json({"cycles": service.history()})

    async def events(request):
        if hub is None:
            return _json({"error": "no push channel in this app"}, 404)
        q: asyncio.Queue = asyncio.Queue(maxsize=8)
        hub.clients.add(q)
        first = service.estimate()

        async def stream():
            try:
                yield "retry: 2000\n\n"
                if first is not None:
                    yield f"event: estimate\ndata: {json.dumps(first, separators=(',', ':'))}\n\n"
                while True:
                    try:
                        text = await asyncio.wait_for(q.get(), timeout=10.0)
                    except asyncio.TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    yield f"event: estimate\ndata: {text}\n\n"
            finally:
                hub.clients.discard(q)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    routes = [
        Route("/", console, methods=["GET"]),
        Route("/assets/{name}", asset, methods=["GET"]),
        Route("/api/estimate", estimate, methods=["GET"]),
        Route("/api/candidates", candidates, methods=["GET"]),
        Route("/api/health", health, methods=["GET"]),
        Route("/api/history", history, methods=["GET"]),
        Route("/api/events", events, methods=["GET"]),
    ]
    return Starlette(routes=routes)


# ---------------------------------------------------------------------------- receivers


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, service):
        self.service = service

    def datagram_received(self, data: bytes, addr) -> None:
        self.service.submit(data, kind="frame", source="udp")

    def error_received(self, exc: Exception) -> None:   # e.g. ICMP port unreachable: not ours to act on
        pass


async def _json_lines(service, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while True:
            try:
                line = await reader.readuntil(b"\n")
            except asyncio.IncompleteReadError as exc:
                if exc.partial.strip():
                    service.submit(exc.partial, kind="json", source="tcp")
                return
            except asyncio.LimitOverrunError:
                service.submit(b"x" * (service.max_line_bytes + 1), kind="json", source="tcp")
                return          # a line longer than the limit: counted as oversized, connection closed
            if line.strip():
                service.submit(line, kind="json", source="tcp")
    except (ConnectionError, OSError):
        return
    finally:
        writer.close()


def _stdin_reader(service) -> None:
    for line in sys.stdin.buffer:
        if line.strip():
            service.submit(line, kind="json", source="stdin")


def _bind(host: str, port: int, kind: int) -> socket.socket:
    from shoal.live.service import LiveError

    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    s = socket.socket(fam, kind)
    if kind == socket.SOCK_STREAM:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind((host, port))
    except OSError as exc:
        s.close()
        what = "udp" if kind == socket.SOCK_DGRAM else "tcp"
        raise LiveError(f"cannot listen on {what} {host}:{port}: {exc.strerror or exc}") from None
    return s


def serve(service, *, http: Endpoint, listen: Sequence[Endpoint], announce: Callable[[str], None] = print) -> None:
    """Run the receivers and the HTTP server until interrupted (SIGINT / SIGTERM)."""
    import uvicorn

    async def main() -> None:
        loop = asyncio.get_running_loop()
        hub = _Hub(loop)
        service.on_update = hub.publish_threadsafe
        service.start()
        closers = []
        where = []
        try:
            for ep in listen:
                if ep.scheme == "udp":
                    sock = _bind(ep.host, ep.port, socket.SOCK_DGRAM)
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                    tr, _ = await loop.create_datagram_endpoint(lambda: _Datagrams(service), sock=sock)
                    closers.append(tr.close)
                    where.append(f"heartbeat frames on udp://{ep.host}:{sock.getsockname()[1]}")
                elif ep.scheme == "tcp":
                    sock = _bind(ep.host, ep.port, socket.SOCK_STREAM)
                    srv = await asyncio.start_server(lambda r, w: _json_lines(service, r, w), sock=sock,
                                                     limit=service.max_line_bytes)
                    closers.append(srv.close)
                    where.append(f"JSON-lines heartbeats on tcp://{ep.host}:{sock.getsockname()[1]}")
                else:
                    threading.Thread(target=_stdin_reader, args=(service,), name="shoal-live-stdin",
                                     daemon=True).start()
                    where.append("JSON-lines heartbeats on stdin")
            hsock = _bind(http.host, http.port, socket.SOCK_STREAM)
            hport = hsock.getsockname()[1]
            config = uvicorn.Config(make_app(service, hub), log_level="warning", lifespan="off",
                                    timeout_graceful_shutdown=1, access_log=False)
            server = uvicorn.Server(config)
            task = asyncio.create_task(server.serve(sockets=[hsock]))
            while not server.started and not task.done():
                await asyncio.sleep(0.01)
            if server.started:
                for w in where:
                    announce(f"shoal live: receiving {w}")
                announce(f"shoal live: console and API on http://{http.host}:{hport}/ (read-only: GET only)")
                announce("shoal live: ready")
            await task
        finally:
            for c in closers:
                c()

    try:
        asyncio.run(main())
    finally:
        service.stop()
