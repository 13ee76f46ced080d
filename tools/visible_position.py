"""Position error of a simulated run's matched map objects against two truths: the true object's
centre (what ``semmap eval`` reports) and the centre of its visible part over the run (how the real
truth files place objects, ``semmap_app.benchmarks.realism.sim_visible_parts``).

    python tools/visible_position.py SEED [FRAMES]
"""
from __future__ import annotations

import sys

import numpy as np

from semmap_app.benchmarks.realism import sim_visible_parts
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.evaluation import Evaluator
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source


def main(seed: int, frames: int = 900) -> None:
    uri = f"sim://office?seed={seed}&frames={frames}"
    cfg = PipelineConfig()
    src = open_source(uri)
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    ev = Evaluator()
    last = None
    for frame in src:
        last = pipe.process(frame)
        ev.add(last)
    pipe.close()
    src.close()
    s = ev.summary()
    parts = sim_visible_parts(uri, frames)
    truth = last.frame.truth
    row = {int(i): k for k, i in enumerate(truth.ids.tolist())}
    pos = {o.id: o.position for o in last.objects}
    full, vis = [], []
    for o in s["objects"]:
        if o["kind"] != "matched" or o["truth_id"] not in row or o["truth_id"] not in parts:
            continue
        c = truth.centers[row[o["truth_id"]]]
        full.append(float(np.linalg.norm(pos[o["id"]] - c)))
        vis.append(float(np.linalg.norm(pos[o["id"]] - (c + parts[o["truth_id"]][0]))))
    print(f"seed {seed}: {len(full)} matched; position error to the whole object's centre {np.mean(full):.3f} m, "
          f"to its visible part's centre {np.mean(vis):.3f} m")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 900)
