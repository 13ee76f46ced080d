"""For a simulated run: the true objects the final map misses, with how often the simulated
detector reported each one while it was visible (is a miss the mapper's, or the detector's?).

    python tools/missed_detections.py SEED [FRAMES]
"""
from __future__ import annotations

import sys
from collections import Counter

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.evaluation import Evaluator
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source


def main(seed: int, frames: int = 900) -> None:
    cfg = PipelineConfig()
    src = open_source(f"sim://office?seed={seed}&frames={frames}")
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    ev = Evaluator()
    visible, hit = Counter(), Counter()
    for frame in src:
        r = pipe.process(frame)
        ev.add(r)
        tr = frame.truth
        inst = tr.instance
        for oid in tr.ids[(tr.pixels > 0) & ~tr.dynamic].tolist():
            visible[oid] += 1
        for d in r.detections.get("sim", []):
            x0, y0, x1, y1 = (int(v) for v in d.box)
            ids, counts = __import__("numpy").unique(inst[y0:y1, x0:x1], return_counts=True)
            if len(ids) and ids[counts.argmax()] > 0:
                hit[int(ids[counts.argmax()])] += 1
    pipe.close()
    s = ev.summary()
    print(f"seed {seed}: precision {s['precision']:.3f} recall {s['recall']:.3f}")
    for m in s["missed"]:
        tid = m["truth_id"]
        print(f"  missed {m['class']:14s} #{tid:<4d} visible {visible[tid]:4d} frames, detected {hit[tid]:4d}")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 900)
