"""Mapping core speed: tracking + segmentation + map update per frame on ``sim://office`` (sim
detectors) and on the shared 7-Scenes kitchen (YOLOX + motion boxes computed beforehand; skipped
with a note when the data or the model is absent), detector and fusion time excluded; and the map
update at 5,000 vs 100 objects on ``sim://stress``.

The size comparison replays the same frames and the same segments into two maps that differ only
in how many objects they already hold: the ~100 objects nearest the camera path (everything the
camera can see on these frames) or every object of the stress scene (5,000+). With the spatial
index the extra objects, all out of view, should not cost anything; the target is a ratio <= 2.
"""
from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import numpy as np

from semmap_app.benchmarks import Figure, median_p95

AREA = "mapping"
_SHARED = Path(os.environ.get("SEMMAP_SHARED", Path(__file__).resolve().parents[2].parent / "shared"))


def _frames(uri: str, n: int):
    from semmap_core.recording import open_source

    src = open_source(uri)
    out = []
    for f in src:
        out.append(f)
        if len(out) >= n:
            break
    src.close()
    return out


def _detect_all(frames, cfg):
    from semmap_core.detectors import build_detectors
    from semmap_core.fusion import fuse

    dets = build_detectors("sim,sim-motion", cfg)
    out = []
    for f in frames:
        out.append(fuse({d.name: d.detect(f) for d in dets}, cfg.fusion))
    for d in dets:
        d.close()
    return out


def _core_stages(quick: bool) -> list[Figure]:
    from semmap_core.config import PipelineConfig
    from semmap_core.mapping import ObjectMap
    from semmap_core.segmentation import Segmenter
    from semmap_core.tracking import Sort

    n = 60 if quick else 450
    cfg = PipelineConfig()
    frames = _frames(f"sim://office?seed=11&frames={n}", n)
    fused = _detect_all(frames, cfg)
    sort, seg, omap = Sort(cfg.tracking), Segmenter(cfg.segmentation), ObjectMap(cfg)
    nomerge_cfg = cfg.with_value("semantics.merge_enabled", False)
    omap2 = ObjectMap(nomerge_cfg)
    tr, sg, mp, mp2, tot, ndet = [], [], [], [], [], []
    for f, dets in zip(frames, fused):
        t0 = time.perf_counter()
        tracked = sort.update(dets)
        t1 = time.perf_counter()
        segs = seg.segment(f, tracked)
        t2 = time.perf_counter()
        omap.update(segs, f, floor=seg.ground)  # as Pipeline.process does
        t3 = time.perf_counter()
        omap2.update(segs, f, floor=seg.ground)  # the same map without the over-segmentation merge (semantics.py)
        t4 = time.perf_counter()
        tr.append((t1 - t0) * 1e3)
        sg.append((t2 - t1) * 1e3)
        mp.append((t3 - t2) * 1e3)
        mp2.append((t4 - t3) * 1e3)
        tot.append((t3 - t0) * 1e3)
        ndet.append(len(dets))
    note = (f"sim://office seed 11, {len(frames)} frames {frames[0].intrinsics.width}x{frames[0].intrinsics.height}, "
            f"median {np.median(ndet):.0f} (max {max(ndet)}) detections/frame")
    figs = median_p95(AREA, "tracking", tr, note) + median_p95(AREA, "segmentation", sg, note)
    figs += median_p95(AREA, "map update", mp, note)
    figs += median_p95(AREA, "map update without merge", mp2, note + "; semantics.merge_enabled = false")
    figs += median_p95(AREA, "tracking+segmentation+map", tot, note + "; target median <= 5 ms")
    figs += median_p95(AREA, "tracking+segmentation+map, paper's steps only", _paper_steps(frames, fused),
                       note + "; every step not in the paper switched off (PAPER_STEPS_ONLY)")
    return figs


# Every step this project added to the papers' (each field's help says "not in the paper"), with
# the value that switches it off and the value that switches it on: the rows of the step audit
# (``tools/ab.py --steps``, docs/steps.md) and, all off, the "paper's steps only" figure below.
# Our speed measures (the compiled kernels, the pixel stride of large boxes) stay on.
STEPS: dict[str, tuple[str, object, object]] = {name: (key, off, on) for name, key, off, on in (
    ("ground_removal", "segmentation.ground_removal", False, True),
    ("context_ring", "segmentation.context_margin", 0.0, 0.1),
    ("exclusive", "segmentation.exclusive", False, True),
    ("split_touching", "segmentation.split_touching", False, True),
    ("trim_above_top", "segmentation.trim_above_top", False, True),
    ("range_margin", "segmentation.range_margin", 0.0, 0.5),
    ("evidence_box", "association.box_rule", "mean", "evidence"),
    ("merge_duplicates", "association.merge_duplicates", False, True),
    ("visible_fraction", "association.min_visible_fraction", 0.0, 0.5),
    ("expected_area", "association.min_expected_area", 0.0, 0.004),
    ("track_class_check", "association.track_class_check", False, True),
    ("distance_weight", "association.distance_weight", 0.0, 0.5),
    ("explained_by_map", "association.explained_by_map", 0.0, 0.8),
    ("unsegmented_seen", "association.unsegmented_seen", False, True),
    ("behind_occluder", "association.behind_occluder", False, True),
    ("presence", "persistence.presence_fraction", 0.0, 0.5),
    ("empty_place", "persistence.p_miss_empty", 0.6, 0.3),
    ("confirm_4", "persistence.confirm_updates", 1, 4),
    ("tentative_drop", "persistence.tentative_misses", 1000, 2),
)}
# The main paper's steps alone (the second paper's over-segmentation merge off too).
PAPER_STEPS_ONLY = {**{key: off for key, off, _ in STEPS.values()}, "semantics.merge_enabled": False}


def _stage_times(cfg, frames, fused) -> list[float]:
    """ms per frame of tracking + segmentation + map under ``cfg`` on frames with their fused boxes."""
    from semmap_core.mapping import ObjectMap
    from semmap_core.segmentation import Segmenter
    from semmap_core.tracking import Sort

    sort, seg, omap = Sort(cfg.tracking), Segmenter(cfg.segmentation), ObjectMap(cfg)
    out = []
    for f, dets in zip(frames, fused):
        t0 = time.perf_counter()
        segs = seg.segment(f, sort.update(dets))
        omap.update(segs, f, floor=seg.ground)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def _paper_steps(frames, fused) -> list[float]:
    """``_stage_times`` with ``PAPER_STEPS_ONLY`` on the same frames."""
    from semmap_core.config import PipelineConfig

    cfg = PipelineConfig()
    for key, value in PAPER_STEPS_ONLY.items():
        cfg = cfg.with_value(key, value)
    return _stage_times(cfg, frames, fused)


def _map_size(quick: bool) -> list[Figure]:
    from semmap_core.config import PipelineConfig
    from semmap_core.mapping import ObjectMap
    from semmap_core.mapping.store import Det
    from semmap_core.mapping.update import create
    from semmap_core.segmentation import Segmenter
    from semmap_core.tracking import Sort

    n = 40 if quick else 150
    cfg = PipelineConfig()
    frames = _frames(f"sim://stress?seed=2&frames={n}", n)
    fused = _detect_all(frames, cfg)
    sort, seg = Sort(cfg.tracking), Segmenter(cfg.segmentation)
    segments, floors = [], []
    for f, d in zip(frames, fused):
        segments.append(seg.segment(f, sort.update(d)))
        floors.append(seg.ground)

    truth = frames[0].truth
    keep = ~truth.dynamic
    centers, sizes, classes = truth.centers[keep], truth.sizes[keep], truth.class_ids[keep]
    cams = np.array([f.world_from_camera[:3, 3] for f in frames])
    # distance of each object to the camera path: the 100 nearest are the ones these frames see
    d = np.min(np.linalg.norm(centers[:, None, :2] - cams[None, :, :2], axis=2), axis=1)
    near = np.argsort(d)[:100]

    def build(idx) -> ObjectMap:
        from semmap_core.frame import Detection

        m = ObjectMap(cfg)
        for k in idx:
            det = Detection(np.zeros(4), 0.9, int(classes[k]), "truth")
            o = create(m.store, cfg, Det(det, centers[k].astype(float), sizes[k].astype(float),
                                         np.empty((0, 3), np.float32)), 0.0)
            o.updates = cfg.persistence.confirm_updates  # reported like any confirmed object
            m.store.touch_view(o, cfg)
        return m

    maps = {100: build(near), len(centers): build(np.arange(len(centers)))}
    med = {}
    figs = []
    # Interleave the two so that machine load affects both alike.
    runs = {k: copy.deepcopy(m) for k, m in maps.items()}
    times = {k: [] for k in maps}
    for f, s, floor in zip(frames, segments, floors):
        for k, m in runs.items():
            t0 = time.perf_counter()
            m.update(s, f, floor=floor)
            times[k].append((time.perf_counter() - t0) * 1e3)
    for k, ms in times.items():
        med[k] = float(np.median(ms))
        figs += median_p95(AREA, f"map update, {k} objects", ms, f"sim://stress seed 2, {len(frames)} frames")
    big = max(med)
    figs.append(Figure(AREA, f"map update {big} / 100 objects", med[big] / med[100], "x",
                       "same frames and segments; target <= 2"))
    return figs


def _kitchen_inputs(n: int):
    """The kitchen's first ``n`` frames and their fused YOLOX + motion boxes, or a reason to skip."""
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.fusion import fuse
    from semmap_core.models import cache_dir

    kitchen = _SHARED / "data" / "7scenes-redkitchen"
    model = next((m for m in (_SHARED / "models" / "yolox-nano" / "yolox_nano.onnx", cache_dir() / "yolox_nano.onnx")
                  if m.is_file()), None)
    if not kitchen.is_dir() or model is None:
        return None, f"skipped: {kitchen if not kitchen.is_dir() else 'yolox_nano.onnx'} not found"
    cfg = PipelineConfig().with_value("detectors.yolox.model", str(model))
    frames = _frames(str(kitchen), n)
    dets = build_detectors("yolox,motion", cfg)
    fused = [fuse({d.name: d.detect(f) for d in dets}, cfg.fusion) for f in frames]
    for d in dets:
        d.close()
    return (cfg, frames, fused), ""


def _kitchen(quick: bool) -> list[Figure]:
    """tracking + segmentation + map per frame on the real kitchen with YOLOX + motion boxes."""
    inputs, why = _kitchen_inputs(60 if quick else 400)
    name = "tracking+segmentation+map, 7-Scenes kitchen"
    if inputs is None:
        return [Figure(AREA, f"{name} median", float("nan"), "ms", why)]
    cfg, frames, fused = inputs
    note = (f"7-Scenes redkitchen, {len(frames)} frames, YOLOX + motion boxes computed beforehand; "
            "target median <= 3 ms")
    return median_p95(AREA, name, _stage_times(cfg, frames, fused), note)


def run(quick: bool) -> list[Figure]:
    return _core_stages(quick) + _kitchen(quick) + _map_size(quick)
