"""MkDocs hook: the ``shoal`` command as a click object, for the CLI reference page.

``docs/cli.md`` renders every command's help with mkdocs-click, which imports a
module by name and reads a click command from it; typer builds that command
from ``shoal.cli.app``.  Registered as ``shoal_docs_cli`` so mkdocs-click can
import it.
"""

import sys

import typer

from shoal.cli import app

cli = typer.main.get_command(app)
sys.modules["shoal_docs_cli"] = sys.modules[__name__]
