"""Core stages: SORT ms per frame over every MOT15 sequence (anchor: the reference SORT, 0.50 ms per
frame) and segmentation ms per detection box on 7-Scenes frames, side by side with Open3D's
``voxel_down_sample`` + ``cluster_dbscan`` on the same points in the same run (anchor: Open3D median
0.53 ms per YOLOX box).

Boxes come from ``semmap_core.detectors.yolox`` when that module exists, else from the shared
YOLOX-Nano ONNX model run here (minimal decode, benchmark only). The data is found through
``SEMMAP_SHARED`` (default: ``../shared`` beside the project).
"""
from __future__ import annotations

import gc
import importlib
import os
import time
from pathlib import Path

import numpy as np

from semmap_app.benchmarks import Figure, median_p95

AREA = "core_stages"
ROOT = Path(__file__).resolve().parents[2]


def _shared() -> Path | None:
    p = Path(os.environ.get("SEMMAP_SHARED", ROOT.parent / "shared"))
    return p if p.is_dir() else None


# ---- SORT -----------------------------------------------------------------------------------------
def _mot_frames(shared: Path) -> list[list[np.ndarray]]:
    from semmap_core.tracking import read_mot_detections

    return [read_mot_detections(p) for p in sorted((shared / "oracles" / "mot15-detections").glob("*/det.txt"))]


def _bench_sort(shared: Path, quick: bool) -> list[Figure]:
    from semmap_core.config import TrackingConfig
    from semmap_core.frame import Detection
    from semmap_core.tracking import Sort

    seqs = _mot_frames(shared)
    if quick:
        seqs = [s[:60] for s in seqs[:2]]
    passes = 1 if quick else 3
    n = sum(len(f) for f in seqs)
    Sort(TrackingConfig()).update_arrays(seqs[0][0])  # loads the compiled kernels: not a frame's cost
    arr = np.empty((passes, n))  # ms of every frame in every pass over all sequences
    cpu = np.zeros(passes)
    # As timeit does: no garbage-collector pass inside the timing (after the mapping benchmark one
    # full collection stalled a single frame of the first pass by ~1.3 s, 5x its mean).
    gc.collect()
    gc.disable()
    try:
        for p in range(passes):
            k = 0
            for frames in seqs:
                t = Sort(TrackingConfig())
                c0 = time.process_time()
                for f in frames:
                    t0 = time.perf_counter()
                    t.update_arrays(f)
                    arr[p, k] = (time.perf_counter() - t0) * 1e3
                    k += 1
                cpu[p] += time.process_time() - c0
    finally:
        gc.enable()
    det_ms = []
    for frames in seqs:
        dets = [[Detection(box=r[:4], score=float(r[4]), class_id=0, source="mot") for r in f] for f in frames]
        t = Sort(TrackingConfig())
        for f in dets:
            t0 = time.perf_counter()
            t.update(f)
            det_ms.append((time.perf_counter() - t0) * 1e3)
    best = arr.min(axis=0)  # per frame, the pass least disturbed by other processes
    note = f"{n} MOT15 frames, {len(seqs)} sequences"
    figs = median_p95(AREA, "sort update_arrays per frame (first pass)", arr[0], note)
    figs.append(Figure(AREA, "sort update_arrays mean per frame (first pass, wall)", float(arr[0].mean()), "ms",
                       "total / frames, as the reference's 0.50 ms anchor"))
    figs.append(Figure(AREA, f"sort update_arrays mean per frame (best of {passes} passes)", float(best.mean()),
                       "ms", "per frame the fastest pass: what remains when other processes do not preempt"))
    figs.append(Figure(AREA, "sort update_arrays mean per frame (CPU time)", float(cpu.min() * 1e3 / n), "ms",
                       "process CPU time / frames, best pass"))
    figs.append(Figure(AREA, "sort speed-up vs reference 0.50 ms/frame (first pass, wall mean)",
                       0.50 / float(arr[0].mean()), "x", "anchor measured by the lead"))
    figs.append(Figure(AREA, f"sort speed-up vs reference 0.50 ms/frame (best of {passes})",
                       0.50 / float(best.mean()), "x", ""))
    figs += median_p95(AREA, "sort update(Detection) per frame", det_ms, "pipeline entry point, same frames")
    return figs


# ---- segmentation ---------------------------------------------------------------------------------
def _load_7scenes(shared: Path, indices: list[int]):
    from semmap_core.sources.sevenscenes import SevenScenesSource

    src = SevenScenesSource(str(shared / "data" / "7scenes-redkitchen"))
    return [src.read(i) for i in indices if i < len(src)]


class _OnnxYolox:
    """Minimal YOLOX-Nano run (preprocessing and decode as in shared/README.md), benchmark only."""

    def __init__(self, model: Path, conf: float, nms: float):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        self.sess = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
        self.conf, self.nms = conf, nms
        grids, strides = [], []
        for s in (8, 16, 32):
            n = 416 // s
            yy, xx = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            grids.append(np.stack([xx.ravel(), yy.ravel()], 1))
            strides.append(np.full(n * n, s))
        self.grid = np.concatenate(grids).astype(np.float32)
        self.stride = np.concatenate(strides).astype(np.float32)[:, None]

    def boxes(self, frame) -> list[np.ndarray]:
        import cv2

        bgr = frame.rgb[:, :, ::-1]
        h, w = bgr.shape[:2]
        r = min(416 / h, 416 / w)
        canvas = np.full((416, 416, 3), 114, dtype=np.uint8)
        canvas[:int(h * r), :int(w * r)] = cv2.resize(bgr, (int(w * r), int(h * r)))
        x = canvas.transpose(2, 0, 1)[None].astype(np.float32)
        out = self.sess.run(None, {self.sess.get_inputs()[0].name: x})[0][0]
        xy = (out[:, :2] + self.grid) * self.stride
        wh = np.exp(out[:, 2:4]) * self.stride
        cls = out[:, 5:].argmax(1)
        score = out[:, 4] * out[np.arange(len(out)), 5 + cls]
        keep = score >= self.conf
        xy, wh, cls, score = xy[keep], wh[keep], cls[keep], score[keep]
        xyxy = np.concatenate([xy - wh / 2, xy + wh / 2], 1) / r
        result = []
        for c in np.unique(cls):
            m = np.flatnonzero(cls == c)
            idx = cv2.dnn.NMSBoxes(np.c_[xyxy[m, :2], xyxy[m, 2:] - xyxy[m, :2]].tolist(),
                                   score[m].tolist(), self.conf, self.nms)
            result += [xyxy[m[i]] for i in np.asarray(idx).ravel()]
        return result


def _detection_boxes(shared: Path, frames) -> tuple[list[list[np.ndarray]], str]:
    from semmap_core.config import PipelineConfig

    cfg = PipelineConfig()
    try:
        mod = importlib.import_module("semmap_core.detectors.yolox")
    except ModuleNotFoundError:
        mod = None
    if mod is not None:
        cfg2 = cfg.model_copy(deep=True)
        model = shared / "models" / "yolox-nano" / "yolox_nano.onnx"
        if not cfg2.detectors.yolox.model and model.is_file():
            cfg2.detectors.yolox.model = str(model)
        try:
            det = mod.create(cfg2)
            out = [[np.asarray(d.box, float) for d in det.detect(f)] for f in frames]
            det.close()
            return out, "YOLOX boxes from semmap_core.detectors.yolox"
        except Exception as exc:  # noqa: BLE001 - fall back to the local run, say so in the note
            note = f"detectors.yolox failed ({type(exc).__name__}); "
    else:
        note = ""
    y = _OnnxYolox(shared / "models" / "yolox-nano" / "yolox_nano.onnx", cfg.detectors.yolox.confidence,
                   cfg.detectors.yolox.nms_iou)
    return [y.boxes(f) for f in frames], note + "YOLOX-Nano boxes from the shared ONNX model (benchmark's own decode)"


def _o3d_seg(pts: np.ndarray, leaf: float, tol: float) -> float:
    """Open3D voxel_down_sample + cluster_dbscan(min_points=1) (= single linkage, as a partition);
    returns the seconds spent in those two calls alone, without the numpy -> Open3D copy."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    t0 = time.perf_counter()
    down = pc.voxel_down_sample(leaf)
    down.cluster_dbscan(eps=tol, min_points=1)
    return time.perf_counter() - t0


def _ours_seg(pts: np.ndarray, leaf: float, tol: float):
    from semmap_core.segmentation.core import _cluster_labels, _voxelize

    cent = _voxelize(pts, leaf)[0]
    return _cluster_labels(cent, tol)


def _bench_segmentation(shared: Path, quick: bool) -> list[Figure]:
    from semmap_core.config import PipelineConfig
    from semmap_core.frame import Detection
    from semmap_core.geometry import backproject
    from semmap_core.segmentation import Segmenter

    indices = list(range(0, 400, 40 if quick else 8))
    frames = _load_7scenes(shared, indices)
    boxes, source = _detection_boxes(shared, frames)
    cfg = PipelineConfig().segmentation
    seg = Segmenter(cfg)
    leaf, tol = cfg.voxel_size, cfg.cluster_tolerance
    reps = 1 if quick else 3
    ours, o3d_ms, o3d_core, full, npts, ratios = [], [], [], [], [], []
    for f, bs in zip(frames, boxes):
        for b in bs:
            pts, _ = backproject(f.depth, f.intrinsics, b)
            if len(pts) == 0:
                continue
            npts.append(len(pts))
            a, o, oc, s = [], [], [], []
            for _ in range(reps):  # interleaved, so both see the same machine load
                t0 = time.perf_counter()
                _ours_seg(pts, leaf, tol)
                t1 = time.perf_counter()
                oc.append(_o3d_seg(pts, leaf, tol))
                t2 = time.perf_counter()
                seg.segment_one(f, Detection(box=b, score=1.0, class_id=0, source="bench"))
                t3 = time.perf_counter()
                a.append(t1 - t0)
                o.append(t2 - t1)
                s.append(t3 - t2)
            ours.append(np.median(a) * 1e3)
            o3d_ms.append(np.median(o) * 1e3)
            o3d_core.append(np.median(oc) * 1e3)
            full.append(np.median(s) * 1e3)
            ratios.append(o3d_ms[-1] / ours[-1])
    if not ours:
        return [Figure(AREA, "segmentation", float("nan"), "ms", "no boxes with depth")]
    note = f"{len(ours)} boxes on {len(frames)} 7-Scenes frames, median {int(np.median(npts))} points/box; {source}"
    figs = median_p95(AREA, "segmentation voxel+cluster per box (ours, PCL semantics)", ours, note)
    figs += median_p95(AREA, "segmentation voxel+cluster per box (Open3D, same points)", o3d_ms,
                       "voxel_down_sample + cluster_dbscan(min_points=1), incl. numpy->Open3D copy")
    figs += median_p95(AREA, "segmentation voxel+cluster per box (Open3D without the copy)", o3d_core,
                       "the two Open3D calls alone (lower bound for Open3D)")
    figs.append(Figure(AREA, "segmentation speed-up vs Open3D without the copy (ratio of medians)",
                       float(np.median(o3d_core) / np.median(ours)), "x", ""))
    figs.append(Figure(AREA, "segmentation speed-up vs Open3D (ratio of medians)",
                       float(np.median(o3d_ms) / np.median(ours)), "x", "measured side by side in this run"))
    figs.append(Figure(AREA, "segmentation speed-up vs Open3D (median of per-box ratios)",
                       float(np.median(ratios)), "x", ""))
    figs += median_p95(AREA, "segmentation full segment_one per box", full,
                       "back-projection + voxel + clusters + eq. 1 + box")
    return figs


def run(quick: bool) -> list[Figure]:
    shared = _shared()
    if shared is None:
        return [Figure(AREA, "skipped", float("nan"), "", "shared data folder not found (set SEMMAP_SHARED)")]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    figs = _bench_sort(shared, quick) + _bench_segmentation(shared, quick)
    figs.append(Figure(AREA, "machine load average (1 min) at start", load, "",
                       f"{os.cpu_count()} cores; wall-clock figures inflate when it exceeds them"))
    return figs
