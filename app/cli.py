"""The ``semmap`` command. Each command lives in its own module under ``semmap_app.commands``;
this file only assembles them and turns semmap's errors into messages without tracebacks."""
from __future__ import annotations

import signal
import sys

# Before the imports below (~0.5 s): a Ctrl-C while they load is noted, not raised inside an
# import, so that `semmap run` can still end with its summary line (only for the console script:
# a program importing this module keeps its own handler).
_pending_interrupt = False


def _note_interrupt(signum, frame) -> None:
    global _pending_interrupt
    _pending_interrupt = True


def take_pending_interrupt() -> bool:
    """True once if a Ctrl-C came while the command was starting (read by ``semmap run``)."""
    global _pending_interrupt
    pending, _pending_interrupt = _pending_interrupt, False
    return pending


if sys.argv and sys.argv[0].rsplit("/", 1)[-1] == "semmap":
    signal.signal(signal.SIGINT, _note_interrupt)

import importlib  # noqa: E402
import logging  # noqa: E402

import typer  # noqa: E402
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
COMMAND_MODULES = ("info", "run", "eval", "detect", "models", "bench", "batch")
for _name in COMMAND_MODULES:
    try:
        importlib.import_module(f"semmap_app.commands.{_name}")
    except ModuleNotFoundError as _exc:
        if not (_exc.name or "").startswith("semmap_app.commands"):
            raise


def main() -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if signal.getsignal(signal.SIGINT) is _note_interrupt and not {"run", "demo"} & set(sys.argv[1:3]):
        # only `run` / `demo` take over the noted Ctrl-C (execute installs its own handler)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if take_pending_interrupt():
            err_console.print("interrupted")
            sys.exit(130)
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
