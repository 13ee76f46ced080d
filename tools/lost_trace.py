"""Why one static object of a simulated run goes: per frame until it is deleted, whether it was
associated and expected, what the depth said of its place (``gates.depth_evidence``: "empty",
"present" or None), its updates, its missed views and its persistence.

    python tools/lost_trace.py SEED FRAMES OBJECT_ID [LAST_N]    # ids as tools/sim_digest.py prints them
"""
from __future__ import annotations

import sys

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.mapping import gates
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source


def main(seed: int, frames: int, watch: int, last: int = 80) -> None:
    said: dict = {}
    evidence = gates.depth_evidence

    def traced(o, cfg, fv, floor):
        r = evidence(o, cfg, fv, floor)
        if o.id == watch:
            said["place"] = r
        return r

    gates.depth_evidence = traced
    cfg = PipelineConfig()
    src = open_source(f"sim://office?seed={seed}&frames={frames}")
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    rows = []
    try:
        for i, f in enumerate(src):
            said.clear()
            r = pipe.process(f)
            if any(d.object.id == watch for d in r.deleted):
                rows.append(f"{i} deleted")
                break
            o = pipe.map.store.objects.get(watch)
            if o is not None:
                rows.append(f"{i} associated {o.associated} expected {o.expected} place {said.get('place')} "
                            f"updates {o.updates} missed views {o.missed_views} persistence {o.persistence:.3f}")
    finally:
        gates.depth_evidence = evidence
        pipe.close()
        src.close()
    print("\n".join(rows[-last:]))


if __name__ == "__main__":
    a = sys.argv[1:]
    main(int(a[0]), int(a[1]), int(a[2]), *(int(x) for x in a[3:4]))
