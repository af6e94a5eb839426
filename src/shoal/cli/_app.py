"""The typer application every command module registers on."""

import typer

app = typer.Typer(
    name="shoal",
    help="Relative localisation of an underwater robot swarm from acoustic ranges, "
    "compass, depth and speed (NED metres, degrees clockwise from north, seconds).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


@app.callback()
def _root() -> None:
    """shoal: the shape of an underwater swarm from acoustic ranges, compass, depth and speed."""
