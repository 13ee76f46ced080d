"""One simulated run's map next to its truth: the summary figures, then every static map object
(matched / duplicate / wrong class / false positive, its true object, position error, box size
against the true size) and every missed true object with its nearest map object, and the static objects deleted while
their true object was still there (``Evaluator.lost_ids``).

    python tools/sim_digest.py SEED [FRAMES] [key=value ...]    # config changes as in tools/ab.py
"""
from __future__ import annotations

import json
import sys

import numpy as np

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.evaluation import Evaluator
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source


def _config(changes: list[str]) -> PipelineConfig:
    cfg = PipelineConfig()
    for c in changes:
        key, _, raw = c.partition("=")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        cfg = cfg.with_value(key, value)
    return cfg


def main(seed: int, frames: int, changes: list[str]) -> None:
    cfg = _config(changes)
    src = open_source(f"sim://office?seed={seed}&frames={frames}")
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    ev = Evaluator()
    last = None
    gone = {}
    for frame in src:
        last = pipe.process(frame)
        ev.add(last)
        for d in last.deleted:
            gone[d.object.id] = (d.frame, d.object)
    pipe.close()
    src.close()
    s = ev.summary()
    print(f"seed {seed}: precision {s['precision']:.3f} recall {s['recall']:.3f} position {s['position_error_m']:.3f} m"
          f" duplicates {s['duplicates']} static_lost {s.get('static_lost')} ghosts {s['ghosts']}")
    truth = last.frame.truth
    row = {int(i): k for k, i in enumerate(truth.ids.tolist())}
    objs = {o.id: o for o in last.objects}
    for item in sorted(s["objects"], key=lambda r: (r["kind"], r["id"])):
        o = objs[item["id"]]
        tid = item["truth_id"]
        true_size = "" if tid is None else f" true {np.round(truth.sizes[row[tid]], 2)}"
        err = "" if item["error_m"] is None else f" err {item['error_m']:.2f}"
        print(f"  #{o.id:<4d} {o.class_name:12s} {item['kind']:14s} upd {o.updates:4d} truth {tid} "
              f"{item['truth_class'] or ''}{err} size {np.round(o.size, 2)}{true_size}")
    P = np.array([o.position for o in last.objects if not o.dynamic]) if last.objects else np.zeros((0, 3))
    ids = [o.id for o in last.objects if not o.dynamic]
    for m in s["missed"]:
        r = row[m["truth_id"]]
        c = truth.centers[r]
        near = ""
        if len(P):
            d = np.linalg.norm(P - c, axis=1)
            k = int(np.argmin(d))
            near = f" nearest map #{ids[k]} {objs[ids[k]].class_name} {d[k]:.2f} m"
        print(f"  missed {m['truth_id']} {m['class']:12s} at {np.round(c, 2)} size {np.round(truth.sizes[r], 2)}{near}")
    for oid in ev.lost_ids:
        f, o = gone[oid]
        print(f"  lost #{oid} {o.class_name} at frame {f}: {o.updates} updates, last seen {o.last_seen:.1f} s, "
              f"persistence {o.persistence:.2f}, at {np.round(o.position, 2)} size {np.round(o.size, 2)}")


if __name__ == "__main__":
    rest = sys.argv[2:]
    n = int(rest.pop(0)) if rest and rest[0].isdigit() else 900
    main(int(sys.argv[1]), n, rest)
