"""Errors semmap raises for bad input. The CLI prints them without a traceback."""
from __future__ import annotations

from pathlib import Path


class SemmapError(Exception):
    """Base class: a problem with the user's input or setup, reported as a message."""


class RecordingError(SemmapError):
    """A recording (or one of its files or frames) cannot be read."""

    def __init__(self, path: str | Path, message: str, frame: int | None = None):
        self.path = str(path)
        self.frame = frame
        where = self.path if frame is None else f"{self.path} (frame {frame})"
        super().__init__(f"{where}: {message}")


class ConfigError(SemmapError):
    """A config file or value is invalid."""


class ModelError(SemmapError):
    """A model file is missing or not the model the detector expects."""
