"""The contract every recording reader fulfils, and the registry that picks one for a path."""
from __future__ import annotations

import importlib
import logging
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ..errors import RecordingError
from ..frame import Frame, Intrinsics, SkipRecord

log = logging.getLogger("semmap.sources")


class Source(ABC):
    """A recording or camera yielding ``Frame``s in order.

    A bad frame inside an otherwise good recording is not raised: the reader calls ``skip()``,
    which counts and logs it, and goes on with the next frame. Errors that make the whole
    recording unreadable are raised as ``RecordingError`` when the source is opened.
    """

    uri: str
    intrinsics: Intrinsics
    frame_rate: float  # Hz, nominal
    has_poses: bool
    pose_source: str  # "file", "groundtruth", "pose stream", "odometry", "static", "simulator", "none"
    is_live: bool = False

    def __init__(self) -> None:
        self.skipped: list[SkipRecord] = []

    @abstractmethod
    def __len__(self) -> int:
        """Number of frames (for a live camera: 0, meaning unknown)."""

    @abstractmethod
    def __iter__(self) -> Iterator[Frame]:
        """Yield the readable frames in order, skipping (and recording) bad ones."""

    def skip(self, frame: int, path: str | Path, reason: str) -> None:
        rec = SkipRecord(frame, str(path), reason)
        self.skipped.append(rec)
        log.warning("skipped frame %d (%s): %s", frame, path, reason)

    def frame_span(self) -> tuple[int, int] | None:
        """First and last frame number (``Frame.index``, what ``--frames`` selects); None when
        unknown (a live camera). Readers whose files are numbered override it."""
        n = len(self)
        return (0, n - 1) if n else None

    def info(self) -> dict:
        """What ``semmap info`` shows; readers add their own keys (streams, depth scale, ...)."""
        n = len(self)
        span = self.frame_span()
        return {
            "uri": self.uri,
            "reader": type(self).__name__,
            "frames": n,
            "first_frame": span[0] if span else None,
            "last_frame": span[1] if span else None,
            "width": self.intrinsics.width,
            "height": self.intrinsics.height,
            "frame_rate": self.frame_rate,
            "duration_s": n / self.frame_rate if n and self.frame_rate else None,
            "intrinsics": self.intrinsics.as_dict(),
            "poses": self.has_poses,
            "pose_source": self.pose_source,
        }

    def close(self) -> None:
        """Release files or devices (playback pipelines, cameras)."""

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class _Entry:
    name: str
    matches: Callable[[str], bool]
    open: Callable[..., Source]
    help: str = ""
    priority: int = 0


_REGISTRY: list[_Entry] = []


def register(name: str, matches: Callable[[str], bool], opener: Callable[..., Source], help: str = "",
             priority: int = 0) -> None:
    """Add a reader. ``matches(uri)`` decides by scheme, extension or folder content."""
    _REGISTRY.append(_Entry(name, matches, opener, help, priority))
    _REGISTRY.sort(key=lambda e: -e.priority)


def readers() -> list[tuple[str, str]]:
    return [(e.name, e.help) for e in _REGISTRY]


# Modules that call register() at import. A module whose optional dependency is missing is
# still imported: it registers and raises a clear error only when a matching recording is opened.
_BUILTIN = ("sevenscenes", "tum", "realsense", "rosbag", "manifest", "simulated")
_loaded = False


def _load_builtin_readers() -> None:
    """Import the built-in readers once, lazily, so importing semmap_core pulls in neither
    pyrealsense2 nor the simulator."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for name in _BUILTIN:
        try:
            importlib.import_module(f"{__package__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith(__package__):
                continue  # reader not written yet
            raise
        except Exception:  # pragma: no cover - a broken reader must not hide the others
            log.exception("reader %s failed to load", name)


def open_reader(uri: str | Path, **options) -> Source:
    """The registered reader for a path or URI, with only the poses the recording holds.

    Callers open recordings with ``semmap_core.recording.open_source``, which adds odometry
    poses to a reader without them.
    """
    _load_builtin_readers()
    text = str(uri)
    if "://" not in text and not Path(text).exists():
        raise RecordingError(text, "no such file or folder")
    for entry in _REGISTRY:
        if entry.matches(text):
            return entry.open(text, **options)
    raise RecordingError(text, "not a recording semmap can read; readers: "
                         + ", ".join(f"{e.name} ({e.help})" for e in _REGISTRY))
