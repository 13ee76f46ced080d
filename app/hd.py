"""HD frames made from a recording's own: each frame upscaled 2x and centre-cropped to a size
(1280x720 from 640x480), for the HD benchmarks and tests (`semmap bench app`, tests/test_hd*.py).

Colour is resized with ``cv2.INTER_LINEAR``, depth with ``cv2.INTER_NEAREST`` (no depth mixed
across an edge). OpenCV's 2x resize puts source pixel ``u`` at ``2u + 0.5`` (between the two
target pixels it becomes), so the pinhole becomes ``fx' = 2 fx``, ``cx' = 2 cx + 0.5 - crop_x``
(the same for y): back-projecting an HD pixel gives the ray of the source pixel it came from.
The frame's file bytes (``rgb_jpeg`` / ``depth_png``) are dropped, as they no longer hold its
images: a logger encodes the HD arrays, as it must for a camera.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from semmap_core.frame import Frame, Intrinsics
from semmap_core.sources.base import Source

HD_SIZE = (1280, 720)


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> (1280, 720); ValueError naming the text otherwise."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"size {text!r}: width and height must be positive")
    return w, h


def upscaled_intrinsics(k: Intrinsics, size: tuple[int, int], factor: int = 2) -> tuple[Intrinsics, int, int]:
    """(intrinsics of the cropped upscaled image, crop x0, crop y0)."""
    w, h = size
    big_w, big_h = k.width * factor, k.height * factor
    if w > big_w or h > big_h:
        raise ValueError(f"{w}x{h} is larger than the {factor}x upscaled {big_w}x{big_h} image")
    x0, y0 = (big_w - w) // 2, (big_h - h) // 2
    shift = (factor - 1) / 2.0  # source pixel u lands at factor * u + shift
    return (Intrinsics(w, h, k.fx * factor, k.fy * factor, k.cx * factor + shift - x0, k.cy * factor + shift - y0),
            x0, y0)


def upscale_frame(frame: Frame, size: tuple[int, int] = HD_SIZE, factor: int = 2) -> Frame:
    """One frame upscaled ``factor`` x and centre-cropped to ``size`` (module docstring)."""
    intr, x0, y0 = upscaled_intrinsics(frame.intrinsics, size, factor)
    w, h = size
    big = (frame.intrinsics.width * factor, frame.intrinsics.height * factor)
    rgb = cv2.resize(frame.rgb, big, interpolation=cv2.INTER_LINEAR)[y0:y0 + h, x0:x0 + w]
    depth = cv2.resize(frame.depth, big, interpolation=cv2.INTER_NEAREST)[y0:y0 + h, x0:x0 + w]
    return replace(frame, rgb=np.ascontiguousarray(rgb), depth=np.ascontiguousarray(depth), intrinsics=intr,
                   rgb_jpeg=None, depth_png=None)


class UpscaledSource(Source):
    """A reader whose frames come out upscaled (``upscale_frame``); everything else is the inner's."""

    def __init__(self, inner: Source, size: tuple[int, int] = HD_SIZE, factor: int = 2):
        super().__init__()
        self.inner, self.size, self.factor = inner, tuple(size), int(factor)
        self.intrinsics = upscaled_intrinsics(inner.intrinsics, self.size, self.factor)[0]
        self.uri = inner.uri
        self.frame_rate = inner.frame_rate
        self.has_poses = inner.has_poses
        self.pose_source = inner.pose_source
        self.is_live = getattr(inner, "is_live", False)
        self.skipped = inner.skipped  # the same list: the inner reader's skips are this source's

    def __len__(self) -> int:
        return len(self.inner)

    def __iter__(self) -> Iterator[Frame]:
        for f in self.inner:
            yield upscale_frame(f, self.size, self.factor)

    def frame_span(self):
        return self.inner.frame_span()

    def info(self) -> dict:
        out = self.inner.info()
        out.update(width=self.size[0], height=self.size[1], intrinsics=self.intrinsics.as_dict(),
                   upscaled=f"{self.factor}x, centre-cropped to {self.size[0]}x{self.size[1]}")
        return out

    def close(self) -> None:
        self.inner.close()


def write_hd_copy(recording: str | Path, out: str | Path, frames: range, size: tuple[int, int] = HD_SIZE,
                  factor: int = 2) -> Path:
    """Write frames ``frames`` of ``recording`` upscaled as a 7-Scenes folder (``out/frames/``:
    colour JPEG quality 95, depth uint16 mm PNG, pose; ``out/camera-intrinsics.txt``), numbered
    as in the recording, for the commands that take a path (``semmap eval --truth``); ``factor`` 1
    crops only (the same view at the recording's resolution). Returns ``out``."""
    from semmap_core.recording import open_source

    out = Path(out)
    folder = out / "frames"
    folder.mkdir(parents=True, exist_ok=True)
    with open_source(str(recording), poses="recording") as src:
        hd = UpscaledSource(src, size, factor)
        k = hd.intrinsics
        np.savetxt(out / "camera-intrinsics.txt", np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]]))
        for f in hd:
            if f.index < frames.start:
                continue
            if f.index >= frames.stop:
                break
            base = folder / f"frame-{f.index:06d}"
            cv2.imwrite(f"{base}.color.jpg", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
            cv2.imwrite(f"{base}.depth.png", np.round(f.depth * 1000.0).astype(np.uint16))
            if f.world_from_camera is not None:
                np.savetxt(f"{base}.pose.txt", f.world_from_camera)
    return out
