"""Which true objects feed each map object of a simulated run: for every update and creation, the
frame, the detection's track id, the two commonest true instances under the segment's points, and
the segment's centre and size (map frame).

    python tools/assoc_trace.py SEED FRAMES [ID,ID,...] [key=value ...]   # ids: print their updates
"""
from __future__ import annotations

import collections
import json
import sys

import numpy as np

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.geometry import invert_pose, transform_points
from semmap_core.mapping import update
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source


def _instances(frame, points: np.ndarray) -> list[tuple[int, int]]:
    """The two commonest true instance ids at the pixels the map-frame ``points`` project to."""
    p = transform_points(invert_pose(frame.world_from_camera), points)
    k = frame.intrinsics
    z = np.maximum(p[:, 2], 1e-6)
    u = np.clip((k.fx * p[:, 0] / z + k.cx).astype(int), 0, k.width - 1)
    v = np.clip((k.fy * p[:, 1] / z + k.cy).astype(int), 0, k.height - 1)
    return collections.Counter(frame.truth.instance[v, u].tolist()).most_common(2)


def main(seed: int, frames: int, watch: set[int] | None, changes: list[str]) -> None:
    cfg = PipelineConfig()
    for c in changes:
        key, _, raw = c.partition("=")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        cfg = cfg.with_value(key, value)
    cur: dict = {}
    log: dict[int, list] = collections.defaultdict(list)
    apply, create = update.apply, update.create

    def row(kind, d):
        return (cur["i"], kind, d.detection.track_id, _instances(cur["frame"], d.points),
                np.round(d.position, 2), np.round(d.size, 2))

    def traced_apply(store, cfg_, merger, o, d, t):
        log[o.id].append(row("upd", d))
        return apply(store, cfg_, merger, o, d, t)

    def traced_create(store, cfg_, d, t):
        o = create(store, cfg_, d, t)
        log[o.id].append(row("new", d))
        return o

    update.apply, update.create = traced_apply, traced_create
    src = open_source(f"sim://office?seed={seed}&frames={frames}")
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    try:
        for i, f in enumerate(src):
            cur["frame"], cur["i"] = f, i
            pipe.process(f)
    finally:
        pipe.close()
        src.close()
        update.apply, update.create = apply, create
    for oid in sorted(log):
        if watch and oid not in watch:
            continue
        rows = log[oid]
        top = collections.Counter(r[3][0][0] for r in rows if r[3])
        print(f"object {oid}: {len(rows)} updates, majority instances {top.most_common(5)}")
        if watch:
            for r in rows:
                print("   ", r)


if __name__ == "__main__":
    args = sys.argv[1:]
    seed, n = int(args.pop(0)), int(args.pop(0))
    ids = set(int(x) for x in args.pop(0).split(",")) if args and "=" not in args[0] else None
    main(seed, n, ids, args)
