"""Map layers: cost per frame of the TSDF obstacle layer, the semantic grid update and the
geometric warehouse detector (640x480 frames of ``sim://warehouse``), and their quality.

``run(quick)`` gives the speed figures for ``semmap bench``. The quality measurement (grid
cell-label accuracy before/after the entropy inference, detection rate, class accuracy per
class) runs from the command line:

    python -m semmap_app.benchmarks.layers --seeds 1 2 3 --frames 600
"""
from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import numpy as np

from semmap_core import classes
from semmap_core.config import PipelineConfig
from semmap_core.geometry import iou_xyxy

from . import Figure, median_p95

AREA = "layers"


def _frames(seed: int, frames: int):
    from semmap_core.sources import open_source

    return open_source(f"sim://warehouse?seed={seed}&frames={frames}")


def _layers_config(cfg: PipelineConfig, obstacles: bool, grid: bool) -> PipelineConfig:
    return cfg.with_value("layers.obstacles.enabled", obstacles).with_value("layers.grid.enabled", grid) \
        .with_value("layers.grid.log_every", 0).with_value("layers.obstacles.log_every", 0)


def run(quick: bool) -> list[Figure]:
    """Per-frame cost on the same frames, side by side: warehouse detector, grid update,
    their sum (bar: <= 10 ms), TSDF integration, and the grid inference (at the log rate)."""
    from semmap_core.detectors import build_detector
    from semmap_core.layers import MapLayers
    from semmap_core.pipeline import Pipeline

    n = 30 if quick else 200
    cfg = _layers_config(PipelineConfig(), obstacles=True, grid=True)
    pipe = Pipeline(cfg.with_value("layers.obstacles.enabled", False).with_value("layers.grid.enabled", False),
                    detectors=[build_detector("sim", cfg)])
    det = build_detector("warehouse", cfg)
    layers = MapLayers(cfg.with_value("layers.obstacles.enabled", False))
    tsdf = MapLayers(cfg.with_value("layers.grid.enabled", False))
    t_det, t_grid, t_sum, t_tsdf = [], [], [], []
    for frame in _frames(1, n):
        t0 = time.perf_counter()
        geo = det.detect(frame)
        t1 = time.perf_counter()
        res = pipe.process(frame)
        res.detections["warehouse"] = geo
        t2 = time.perf_counter()
        layers.update(res)
        t3 = time.perf_counter()
        tsdf.update(res)
        t4 = time.perf_counter()
        t_det.append((t1 - t0) * 1e3)
        t_grid.append((t3 - t2) * 1e3)
        t_sum.append((t1 - t0 + t3 - t2) * 1e3)
        t_tsdf.append((t4 - t3) * 1e3)
    t_inf = []
    for _ in range(5 if quick else 20):
        t0 = time.perf_counter()
        layers.grid.infer()
        t_inf.append((time.perf_counter() - t0) * 1e3)
    note = f"sim://warehouse seed 1, {n} frames 640x480"
    out = median_p95(AREA, "warehouse detector", t_det, note)
    out += median_p95(AREA, "semantic grid update", t_grid, note)
    out += median_p95(AREA, "grid update + warehouse detector", t_sum, note + "; bar <= 10 ms")
    out += median_p95(AREA, "TSDF integration", t_tsdf,
                      note + f"; voxel {cfg.layers.obstacles.voxel_size} m, stride {cfg.layers.obstacles.stride}")
    out += median_p95(AREA, "grid inference", t_inf, f"{len(layers.grid)} cells")
    return out


# ---- quality ---------------------------------------------------------------------------------
def _match(dets, truth_boxes: dict[int, np.ndarray], ids: list[int], min_iou: float) -> dict[int, int]:
    """Greedy one-to-one matching of proposals to true objects by 2D box IoU."""
    if not dets or not ids:
        return {}
    iou = iou_xyxy(np.array([truth_boxes[i] for i in ids]), np.array([d.box for d in dets]))
    out: dict[int, int] = {}
    for flat in np.argsort(-iou, axis=None):
        r, c = np.unravel_index(flat, iou.shape)
        if iou[r, c] < min_iou:
            break
        if ids[r] in out or c in out.values():
            continue
        out[ids[r]] = int(c)
    return out


def quality(seed: int, frames: int, min_pixels: int = 2000, min_iou: float = 0.5, every: int = 2,
            cfg: PipelineConfig | None = None) -> dict:
    """One run of ``sim://warehouse``: the pipeline on the simulated CNN (``sim``) detector
    builds the object map; the warehouse detector runs beside it; the semantic grid gets the
    mapped objects' points and the range-scan cones (classes lent by the ``sim`` boxes where
    they cover a proposal's ROI, else geometric).

    Detection rate: true objects in view (alive, >= ``min_pixels`` visible pixels, centre
    within rho_max of the camera), every ``every``-th frame, matched one-to-one by a proposal
    of any class (``unknown`` included: the paper counts detections "irrespective of the class
    labeling") with box IoU >= ``min_iou``. Class accuracy: of the matched proposals, per true
    class, with the geometric class and with the appearance-fused class.
    """
    from semmap_core.detectors import build_detector
    from semmap_core.detectors.warehouse import fuse_appearance
    from semmap_core.layers import MapLayers, label_accuracy
    from semmap_core.pipeline import Pipeline

    cfg = cfg or PipelineConfig()
    cfg = _layers_config(cfg, obstacles=False, grid=True)
    geo_cfg = cfg.with_value("detectors.warehouse.emit_unknown", True)
    pipe = Pipeline(cfg.with_value("layers.grid.enabled", False), detectors=[build_detector("sim", cfg)])
    det = build_detector("warehouse", geo_cfg)
    layers = MapLayers(cfg)
    rho_max = cfg.detectors.warehouse.max_range
    in_view = hits = 0
    per_class = defaultdict(lambda: [0, 0, 0, 0])  # in view, detected, geometric class right, fused right
    last = None
    for frame in _frames(seed, frames):
        geo = det.detect(frame)
        res = pipe.process(frame)
        res.detections["warehouse"] = [d for d in geo if d.class_id != classes.UNKNOWN]
        layers.update(res)
        last = frame
        if frame.index % every:
            continue
        tr = frame.truth
        boxes = tr.boxes
        ids = [int(tr.ids[r]) for r in range(len(tr.ids))
               if tr.alive[r] and tr.pixels[r] >= min_pixels and tr.distances[r] <= rho_max]
        m = _match(geo, boxes, ids, min_iou)
        fused = fuse_appearance(geo, res.detections.get("sim", []), cfg.detectors.warehouse.appearance_iou)
        for oid in ids:
            cname = classes.class_name(int(tr.class_ids[tr.row(oid)]))
            pc = per_class[cname]
            pc[0] += 1
            in_view += 1
            if oid in m:
                hits += 1
                pc[1] += 1
                pc[2] += int(classes.class_name(geo[m[oid]].class_id) == cname)
                pc[3] += int(classes.class_name(fused[m[oid]].class_id) == cname)
    truth = last.truth.grid_labels(cfg.layers.grid.resolution)
    before = label_accuracy(layers.grid.labels(use_inference=False), truth)
    after = label_accuracy(layers.grid.labels(use_inference=True), truth)
    return {
        "seed": seed, "frames": frames,
        "grid_accuracy_before": before["accuracy"], "grid_accuracy_after": after["accuracy"],
        "grid_cells": after["cells"], "grid_outside_truth": after["outside_truth"],
        "detection_rate": hits / in_view if in_view else float("nan"), "objects_in_view": in_view,
        "per_class": {k: {"in_view": v[0], "detected": v[1],
                          "class_acc_geometric": v[2] / v[1] if v[1] else float("nan"),
                          "class_acc_fused": v[3] / v[1] if v[1] else float("nan")} for k, v in sorted(per_class.items())},
        "detector_stats": det.stats,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--speed", action="store_true", help="print the speed figures instead")
    a = ap.parse_args(argv)
    if a.speed:
        for f in run(quick=False):
            print(f"{f.name:40s} {f.value:8.2f} {f.unit}  {f.note}")
        return
    for s in a.seeds:
        print(json.dumps(quality(s, a.frames), indent=1))


if __name__ == "__main__":
    main()
