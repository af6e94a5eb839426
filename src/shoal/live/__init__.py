"""Live operation: heartbeats as they arrive, journaled, tracked and served to the operator.

* :mod:`shoal.live.journal` -- the SQLite journal of a run (every accepted
  heartbeat, every estimate, the tracker's checkpoints); no network, no HTTP;
* :mod:`shoal.live.service` -- the receive path (screen, decode, authenticate,
  journal, track) and the figures the HTTP side serves;
* :mod:`shoal.live.app` -- the Starlette application (JSON API, push channel,
  the operator's console) and the asyncio receivers, run on uvicorn;
* :mod:`shoal.live.replay` -- sending a log's heartbeats as frames, at real or
  accelerated time, to rehearse a mission.

``shoal live``, ``shoal replay`` and ``shoal journal export`` are the commands
(``docs/live.md``).  Starlette and uvicorn are the ``live`` extra; they are
imported only by :mod:`shoal.live.app`.
"""

from shoal.live.journal import Journal
from shoal.live.service import LiveError, LiveService, SwarmClock

__all__ = ["Journal", "LiveError", "LiveService", "SwarmClock"]
