"""The ``--load-map`` companions shared by ``semmap run`` and ``semmap eval`` (a module of its own:
``run`` imports the CLI, which imports ``eval``, so ``eval`` cannot import them from ``run``)."""
from __future__ import annotations

from typing import Optional

import typer


def map_age_option() -> Optional[float]:
    """``--map-age`` of ``semmap run`` and ``eval`` (with ``--load-map``)."""
    return typer.Option(None, "--map-age", min=0.0, metavar="SECONDS",
                        help="Time from the loaded map's last frame to this recording's first "
                             "(default: the clocks' difference if this recording starts later, else 0)")


def map_from_world_option() -> Optional[str]:
    """``--map-from-world`` of ``semmap run`` and ``eval`` (with ``--load-map``)."""
    return typer.Option(None, "--map-from-world", metavar="FILE|16 NUMBERS",
                        help="4x4 taking the loaded map's world frame into this recording's "
                             "(row-major; default: one world frame)")
