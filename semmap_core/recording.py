"""Opening a recording: its reader (``sources``), plus odometry poses when it has none.

The one way to open a recording for mapping, evaluation or inspection; it sits above the
readers and the odometry so that the readers' floor knows nothing of odometry.
"""
from __future__ import annotations

from pathlib import Path

from .sources.base import Source, open_reader

POSES = ("auto", "recording", "odometry")


def open_source(uri: str | Path, poses: str = "auto", odometry=None, **options) -> Source:
    """Open a recording by path or URI (``sim://office?seed=3``, ``realsense://``, a folder, a file).

    ``poses``: "auto" (default) = the recording's poses, or RGB-D odometry when it has none
    (``odometry`` is an ``OdometryConfig``); "recording" = only what the recording holds (maybe
    none); "odometry" = odometry even when the recording has poses (to compare against them).
    ``options`` go to the reader (e.g. a robot log's topics).
    """
    if poses not in POSES:
        raise ValueError(f"poses must be 'auto', 'recording' or 'odometry', got {poses!r}")
    src = open_reader(uri, **options)
    if poses == "odometry" or (poses == "auto" and not src.has_poses):
        from .odometry import OdometrySource  # lazily: odometry pulls in cv2 and, on first use, Open3D

        src = OdometrySource(src, odometry)
    return src
