"""Recording readers. ``open_source(uri)`` picks one from the registry.

Each reader module registers itself on import; ``_load_builtin_readers`` imports them lazily so
that importing semmap_core does not pull in pyrealsense2 or the simulator.
"""
from __future__ import annotations

import importlib
import logging

from .base import Source, open_source, readers, register

__all__ = ["Source", "open_source", "readers", "register"]

# Modules that call register() at import. A module whose optional dependency is missing is
# still imported: it registers and raises a clear error only when a matching recording is opened.
_BUILTIN = ("sevenscenes", "tum", "realsense", "rosbag", "manifest", "simulated")
_loaded = False


def _load_builtin_readers() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for name in _BUILTIN:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith(__name__):
                continue  # reader not written yet
            raise
        except Exception:  # pragma: no cover - a broken reader must not hide the others
            logging.getLogger("semmap.sources").exception("reader %s failed to load", name)
