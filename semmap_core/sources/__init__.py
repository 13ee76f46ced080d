"""Recording readers: the ``Source`` contract and the registry ``open_reader(uri)`` picks one from.

Each reader module registers itself on import (``base._load_builtin_readers``, lazily). Poses
from odometry for a reader without them are added a floor up, by ``semmap_core.recording``.
"""
from __future__ import annotations

from .base import Source, open_reader, readers, register

__all__ = ["Source", "open_reader", "readers", "register"]
