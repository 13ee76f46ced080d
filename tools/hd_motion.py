"""The motion detector on a recording at its own resolution and as HD frames (upscaled 2x and
centre-cropped, ``semmap_app.hd``): motion boxes (false alarms on a static scene) and time per frame.

    python tools/hd_motion.py ../shared/data/7scenes-redkitchen [--frames 400] [--rounds 3] [--boxes OUT.json]

Variants: the recording (e.g. 640x480); its 640x360 middle at its own resolution (the HD view
without the upscale); 1280x720 at ``detectors.motion.working_width`` (640); 1280x720 unscaled
(``working_width = 0``). ``--boxes`` writes every variant's boxes per frame (to compare two
versions of the detector: the same file twice means the same boxes).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from semmap_core.config import MotionConfig
from semmap_core.detectors.motion import MotionDetector
from semmap_core.recording import open_source

from semmap_app.hd import UpscaledSource


def frames_of(recording: str, n: int, size: tuple[int, int] | None, factor: int) -> list:
    src = open_source(recording, poses="recording")
    try:
        s = UpscaledSource(src, size, factor) if size else src
        return [f for f, _ in zip(s, range(n))]
    finally:
        src.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording")
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=3, help="timing rounds, variants alternating (best is shown)")
    ap.add_argument("--boxes", help="write each variant's boxes per frame to this JSON file")
    a = ap.parse_args()
    variants = (("recording", None, 1, 640), ("640x360 crop", (640, 360), 1, 640),
                ("1280x720", (1280, 720), 2, 640), ("1280x720 unscaled", (1280, 720), 2, 0))
    data = {label: frames_of(a.recording, a.frames, size, factor) for label, size, factor, _ in variants}
    result: dict[str, dict] = {}
    for _ in range(max(1, a.rounds)):
        for label, _size, _factor, width in variants:
            det = MotionDetector(MotionConfig(working_width=width))
            ms, boxes = [], {}
            for f in data[label]:
                t0 = time.perf_counter()
                got = det.detect(f)
                ms.append((time.perf_counter() - t0) * 1e3)
                boxes[f.index] = [[round(float(v), 2) for v in d.box] for d in got]
            med = float(np.median(ms))
            if label not in result or med < result[label]["median_ms"]:
                result[label] = {"median_ms": med, "boxes": boxes}
    for label, r in result.items():
        b = r["boxes"]
        print(f"{label:18s} frames with boxes {sum(1 for v in b.values() if v):4d}, boxes "
              f"{sum(len(v) for v in b.values()):4d}, median {r['median_ms']:.1f} ms/frame "
              f"(best of {a.rounds}, {len(b)} frames)")
    if a.boxes:
        with open(a.boxes, "w") as fh:
            json.dump({k: v["boxes"] for k, v in result.items()}, fh)


if __name__ == "__main__":
    main()
