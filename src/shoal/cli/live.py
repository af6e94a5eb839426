"""Live operation: ``shoal live``, ``shoal replay`` and ``shoal journal export`` (docs/live.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer

from shoal.cli._app import app

journal_app = typer.Typer(name="journal", help="Work with a 'shoal live' journal folder.", no_args_is_help=True,
                          add_completion=False, rich_markup_mode=None)
app.add_typer(journal_app, name="journal")


def _read_layout(path: Path):
    """A wire layout from a JSON file (``WireLayout.to_dict``) or a frame file's header."""
    from shoal.errors import ConfigError
    from shoal.io.ingest import is_frame_file
    from shoal.io.wire import WireLayout, read_raw_frames

    if is_frame_file(path):
        return read_raw_frames(path)[0]
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the wire layout: {exc.strerror}", file=str(path)) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not a JSON wire layout: {exc}", file=str(path)) from None
    try:
        return WireLayout.from_dict(d)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{path}: bad wire layout: {exc}", file=str(path)) from None


def _endpoint(text: str, option: str, schemes):
    from shoal.live.app import parse_endpoint

    try:
        return parse_endpoint(text, schemes=schemes)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint=option) from None


@app.command("live")
def live_cmd(
    journal: Path = typer.Option(..., "--journal", help="Journal folder (SQLite); an existing one is resumed."),
    listen: list[str] = typer.Option(["udp://127.0.0.1:5600"], "--listen",
                                     help="Where heartbeats arrive (repeatable): udp://HOST:PORT (binary frames, "
                                          "one per datagram, as a modem gateway forwards them), tcp://HOST:PORT or "
                                          "stdin (JSON-lines heartbeats, for bench tests). Port 0: any free port."),
    http: str = typer.Option("127.0.0.1:8765", "--http", help="HOST:PORT of the console and the JSON API."),
    layout: Path | None = typer.Option(None, "--layout",
                                       help="The swarm's wire layout: a JSON file (shoal replay --layout-out) or a "
                                            "frame file (shoal encode), whose header holds it. Needed for frames; "
                                            "a resumed journal keeps its own."),
    key: Path | None = typer.Option(None, "--key", help="Swarm key file: frames must carry a valid tag."),
    method: str = typer.Option("speed", "--method",
                               help="The tracker's method: 'speed' (Method 1), 'heading' (Method 2), 'swarm' "
                                    "(the merged swarm); one the tracker refuses is an error."),
    origin: int | None = typer.Option(None, "--origin", help="Origin robot id (default: the smallest id)."),
    window: int | None = typer.Option(None, "--window", help="Cycles in the tracker's sliding window."),
    clock_rate: float = typer.Option(1.0, "--clock-rate",
                                     help="Swarm seconds per wall-clock second: 1 in the field; the replay's "
                                          "--speed in a rehearsal. Resolves the frames' cycle counter only."),
    clock_start: float | None = typer.Option(None, "--clock-start",
                                             help="What the swarm clock reads now (s); it stands there until the "
                                                  "first heartbeat is accepted. Default: the layout's t0 for a new "
                                                  "journal; a resumed one runs on from its last heartbeat."),
    checkpoint_every: int = typer.Option(5, "--checkpoint-every", min=1,
                                         help="Journal the tracker's state every this many cycles."),
) -> None:
    """Receive heartbeats, journal and track them, and serve the live configuration over HTTP.

    Every accepted heartbeat is committed to the journal before it is used;
    after a crash, the same command resumes where it stopped.
    Garbage, truncated, oversized, corrupted, forged and replayed input is
    refused and counted by reason (GET /api/health), never journaled.
    """
    from shoal.cli.wire import _read_key
    from shoal.live.app import is_loopback, serve
    from shoal.live.service import LiveError, LiveService

    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as exc:
        raise LiveError(f"shoal live needs {exc.name}, which is not installed: pip install 'shoal[live]'") from None

    eps = [_endpoint(x, "--listen", ("udp", "tcp", "stdin")) for x in listen]
    hep = _endpoint(f"http://{http}" if "://" not in http else http, "--http", ("http",))
    lay = _read_layout(layout) if layout is not None else None
    k = _read_key(key)
    if not math.isfinite(clock_rate) or clock_rate <= 0:
        raise typer.BadParameter(f"must be a number > 0; got {clock_rate}", param_hint="--clock-rate")
    opts = {} if window is None else {"window": window}
    svc = LiveService(journal, layout=lay, key=k, method=method, origin=origin, clock_rate=clock_rate,
                      clock_start_s=clock_start, checkpoint_every=checkpoint_every, tracker_options=opts)
    if svc.layout is None and any(e.scheme == "udp" for e in eps):
        svc.stop()
        raise typer.BadParameter("frames cannot be decoded without the swarm's wire layout: give --layout "
                                 "(a JSON layout or a frame file)", param_hint="--layout")

    def say(line: str) -> None:
        typer.echo(line)

    h = svc.health()
    if h["frames"]["accepted"]:
        est = svc.estimate()
        say(f"shoal live: journal {journal}: resumed, {h['frames']['accepted']} heartbeats journaled"
            + (f", latest cycle {est['cycle']}" if est else "")
            + f"; {h['resumed']['frames_pushed_again']} pushed again after the last checkpoint")
    else:
        say(f"shoal live: journal {journal}: new")
    lay = svc.layout
    say(f"shoal live: tracking with method {svc.method!r}, origin "
        + (str(svc.origin_arg) if svc.origin_arg is not None else "the smallest id")
        + (f"; swarm of {lay.n_robots} robots, cycle {lay.cycle_period_s:.6g} s" if lay is not None else "")
        + ("; frames must carry a valid tag (--key)" if k is not None else "; frames not authenticated (no --key)")
        + (f"; swarm clock at {clock_rate:g}x wall time" if clock_rate != 1 else ""))
    for e in eps + [hep]:
        if e.scheme != "stdin" and not is_loopback(e.host):
            say(f"shoal live: warning: {e} is not a loopback address: reachable from the network")
    serve(svc, http=hep, listen=eps, announce=say)


@app.command("replay")
def replay_cmd(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines) or frame file (shoal encode)."),
    to: str = typer.Option(..., "--to", help="udp://HOST:PORT of the receiver (shoal live --listen)."),
    speed: float = typer.Option(1.0, "--speed", help="Time acceleration (10: ten times real time)."),
    loss: float = typer.Option(0.0, "--loss", min=0.0, max=1.0, help="Probability a frame is dropped."),
    corrupt: float = typer.Option(0.0, "--corrupt", min=0.0, max=1.0,
                                  help="Probability a frame is sent with one bit flipped."),
    key: Path | None = typer.Option(None, "--key", help="Swarm key file: tag the frames (a JSON log only)."),
    seed: int | None = typer.Option(None, "--seed", help="Seed for --loss and --corrupt."),
    layout_out: Path | None = typer.Option(None, "--layout-out",
                                           help="Write the wire layout used (JSON) here, for shoal live --layout."),
) -> None:
    """Send a log's heartbeats as binary frames, one per datagram, at real or accelerated time.

    A JSON log is encoded with the layout inferred from it (as shoal encode
    does); a frame file is sent as it is.  Rehearses a mission end to end.
    """
    from shoal.cli.wire import _layout_for, _read, _read_key, encode_log
    from shoal.io.ingest import is_frame_file
    from shoal.io.wire import read_raw_frames
    from shoal.live.replay import replay

    ep = _endpoint(to, "--to", ("udp",))
    if not speed > 0:
        raise typer.BadParameter(f"must be > 0; got {speed}", param_hint="--speed")
    k = _read_key(key)
    if is_frame_file(log):
        lay, frames, bad = read_raw_frames(log)
        if bad:
            typer.echo(f"{log}: {bad} damaged records skipped", err=True)
        if k is not None:
            typer.echo(f"{log}: a frame file is sent as it is; --key ignored", err=True)
    else:
        hbs, lines = _read(log)
        lay = _layout_for(log, hbs, cycle_period=None, t0=None, sound_speed=1500.0, time_tolerance=None,
                          tag_bytes=4, tag_only=False, drop_stale=False)
        frames = encode_log(log, hbs, lines, lay, k)
    if layout_out is not None:
        layout_out.write_text(json.dumps(lay.to_dict(), indent=1) + "\n", encoding="utf-8")
    span = (max(t for t, _ in frames) - min(t for t, _ in frames)) if frames else 0.0
    typer.echo(f"shoal replay: {len(frames)} frames of {lay.n_robots} robots over {span:.1f} s of mission, to {ep} "
               f"at {speed:g}x (about {span / speed:.1f} s)")
    st = replay(frames, (ep.host, ep.port), speed=speed, loss=loss, corrupt=corrupt, rng=seed)
    typer.echo(f"shoal replay: {st.sent} sent ({st.corrupted} with a bit flipped), {st.dropped} dropped, "
               f"in {st.wall_s:.1f} s")


@journal_app.command("export")
def journal_export_cmd(
    folder: Path = typer.Argument(..., help="Journal folder of a 'shoal live' run."),
    out: Path = typer.Option(..., "--out", "-o", help="Heartbeat log (JSON Lines) to write."),
) -> None:
    """Write the journal's accepted heartbeats as a heartbeat log, for shoal solve and shoal report."""
    from shoal.cli._input import check_outputs
    from shoal.errors import ConfigError
    from shoal.live.journal import Journal

    check_outputs(("--out", out))
    try:
        j = Journal(folder, readonly=True)
    except FileNotFoundError:
        raise ConfigError(f"{folder}: not a shoal live journal (no journal.sqlite)", file=str(folder)) from None
    with j:
        n = j.export_log(out)
        cycles = len(j.estimate_index())
    typer.echo(f"{out}: {n} heartbeats from the journal {folder} ({cycles} cycles were estimated live)")
