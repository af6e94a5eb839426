"""Commands on the binary wire format: ``shoal encode``, ``shoal decode``, ``shoal link``.

The wire layout (swarm ids and TDMA schedule) of a log is inferred from the
log itself (:meth:`shoal.io.wire.WireLayout.from_heartbeats`) unless options
give it; ``shoal encode`` stores it in the frame file's header, so ``shoal
decode`` needs nothing but the file (and the key, for authenticated frames).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from shoal.cli._app import app

_KEY_HELP = "File holding the shared swarm key (its raw bytes, at least 16)."


def _read_key(path: Path | None) -> bytes | None:
    from shoal.errors import ConfigError

    if path is None:
        return None
    try:
        key = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read key file: {exc.strerror}", file=str(path)) from None
    if len(key) < 16:
        raise ConfigError(f"{path}: key file holds {len(key)} bytes; a swarm key needs at least 16 (128 bits)",
                          file=str(path))
    return key


def _layout_for(log: Path, heartbeats: Any, *, cycle_period: float | None, t0: float | None,
                sound_speed: float, time_tolerance: float | None, tag_bytes: int, tag_only: bool,
                drop_stale: bool) -> Any:
    from shoal.errors import ConfigError, LogFormatError
    from shoal.io.wire import WireLayout

    if not heartbeats:
        raise LogFormatError("the log holds no heartbeats", file=str(log))
    try:
        return WireLayout.from_heartbeats(
            heartbeats, cycle_period_s=cycle_period, t0_s=t0, sound_speed_mps=sound_speed,
            time_tolerance_s=time_tolerance, tag_bytes=tag_bytes, crc_with_tag=not tag_only,
            on_stale="drop" if drop_stale else "raise")
    except (ValueError, TypeError) as exc:
        if cycle_period is not None or t0 is not None:
            raise ConfigError(f"{log}: bad wire layout: {exc}", file=str(log)) from None
        raise LogFormatError(f"cannot infer the wire layout: {exc}", file=str(log)) from None


def _read(log: Path, skip_bad: bool = False, rejects: Path | None = None) -> tuple[Any, list[int]]:
    from shoal.cli._input import read_heartbeats

    return read_heartbeats(log, skip_bad=skip_bad, rejects=rejects)


def _field_error(exc: Exception, log: Path, line: int) -> Exception:
    from shoal.errors import LogFormatError

    fld = getattr(exc, "field", None)
    msg = getattr(exc, "message", str(exc))
    return LogFormatError(f"{msg} (the wire format cannot carry it)", file=str(log), line=line, field=fld)


def encode_log(log: Path, heartbeats: Any, lines: list[int], layout: Any, key: bytes | None) -> list:
    """``(t, frame)`` of every heartbeat of ``log``; the first the wire cannot carry is a LogFormatError (its line)."""
    from shoal.io.wire import encode
    from shoal.io.wire.frame import _FieldValueError

    frames = []
    for hb, line in zip(heartbeats, lines):
        try:
            frames.append((hb.t, encode(hb, layout, key=key)))
        except _FieldValueError as exc:
            raise _field_error(exc, log, line) from None
    return frames


_CYCLE = typer.Option(None, "--cycle-period", help="TDMA cycle period, s (default: inferred from the log).")
_T0 = typer.Option(None, "--t0", help="Start of cycle 0, s (default: the log's first emission).")
_C = typer.Option(1500.0, "--sound-speed", help="Sound speed assumed for ranges, m/s.")
_TOL = typer.Option(None, "--time-tolerance",
                    help="Largest distance of a time from its TDMA slot, s (default: a quarter of a slot).")
_TAGB = typer.Option(4, "--tag-bytes", help="Authentication tag length, bytes (with --key).")
_TAGONLY = typer.Option(False, "--tag-only", help="Authenticated frames carry no CRC (the tag protects them).")
_STALE = typer.Option(False, "--drop-stale", help="Leave out ranges too old for the age field instead of failing.")
_SKIP = typer.Option(False, "--skip-bad", help="Skip malformed log lines instead of stopping (counted and reported, "
                     "like shoal solve --skip-bad).")
_REJ = typer.Option(None, "--rejects", help="Write every rejected log line here, one JSON object a line.")


@app.command("encode")
def encode_cmd(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines)."),
    out: Path = typer.Option(..., "--out", help="Frame file to write."),
    key: Path | None = typer.Option(None, "--key", help=_KEY_HELP),
    cycle_period: float | None = _CYCLE,
    t0: float | None = _T0,
    sound_speed: float = _C,
    time_tolerance: float | None = _TOL,
    tag_bytes: int = _TAGB,
    tag_only: bool = _TAGONLY,
    drop_stale: bool = _STALE,
    skip_bad: bool = _SKIP,
    rejects: Path | None = _REJ,
) -> None:
    """Encode a heartbeat log as binary frames (one per heartbeat) in a frame file.

    A malformed log line stops it (file, line, field) unless --skip-bad, which
    leaves the line out, counts it and, with --rejects, writes it aside.
    """
    from shoal.cli._input import check_outputs
    from shoal.io.wire import write_frames

    check_outputs(("--out", out), ("--rejects", rejects), inputs=(log, key))
    k = _read_key(key)
    hbs, lines = _read(log, skip_bad, rejects)
    layout = _layout_for(log, hbs, cycle_period=cycle_period, t0=t0, sound_speed=sound_speed,
                         time_tolerance=time_tolerance, tag_bytes=tag_bytes, tag_only=tag_only,
                         drop_stale=drop_stale)
    frames = encode_log(log, hbs, lines, layout, k)
    n = write_frames(out, layout, frames)
    total = sum(len(f) for _, f in frames)
    typer.echo(f"{out}: {n} frames, {total} bytes of frames ({total / max(n, 1):.1f} per heartbeat); "
               f"{layout.n_robots} robots, cycle {layout.cycle_period_s:.6g} s"
               + (f", {layout.tag_bytes}-byte tags" if k is not None else ""))


@app.command("decode")
def decode_cmd(
    frames: Path = typer.Argument(..., help="Frame file written by 'shoal encode'."),
    out: Path = typer.Option(..., "--out", help="Heartbeat log (JSON Lines) to write."),
    key: Path | None = typer.Option(None, "--key", help=_KEY_HELP),
    rejects: Path | None = typer.Option(None, "--rejects",
                                        help="Where refused frames go (default: OUT.rejects.jsonl)."),
    strict: bool = typer.Option(False, "--strict", help="Stop at the first bad frame (exit 2)."),
) -> None:
    """Decode a frame file back into a heartbeat log.

    Corrupted, forged or replayed frames are refused, counted and written to
    the rejects file; the rest are decoded.  Exit status 0 when every frame
    decoded, 1 when some were refused, 2 on an error (or any bad frame with
    --strict).
    """
    from shoal.cli._input import check_outputs
    from shoal.io.log import write_log
    from shoal.io.wire import read_frames

    rej = rejects if rejects is not None else out.with_name(out.name + ".rejects.jsonl")
    check_outputs(("--out", out), ("--rejects", None if strict else rej), inputs=(frames, key))
    k = _read_key(key)
    res = read_frames(frames, key=k, on_error="raise" if strict else "skip", rejects=None if strict else rej)
    write_log(out, res.heartbeats)
    msg = f"{frames}: {len(res.heartbeats)} heartbeats decoded to {out}"
    if res.ok:
        typer.echo(msg)
        return
    for p in res.problems[:20]:
        typer.echo(str(p), err=True)
    if len(res.problems) > 20:
        typer.echo(f"... and {len(res.problems) - 20} more", err=True)
    kinds = ", ".join(f"{v} {k_}" for k_, v in sorted(res.counts().items()))
    typer.echo(f"{msg}; {len(res.problems)} refused ({kinds}); written to {res.rejects_path}", err=True)
    raise typer.Exit(1)


@app.command("link")
def link_cmd(
    log: Path = typer.Argument(..., help="Heartbeat log (JSON Lines)."),
    bitrate: list[float] = typer.Option([80.0, 1000.0], "--bitrate", help="Link bit rate, bit/s (repeatable)."),
    tag_bytes: int = typer.Option(0, "--tag-bytes", help="Size as authenticated frames with this tag, bytes (0: none)."),
    tag_only: bool = _TAGONLY,
    max_range: float | None = typer.Option(None, "--max-range",
                                           help="Guard time per slot = this / sound speed, m (default: longest range in the log)."),
    cycle_period: float | None = _CYCLE,
    t0: float | None = _T0,
    sound_speed: float = _C,
    time_tolerance: float | None = _TOL,
    drop_stale: bool = _STALE,
    skip_bad: bool = _SKIP,
    rejects: Path | None = _REJ,
) -> None:
    """Print what the log costs on the acoustic link: bytes per heartbeat, bits per cycle, cycle length.

    When heartbeats carry a ``move``, the sizes and cycle lengths are shown
    again without it, so its cost can be read off.

    Each size is shown for the binary wire frame and for the same heartbeat as
    compact JSON (one log line without its newline).  The cycle length at a
    bit rate is n_robots x (largest frame / bit rate + guard), the guard being
    the propagation time over the longest range; modem preambles are not counted.
    A malformed log line stops it unless --skip-bad (left out, counted, --rejects).
    """
    import statistics

    from shoal.cli._input import check_outputs
    from shoal.errors import ConfigError
    from shoal.io.wire import cycle_length_s, frame_size_bytes, link_budget
    from shoal.io.wire.frame import _FieldValueError

    check_outputs(("--rejects", rejects), inputs=(log,))
    for b in bitrate:
        if not b > 0:
            raise ConfigError(f"--bitrate must be > 0 bit/s; got {b}")
    if tag_bytes < 0:
        raise ConfigError(f"--tag-bytes must be >= 0; got {tag_bytes}")
    hbs, lines = _read(log, skip_bad, rejects)
    layout = _layout_for(log, hbs, cycle_period=cycle_period, t0=t0, sound_speed=sound_speed,
                         time_tolerance=time_tolerance, tag_bytes=tag_bytes or 4, tag_only=tag_only,
                         drop_stale=drop_stale)
    key = b"\0" * 16 if tag_bytes else None  # the size depends only on whether a tag is sent
    for hb, line in zip(hbs, lines):  # name the first heartbeat the wire cannot carry
        try:
            frame_size_bytes(hb, layout, key=key)
        except _FieldValueError as exc:
            raise _field_error(exc, log, line) from None
    lb = link_budget(hbs, layout, bitrates_bps=bitrate, key=key, guard_m=max_range)
    n = lb.n_robots
    n_ranges = statistics.mean(len(hb.ranges) for hb in hbs)
    auth = f", {tag_bytes}-byte tag{' (no CRC)' if tag_only else ''}" if tag_bytes else ""
    typer.echo(f"{log}: {lb.n_heartbeats} heartbeats from {n} robots, {n_ranges:.1f} ranges each on average; "
               f"TDMA cycle {layout.cycle_period_s:.6g} s" + ("" if cycle_period else " (inferred from the log)"))
    typer.echo(f"{'':24}{'wire' + auth:>18}{'JSON':>12}")
    typer.echo(f"{'bytes/heartbeat, mean':24}{lb.wire_bytes_mean:>18.1f}{lb.json_bytes_mean:>12.1f}")
    typer.echo(f"{'bytes/heartbeat, max':24}{lb.wire_bytes_max:>18d}{lb.json_bytes_max:>12d}")
    typer.echo(f"{'bits/cycle, mean':24}{8 * n * lb.wire_bytes_mean:>18.0f}{8 * n * lb.json_bytes_mean:>12.0f}")
    typer.echo(f"{'bits/cycle, max':24}{lb.wire_bits_per_cycle_max:>18d}{lb.json_bits_per_cycle_max:>12d}")
    typer.echo(f"cycle length = {n} x (max frame / bit rate + guard {lb.guard_s:.4f} s = {lb.guard_m:.1f} m / "
               f"{sound_speed:g} m/s):")
    for b, cw, cj in lb.cycles:
        typer.echo(f"{f'  at {b:g} bit/s':24}{cw:>16.2f} s{cj:>10.1f} s")
    if not lb.n_moves:
        typer.echo("move: no heartbeat carries one")
        return
    typer.echo(f"move: {lb.n_moves} of {lb.n_heartbeats} heartbeats carry one (on the wire in place of the speed); "
               "without it:")
    typer.echo(f"{'bytes/heartbeat, mean':24}{lb.wire_bytes_mean_without_move:>18.1f}"
               f"{lb.json_bytes_mean_without_move:>12.1f}")
    typer.echo(f"{'bytes/heartbeat, max':24}{lb.wire_bytes_max_without_move:>18d}{lb.json_bytes_max_without_move:>12d}")
    for b, _, _ in lb.cycles:
        cw = cycle_length_s(lb.wire_bytes_max_without_move, n, b, guard_s=lb.guard_s)
        cj = cycle_length_s(lb.json_bytes_max_without_move, n, b, guard_s=lb.guard_s)
        typer.echo(f"{f'  cycle at {b:g} bit/s':24}{cw:>16.2f} s{cj:>10.1f} s")
