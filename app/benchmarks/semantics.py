"""Memory of the semantic state (Nakajima & Saito, section IV-C): class distributions per map
object against a class distribution per voxel at the same voxel size, at the end of
``sim://warehouse`` (sim detectors).

The paper stores 80 float32 per element (YOLOv2's COCO classes): 119 segments = 38 KB against
2,748,249 surfels = 879,440 KB. Here the per-object state is what ``mapping.store.MapObject``
holds: ``class_probs`` (NUM_CLASSES float64) + Gamma (one float64), plus the merger's pair
counts (two ids and a count, 3 x 8 bytes of data per pair). The per-voxel alternative stores
one distribution of the same dtype per occupied voxel of the map; occupied voxels are counted as
the distinct ``segmentation.voxel_size`` voxels hit by any valid depth pixel within
``segmentation.max_range`` over the whole run (what a per-voxel semantic map would have to
allocate). Both figures count array data only, not Python object overhead.

``merge_step`` times the over-segmentation merger's ``step`` (label image + pair counts + eq. 8) inside
the map update on ``sim://office?parts=1`` (the frames, detections and segments of the mapping
benchmark's setup); issue 4's budget for tracking + segmentation + map is 5 ms per frame, of which
this step should take at most 1 ms (median).

``python -m semmap_app.benchmarks.semantics compare [FRAMES] [SEEDS]`` runs the issue-8 quality
comparison (not part of ``semmap bench``: minutes per seed): with 20 % class confusion in the
simulated detector on ``sim://office?parts=1``, the classes-equal rule without merging against
the semantic rule without and with the over-segmentation merge, every map fed the same frames.
"""
from __future__ import annotations

import time

import numpy as np

from semmap_app.benchmarks import Figure, median_p95

AREA = "semantics"


def _voxel_keys(frame, voxel: float, max_range: float) -> np.ndarray:
    """Packed int64 keys of the map-frame voxels the frame's valid depth falls in."""
    from semmap_core.geometry import backproject, transform_points

    if frame.world_from_camera is None:
        return np.empty(0, np.int64)
    pts, _ = backproject(frame.depth, frame.intrinsics, max_range=max_range)
    if not len(pts):
        return np.empty(0, np.int64)
    pw = transform_points(np.asarray(frame.world_from_camera, float), pts.astype(np.float64))
    k = np.floor(pw / voxel).astype(np.int64) + (1 << 20)  # +-52 km at 5 cm: plenty
    return np.unique((k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2])


def measure(uri: str) -> dict:
    """Run the pipeline over ``uri`` with the sim detectors and return the memory figures."""
    from semmap_core.classes import NUM_CLASSES
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    cfg = PipelineConfig()
    voxel, rng = cfg.segmentation.voxel_size, cfg.segmentation.max_range
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    src = open_source(uri)
    keys = np.empty(0, np.int64)
    batch: list[np.ndarray] = []
    frames = 0
    try:
        for frame in src:
            pipe.process(frame)
            batch.append(_voxel_keys(frame, voxel, rng))
            frames += 1
            if len(batch) >= 30:
                keys = np.unique(np.concatenate([keys, *batch]))
                batch = []
    finally:
        src.close()
        pipe.close()
    keys = np.unique(np.concatenate([keys, *batch])) if batch else keys
    objs = list(pipe.map.store.objects.values())  # every object the map holds (reported and tentative)
    per_obj = [(o.class_probs.nbytes if o.class_probs is not None else 0) + 8 for o in objs]
    pairs = len(pipe.map.merger.counts)
    item = np.dtype(np.float64).itemsize
    return {
        "frames": frames, "objects": len(objs), "reported": len(pipe.map.objects()), "voxels": int(len(keys)),
        "bytes_per_object": float(np.mean(per_obj)) if per_obj else float((NUM_CLASSES + 1) * item),
        "map_bytes": float(sum(per_obj) + pairs * 3 * 8), "merger_pairs": pairs,
        "voxel_bytes": float(len(keys) * NUM_CLASSES * item),
    }


def merge_step_ms(uri: str) -> tuple[list[float], int]:
    """Milliseconds of every ``OverSegmentationMerger.step`` call of one map over ``uri`` (sim
    detectors fused, SORT, segmentation, object map), and the median detections per frame."""
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.fusion import fuse
    from semmap_core.mapping import ObjectMap
    from semmap_core.segmentation import Segmenter
    from semmap_core.recording import open_source
    from semmap_core.tracking import Sort

    cfg = PipelineConfig()
    dets = build_detectors("sim,sim-motion", cfg)
    sort, seg, omap = Sort(cfg.tracking), Segmenter(cfg.segmentation), ObjectMap(cfg)
    step = omap.merger.step
    ms: list[float] = []
    ndet: list[int] = []

    def timed(*args):
        t0 = time.perf_counter()
        out = step(*args)
        ms.append((time.perf_counter() - t0) * 1e3)
        return out

    omap.merger.step = timed
    src = open_source(uri)
    try:
        for f in src:
            fused = fuse({d.name: d.detect(f) for d in dets}, cfg.fusion)
            ndet.append(len(fused))
            omap.update(seg.segment(f, sort.update(fused)), f, floor=seg.ground)
    finally:
        src.close()
        for d in dets:
            d.close()
    return ms, int(np.median(ndet)) if ndet else 0


def run(quick: bool) -> list[Figure]:
    step_uri = "sim://office?parts=1&seed=11&frames=" + ("60" if quick else "300")
    ms, ndet = merge_step_ms(step_uri)
    figs = median_p95(AREA, "over-segmentation merge step", ms,
                      f"{step_uri}, 640x480, median {ndet} detections/frame; target median <= 1 ms")
    uri = "sim://warehouse?seed=0" + ("&frames=60" if quick else "")
    m = measure(uri)
    note = f"{uri}, {m['frames']} frames, float64 distributions over {m['objects']} objects / {m['voxels']} voxels"
    return figs + [
        Figure(AREA, "semantic state per object", m["bytes_per_object"], "B", "class_probs + Gamma"),
        Figure(AREA, "semantic state, whole map", m["map_bytes"] / 1024, "KB",
               f"{m['objects']} objects ({m['reported']} reported) + {m['merger_pairs']} merger pair counts; {note}"),
        Figure(AREA, "per-voxel class distribution", m["voxel_bytes"] / 1024, "KB",
               f"{m['voxels']} occupied voxels at the segmentation voxel size; paper 879,440 KB vs 38 KB"),
        Figure(AREA, "object / voxel semantic memory", 100.0 * m["map_bytes"] / max(m["voxel_bytes"], 1.0), "%",
               "paper 0.004 %"),
    ]


COMPARE_KEYS = ("precision", "recall", "duplicates", "parts_merged", "parts_objects", "map_objects", "true_objects")
VARIANTS = (("equal", False), ("semantic", False), ("semantic", True))


def compare(frames: int = 300, seeds: tuple[int, ...] = (1, 2, 3), confusion: float = 0.2) -> list[dict]:
    """One row per (seed, class rule, merge): the evaluator's summary keys above + map ms/frame."""
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.detectors.simulated import with_old_models
    from semmap_core.evaluation import Evaluator
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    rows = []
    for seed in seeds:
        cfgs = []
        for rule, merge in VARIANTS:
            # The old simulated detectors on the original office: `confusion` is the old model's.
            c = with_old_models(PipelineConfig()).with_value("detectors.sim.confusion", confusion)
            c = c.with_value("detectors.sim.seed", seed)
            cfgs.append(c.with_value("association.class_rule", rule).with_value("semantics.merge_enabled", merge))
        pipes = [Pipeline(c, build_detectors("sim,sim-motion", c)) for c in cfgs]
        evs = [Evaluator() for _ in cfgs]
        map_ms = [0.0] * len(cfgs)
        src = open_source(f"sim://office?parts=1&seed={seed}&frames={frames}&layout=fixed")
        n = 0
        try:
            for frame in src:  # render once, map three times
                n += 1
                for k, (pipe, ev) in enumerate(zip(pipes, evs)):
                    result = pipe.process(frame)
                    ev.add(result)
                    map_ms[k] += result.timings_ms.get("map", 0.0)
        finally:
            src.close()
            for pipe in pipes:
                pipe.close()
        for (rule, merge), ev, ms in zip(VARIANTS, evs, map_ms):
            summ = ev.summary()
            rows.append({"seed": seed, "class_rule": rule, "merge": merge, **{k: summ.get(k) for k in COMPARE_KEYS},
                         "map_ms_per_frame": ms / max(n, 1)})
    return rows


if __name__ == "__main__":  # pragma: no cover - a measurement tool
    import json
    import sys

    if len(sys.argv) < 2 or sys.argv[1] != "compare":
        raise SystemExit("usage: python -m semmap_app.benchmarks.semantics compare [FRAMES] [SEEDS e.g. 1,2,3]")
    n_frames = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    seed_list = tuple(int(x) for x in sys.argv[3].split(",")) if len(sys.argv) > 3 else (1, 2, 3)
    for row in compare(n_frames, seed_list):
        print(json.dumps(row), flush=True)
