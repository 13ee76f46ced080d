"""Microsoft 7-Scenes layout: ``frame-%06d.color.jpg``, ``.depth.png`` (uint16 mm, 0 = invalid),
``.pose.txt`` (4x4 camera-to-world, metres) and ``camera-intrinsics.txt`` (3x3 K).

The folder may be the sequence folder holding ``frames/`` or the frames folder itself; the
intrinsics file is looked for beside the frames and one level up. 7-Scenes has no timestamps:
the Kinect ran at 30 Hz, so frame i is at i / 30 s.
"""
from __future__ import annotations

import logging
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from ..frame import Frame, Intrinsics
from ._io import (IndexedSource, check_sizes, depth_to_metres, read_color_file, read_depth_file,
                  read_pose_matrix)
from .base import Source, register

log = logging.getLogger("semmap.sources")

_COLOR = re.compile(r"^frame-(\d+)\.color\.(jpg|png)$")
# The published 7-Scenes intrinsics, used when camera-intrinsics.txt is absent.
DEFAULT_K = (585.0, 585.0, 320.0, 240.0)
DEPTH_UNITS_PER_M = 1000.0
# Kinect v1 reports 65535 for "no reading" in some 7-Scenes sequences; treat it as invalid.
_NO_READING = 65535


def _frames_dir(root: Path) -> Path | None:
    for d in (root / "frames", root):
        if d.is_dir() and any(_COLOR.match(p.name) for p in d.iterdir()):
            return d
    return None


def matches(uri: str) -> bool:
    p = Path(uri)
    return "://" not in uri and p.is_dir() and _frames_dir(p) is not None


def _read_intrinsics_file(path: Path) -> tuple[float, float, float, float]:
    try:
        with warnings.catch_warnings():  # an empty file: our error says it, not numpy's warning too
            warnings.simplefilter("ignore")
            K = np.loadtxt(path, dtype=float)
    except Exception as exc:
        raise RecordingError(path, f"intrinsics do not parse: {exc}") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RecordingError(path, "intrinsics must be a 3x3 camera matrix with positive focal lengths")
    return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])


class SevenScenesSource(IndexedSource, Source):
    frame_rate = 30.0

    def __init__(self, uri: str, frames: int | None = None, **_: object):
        super().__init__()
        self.uri = uri
        root = Path(uri)
        d = _frames_dir(root)
        if d is None:
            raise RecordingError(uri, "no frame-NNNNNN.color.jpg files found")
        self.folder = d
        numbered = sorted((int(m.group(1)), p) for p in d.iterdir() if (m := _COLOR.match(p.name)))
        if frames is not None:
            numbered = numbered[:frames]
        self._numbers = [n for n, _ in numbered]
        self._colors = [p for _, p in numbered]
        k_file = next((c for c in (d / "camera-intrinsics.txt", d.parent / "camera-intrinsics.txt") if c.is_file()),
                      None)
        self.intrinsics_file = str(k_file) if k_file else None
        self._K = _read_intrinsics_file(k_file) if k_file else DEFAULT_K
        if k_file is None:  # a wrong guess bends every box and map position: say so
            log.warning("%s: no camera-intrinsics.txt beside the frames or one level up: assumed the published "
                        "7-Scenes intrinsics fx=%g fy=%g cx=%g cy=%g", d, *DEFAULT_K)
        # Poses are present when the first frame has a pose file; a later frame missing one is skipped.
        self.has_poses = self._pose_path(0).is_file()
        self.pose_source = "file" if self.has_poses else "none"
        self._open_first()

    def __len__(self) -> int:
        return len(self._colors)

    def _base(self, i: int) -> str:
        return str(self._colors[i]).rsplit(".color.", 1)[0]

    def _pose_path(self, i: int) -> Path:
        return Path(self._base(i) + ".pose.txt")

    def read(self, i: int) -> Frame:
        n = self._numbers[i]
        rgb, jpeg = read_color_file(self._colors[i], n)
        h, w = rgb.shape[:2]
        self._check_size(w, h, self._colors[i], n)  # first, so a wrong-size colour file is the one named
        depth_path = Path(self._base(i) + ".depth.png")
        raw, png = read_depth_file(depth_path, n)
        check_sizes(rgb, raw, depth_path, n)
        depth = depth_to_metres(raw, DEPTH_UNITS_PER_M)
        no_reading = raw == _NO_READING
        if no_reading.any():
            depth[no_reading] = 0.0
            png = None  # the file says 65535 where the frame says 0
        pose = read_pose_matrix(self._pose_path(i), n) if self.has_poses else None
        return Frame(index=n, timestamp=n / self.frame_rate, rgb=rgb, depth=depth,
                     intrinsics=Intrinsics(w, h, *self._K), world_from_camera=pose,
                     rgb_jpeg=jpeg, depth_png=png, depth_png_units=DEPTH_UNITS_PER_M)

    def info(self) -> dict:
        out = super().info()
        assumed = "none: assumed the published 7-Scenes intrinsics " + "/".join(f"{v:g}" for v in DEFAULT_K)
        out.update(format="7-Scenes", folder=str(self.folder), intrinsics_file=self.intrinsics_file or assumed,
                   depth_units_per_metre=DEPTH_UNITS_PER_M,
                   streams=["color (JPEG)", "depth (16-bit PNG, mm)"] + (["pose (4x4 text)"] if self.has_poses else []),
                   timestamps="none in the files: 30 Hz assumed")
        out.update(self._sampled_depth_info())
        return out


register("7scenes", matches, SevenScenesSource, "folder of frame-NNNNNN.color.jpg/.depth.png/.pose.txt")
