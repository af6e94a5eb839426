"""The field table as Markdown, for ``docs/wire.md``."""

from __future__ import annotations

from shoal.io.wire.frame import FIELDS, WireLayout, _V_MOVE, _V_MOVE1, _fmt, field_range


def field_table_markdown(layout: WireLayout | None = None) -> str:
    """The field table as Markdown (``docs/wire.md`` holds it; a test compares).

    Widths that depend on the layout show the attribute and its value under
    ``layout`` (default: 20 robots, default parameters).
    """
    lay = layout if layout is not None else WireLayout.tdma(20, cycle_period_s=60.0)
    rows = ["| # | field | bits | unit | resolution | range | present when | meaning |",
            "|---|---|---|---|---|---|---|---|"]
    for k, f in enumerate(FIELDS):
        if f.name == "pad":
            bits = "0-7"
        elif isinstance(f.bits, int):
            bits = str(f.bits)
        else:
            bits = f"`{f.bits}` = {f.width(lay)}"
        step = f.step(lay) if f.name != "pad" else None
        res = "" if step is None else _fmt(step)
        rng = field_range(f, lay) if f.name != "pad" else None
        rtxt = "" if rng is None else f"{_fmt(rng[0])} .. {_fmt(rng[1])}"
        if f.name == "range":
            rtxt += f"; code {(1 << f.width(lay)) - 1} = escape"
        when = "per range" if f.group == "range" else ""
        if f.when == "escaped":
            when += f", `range` = {(1 << lay.range_bits) - 1}"
        elif f.when:
            when = (when + ", " if when else "") + f"`{f.when}`"
        if f.name == "crc":
            when = "untagged, or `crc_with_tag`"
        when = {"move_x": f"`version` = {_V_MOVE}",
                "move_v": f"`version` = {_V_MOVE1}, or {_V_MOVE} with `move_form` = 0",
                "move_h": f"`version` = {_V_MOVE} with `move_form` = 1"}.get(f.when, when)
        rows.append(f"| {k} | `{f.name}` | {bits} | {f.unit} | {res} | {rtxt} | {when} | {f.description} |")
    return "\n".join(rows) + "\n"
