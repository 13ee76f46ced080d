"""Which paths are robot logs: a log file or ROS2 folder, a bag manifest, and RealSense-SDK logs left to their reader."""
from __future__ import annotations

import logging
import sys
from pathlib import Path

from ...errors import RecordingError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger("semmap.sources.rosbag")

LOG_SUFFIXES = (".bag", ".db3", ".mcap")
MANIFEST_KEYS = {"bag": str, "color_topic": str, "depth_topic": str, "info_topic": str, "pose_frame": str,
                 "pose_topic": str, "sync_tolerance": (int, float), "first_frame": int}


def _log_path(uri: str) -> Path | None:
    if "://" in uri:
        return None
    p = Path(uri)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        return p
    if p.is_file() and p.suffix.lower() in LOG_SUFFIXES:
        return p
    return None


def _manifest_bag(uri: str, warn: bool = False) -> tuple[Path, dict] | None:
    """(log path, options) of a manifest whose ``bag`` key names a robot log, else None; ``warn``:
    log its unknown keys (when the reader opens it, not each time ``matches`` asks)."""
    if "://" in uri:
        return None
    p = Path(uri)
    if p.is_dir():
        p = p / "manifest.toml"
    if not (p.is_file() and (p.name == "manifest.toml" or p.name.endswith(".manifest.toml"))):
        return None
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # the manifest reader reports a broken manifest
    if "bag" not in doc:
        return None
    opts = {}
    for key, value in doc.items():
        if key not in MANIFEST_KEYS:
            if warn:
                log.warning("%s: unknown key %r ignored (a bag manifest takes %s)", p, key, ", ".join(MANIFEST_KEYS))
            continue
        want = MANIFEST_KEYS[key]
        if not isinstance(value, want) or isinstance(value, bool):
            raise RecordingError(p, f"key {key!r} must be a {'string' if want is str else 'number'}, got {value!r}")
        opts[key] = value
    bag = Path(opts.pop("bag"))
    return (bag if bag.is_absolute() else p.parent / bag), opts


_KIND_CACHE: dict[tuple[str, float], bool] = {}


def is_realsense_log(path: Path) -> bool:
    """True when librealsense wrote the log (its topics are ``/device_N/...``). Read with the
    low-level readers, which parse only the index. A log they cannot open is not claimed as
    RealSense here: this reader reports it."""
    key = (str(path), path.stat().st_mtime)
    if key not in _KIND_CACHE:
        try:
            if path.suffix.lower() == ".bag":
                from rosbags.rosbag1 import Reader
            else:
                from rosbags.rosbag2 import Reader
            with Reader(path) as r:
                topics = [c.topic for c in r.connections]
            _KIND_CACHE[key] = any(t.startswith("/device_") for t in topics)
        except Exception:  # noqa: BLE001 - any failure: not recognisably RealSense
            _KIND_CACHE[key] = False
    return _KIND_CACHE[key]


def matches(uri: str) -> bool:
    if _manifest_bag(uri) is not None:
        return True
    p = _log_path(uri)
    if p is None:
        return False
    try:
        import rosbags  # noqa: F401
    except ImportError:
        return p.suffix.lower() in (".mcap", "") or p.is_dir()  # .bag/.db3 may still be RealSense's
    return not (p.is_file() and p.suffix.lower() in (".bag", ".db3") and is_realsense_log(p))
