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
from collections import Counter, defaultdict

import numpy as np

from semmap_core import classes
from semmap_core.config import PipelineConfig

from . import Figure, median_p95

AREA = "layers"


def _frames(seed: int, frames: int):
    from semmap_core.recording import open_source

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

    n = 8 if quick else 200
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
def _front_objects(frame, rho_max: float, min_height: float, stride: int = 4) -> np.ndarray:
    """True object id of the front-most non-floor point of every image column within rho_max
    (0 = background such as walls, -1 = nothing): what a range scan can see, from the truth."""
    tr, T, intr = frame.truth, frame.world_from_camera, frame.intrinsics
    z = frame.depth[::stride].astype(np.float64)
    v, u = np.mgrid[0:intr.height:stride, 0:intr.width]
    cam = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=-1)
    world = cam @ T[:3, :3].T + T[:3, 3]
    rng = np.hypot(world[..., 0] - T[0, 3], world[..., 1] - T[1, 3])
    ok = (z > 0) & (world[..., 2] > min_height) & (rng <= rho_max)
    rng = np.where(ok, rng, np.inf)
    row = np.argmin(rng, axis=0)
    cols = np.arange(intr.width)
    ids = tr.instance[::stride][row, cols].astype(np.int64)
    return np.where(np.isfinite(rng[row, cols]), ids, -1)


def _match_columns(dets, spans: dict[int, tuple[int, int]], min_iou: float) -> dict[int, int]:
    """Greedy one-to-one matching of proposals to objects by the 1-D IoU of image columns."""
    if not dets or not spans:
        return {}
    ids = list(spans)
    a = np.array([spans[i] for i in ids], float)
    b = np.array([[d.box[0], d.box[2]] for d in dets], float)
    inter = np.clip(np.minimum(a[:, None, 1], b[None, :, 1]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    union = (a[:, 1] - a[:, 0])[:, None] + (b[:, 1] - b[:, 0])[None, :] - inter
    iou = inter / np.maximum(union, 1e-9)
    out: dict[int, int] = {}
    used: set[int] = set()
    for flat in np.argsort(-iou, axis=None):
        r, c = np.unravel_index(flat, iou.shape)
        if iou[r, c] < min_iou:
            break
        if ids[r] in out or c in used:
            continue
        out[ids[r]] = int(c)
        used.add(int(c))
    return out


def quality(seed: int, frames: int, min_columns: int = 20, min_iou: float = 0.5, every: int = 2,
            cfg: PipelineConfig | None = None) -> dict:
    """One run of ``sim://warehouse``: the pipeline on the simulated CNN (``sim``) detector
    builds the object map; the warehouse detector runs beside it; the semantic grid gets the
    mapped objects' points and the range-scan cones whose class a ``sim`` box lent or confirmed.

    Detection rate (the paper's "segmentation" experiment, "irrespective of the actual class
    labeling", so ``unknown`` proposals count): true objects in view of the range scan, i.e.
    alive objects that are the front-most non-floor surface within rho_max in at least
    ``min_columns`` image columns (from the truth's depth and instance images: the racks are
    open shelving, and an object seen only through another one's gaps is not in the scan's
    view), every ``every``-th frame, matched one-to-one by a proposal whose image columns
    overlap the object's front-most columns with 1-D IoU >= ``min_iou`` (the contour detector
    localises along the scan; a tall object's ROI height is cut by the image). Class accuracy:
    of the matched proposals, per true class, geometric and appearance-fused.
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
    wc = cfg.detectors.warehouse
    in_view = hits = 0
    per_class = defaultdict(lambda: [0, 0, 0, 0])  # in view, detected, geometric class right, fused right
    confused = defaultdict(Counter)  # true class -> geometric classes given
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
        front = _front_objects(frame, wc.max_range, wc.min_height)
        counts = np.bincount(front[front > 0])
        spans = {}
        for oid in np.flatnonzero(counts >= min_columns):
            if tr.alive[tr.row(int(oid))]:
                cols = np.flatnonzero(front == oid)
                spans[int(oid)] = (int(cols[0]), int(cols[-1]) + 1)
        m = _match_columns(geo, spans, min_iou)
        fused = fuse_appearance(geo, res.detections.get("sim", []), wc.appearance_iou)
        for oid in spans:
            cname = classes.class_name(int(tr.class_ids[tr.row(oid)]))
            pc = per_class[cname]
            pc[0] += 1
            in_view += 1
            if oid in m:
                hits += 1
                pc[1] += 1
                pc[2] += int(classes.class_name(geo[m[oid]].class_id) == cname)
                confused[cname][classes.class_name(geo[m[oid]].class_id)] += 1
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
                          "class_acc_fused": v[3] / v[1] if v[1] else float("nan"),
                          "geometric_classes": dict(confused[k].most_common(4))} for k, v in sorted(per_class.items())},
        "detector_stats": det.stats,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--every", type=int, default=2, help="score the detector every n-th frame")
    ap.add_argument("--speed", action="store_true", help="print the speed figures instead")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override, e.g. --set layers.grid.sources=segments (value parsed as JSON if it can be)")
    a = ap.parse_args(argv)
    cfg = PipelineConfig()
    for item in a.set:
        key, _, val = item.partition("=")
        try:
            val = json.loads(val)
        except json.JSONDecodeError:
            pass
        cfg = cfg.with_value(key, val)
    if a.speed:
        for f in run(quick=False):
            print(f"{f.name:40s} {f.value:8.2f} {f.unit}  {f.note}")
        return
    for s in a.seeds:
        print(json.dumps(quality(s, a.frames, every=a.every, cfg=cfg), indent=1))


if __name__ == "__main__":
    main()
