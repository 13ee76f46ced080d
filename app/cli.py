"""The ``semmap`` command. Each command lives in its own module under ``semmap_app.commands``;
this file only assembles them and turns semmap's errors into messages without tracebacks."""
from __future__ import annotations

import importlib
import logging
import sys

import typer
from rich.console import Console

from semmap_core.errors import SemmapError

cli = typer.Typer(
    name="semmap",
    help="Object-oriented semantic mapping of dynamic scenes from RGB-D, streamed to Rerun.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
err_console = Console(stderr=True)


@cli.callback()
def _root(verbose: bool = typer.Option(False, "--verbose", "-v", help="Log debug messages")) -> None:
    """semmap: object-oriented semantic mapping of dynamic RGB-D scenes."""
    if verbose:
        logging.getLogger("semmap").setLevel(logging.DEBUG)

# Command modules register their commands on `cli` when imported.
COMMAND_MODULES = ("info", "run", "eval", "detect", "models", "bench")
for _name in COMMAND_MODULES:
    try:
        importlib.import_module(f"semmap_app.commands.{_name}")
    except ModuleNotFoundError as _exc:
        if not (_exc.name or "").startswith("semmap_app.commands"):
            raise


def main() -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        cli()
    except SemmapError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", markup=True, highlight=False)
        sys.exit(2)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
