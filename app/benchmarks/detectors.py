"""Detectors: ms per 640x480 7-Scenes frame for YOLOX-Nano (1 and 2 onnxruntime threads), the
motion detector (targets: <= 10 ms median) and fusion (<= 0.2 ms), plus the motion detector's false
alarms on this static scene seen by a moving camera. All measured in one run, frames decoded
beforehand. Model: ``$SEMMAP_SHARED/models/yolox-nano/yolox_nano.onnx`` if present, else the cache.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from semmap_app.benchmarks import Figure, median_p95

AREA = "detectors"
ROOT = Path(__file__).resolve().parents[2]


def _shared() -> Path | None:
    p = Path(os.environ.get("SEMMAP_SHARED", ROOT.parent / "shared"))
    return p if p.is_dir() else None


def _frames(shared: Path, n: int):
    import cv2

    from semmap_core.frame import Frame, Intrinsics

    root = shared / "data" / "7scenes-redkitchen" / "frames"
    intr = Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
    out = []
    for i in range(n):
        bgr = cv2.imread(str(root / f"frame-{i:06d}.color.jpg"), cv2.IMREAD_COLOR)
        if bgr is not None:
            out.append(Frame(i, i / 30.0, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.zeros((480, 640), np.float32), intr))
    return out


def _ms(fn, items) -> tuple[np.ndarray, list]:
    ms, results = [], []
    c0 = time.process_time()
    for it in items:
        t0 = time.perf_counter()
        results.append(fn(it))
        ms.append((time.perf_counter() - t0) * 1e3)
    _CPU[0] = (time.process_time() - c0) * 1e3 / max(1, len(ms))
    return np.array(ms), results


_CPU = [0.0]  # process CPU ms per item of the last _ms call (all threads of this process)


def _cpu_figure(name: str) -> Figure:
    return Figure(AREA, f"{name} CPU time per frame (mean)", _CPU[0], "ms",
                  "process CPU time / frames, all threads: robust to other processes sharing the cores")


def run(quick: bool) -> list[Figure]:
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors.motion import MotionDetector
    from semmap_core.detectors.yolox import YoloxDetector
    from semmap_core.errors import ModelError
    from semmap_core.fusion import fuse

    shared = _shared()
    if shared is None:
        return [Figure(AREA, "skipped", 0, "", "shared data folder not found (set SEMMAP_SHARED)")]
    n = 20 if quick else 150
    frames = _frames(shared, n)
    note = f"7-Scenes redkitchen frames 0-{len(frames) - 1}, 640x480"
    figs: list[Figure] = []
    cfg = PipelineConfig()
    model = shared / "models" / "yolox-nano" / "yolox_nano.onnx"
    motion = MotionDetector(cfg.detectors.motion)
    motion.detect(frames[0])  # the first frame only initialises the model: not timed
    mo_ms, mo_dets = _ms(motion.detect, frames[1:])
    figs += median_p95(AREA, "motion detector per frame", mo_ms, note + " (frames 1-, after initialisation)")
    figs.append(_cpu_figure("motion detector"))
    n_boxes = np.array([len(d) for d in mo_dets])
    figs.append(Figure(AREA, "motion false alarms: frames with a box", float((n_boxes > 0).mean() * 100), "%",
                       "static scene, hand-held camera: every motion box is a false alarm"))
    figs.append(Figure(AREA, "motion false alarms: boxes per frame", float(n_boxes.mean()), "boxes", ""))
    yolo_dets = None
    for threads in (1, 2):
        try:
            ycfg = cfg.detectors.yolox.model_copy(update={"threads": threads,
                                                          "model": str(model) if model.is_file() else ""})
            det = YoloxDetector(ycfg)
        except ModelError as exc:
            figs.append(Figure(AREA, "yolox skipped", 0, "", str(exc)))
            break
        det.detect(frames[0])  # warm-up (allocations, thread pool)
        ms, dets = _ms(det.detect, frames[1:])
        figs += median_p95(AREA, f"yolox-nano {threads} thread{'s' if threads > 1 else ''} per frame", ms,
                           note + f", onnxruntime intra_op_num_threads={threads}, incl. pre/post-processing")
        figs.append(_cpu_figure(f"yolox-nano {threads} thread{'s' if threads > 1 else ''}"))
        yolo_dets = yolo_dets or dets
        if threads == 1:  # both detectors side by side in DetectorSet's threads, as the pipeline runs them
            from semmap_core.detectors import DetectorSet

            mo2 = MotionDetector(cfg.detectors.motion)
            dset = DetectorSet([det, mo2])
            dset.detect(frames[0])
            both, _ = _ms(dset.detect, frames[1:])
            figs += median_p95(AREA, "yolox (1 thread) + motion concurrently, wall per frame", both,
                               note + ", DetectorSet")
            dset._pool.shutdown(wait=True)
        det.close()
    if yolo_dets is not None:
        inputs = [{"yolox": y, "motion": m} for y, m in zip(yolo_dets, mo_dets)]
        for x in inputs[:5]:
            fuse(x, cfg.fusion)
        fu_ms, _ = _ms(lambda x: fuse(x, cfg.fusion), inputs * (3 if not quick else 1))
        per = np.mean([len(x["yolox"]) + len(x["motion"]) for x in inputs])
        figs += median_p95(AREA, "fusion per frame", fu_ms, f"real YOLOX + motion boxes of the frames above, "
                                                            f"{per:.1f} boxes per frame on average")
    return figs
