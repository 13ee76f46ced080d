"""YOLOX on the CPU through onnxruntime (the paper's CNN detector role; it used Tiny-YOLOv4).

Pre-processing as the YOLOX ONNX demo (and ``shared/README.md``): BGR, resize keeping the aspect
ratio so the image fits the square input, paste at the top-left of a canvas filled with 114,
HWC -> CHW, float32 with no /255 and no mean/std. Output rows (one per anchor point over strides
8, 16, 32): dx, dy, log w, log h, objectness, C class scores (already sigmoid-ed). Decoding:
centre = (d + grid cell) x stride, size = exp(log size) x stride, score = obj x class, divided by
the resize ratio, then class-wise NMS. "Class-wise" follows the YOLOX demo's class-aware
``multiclass_nms``: every class whose score passes the threshold is a candidate at an anchor, so one
anchor can give e.g. a car and a truck (dog.jpg does); NMS runs within each class.

Any ONNX model with this input/output layout works, with its own class list (config
``detectors.yolox.classes``: a text file, one name per line). Names are mapped onto the class
registry; names the registry does not know become "unknown" (logged once).
"""
from __future__ import annotations

import functools
import logging
from pathlib import Path

import cv2
import numpy as np

from .. import classes, models
from ..config import PipelineConfig, YoloxConfig
from ..errors import ModelError
from ..frame import Detection, Frame
from ..geometry import iou_xyxy
from .base import Detector

log = logging.getLogger("semmap.yolox")

STRIDES = (8, 16, 32)
PAD_VALUE = 114


def load_class_list(path: str | Path) -> list[str]:
    p = Path(path).expanduser()
    try:
        names = [ln.strip() for ln in p.read_text(encoding="utf-8").splitlines()]
    except OSError as exc:
        raise ModelError(f"{p}: cannot read the class list: {exc}") from None
    names = [n for n in names if n and not n.startswith("#")]
    if not names:
        raise ModelError(f"{p}: the class list is empty (one class name per line)")
    return names


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    """(1, 3, size, size) float32 BGR input and the resize ratio."""
    h, w = rgb.shape[:2]
    r = min(size / h, size / w)
    nw, nh = int(w * r), int(h * r)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    canvas = np.full((size, size, 3), PAD_VALUE, np.uint8)
    canvas[:nh, :nw] = cv2.resize(bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(canvas.transpose(2, 0, 1)[None], dtype=np.float32), r


@functools.lru_cache(maxsize=4)
def make_grids(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid cell (x, y) and stride of every output row, in output order (cached: read-only)."""
    cells, strides = [], []
    for s in STRIDES:
        n = size // s
        yv, xv = np.mgrid[0:n, 0:n]
        cells.append(np.stack([xv.ravel(), yv.ravel()], 1))
        strides.append(np.full((n * n, 1), s))
    grid, stride = np.concatenate(cells).astype(np.float32), np.concatenate(strides).astype(np.float32)
    grid.flags.writeable = stride.flags.writeable = False
    return grid, stride


def nms(boxes: np.ndarray, scores: np.ndarray, iou_thr: float) -> np.ndarray:
    """Indices kept by greedy NMS (highest score first; IoU without +1)."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        order = rest[iou_xyxy(boxes[i], boxes[rest])[0] <= iou_thr]
    return np.array(keep, dtype=np.int64)


def decode(output: np.ndarray, size: int, ratio: float, conf: float, nms_iou: float
           ) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
    """(class index, score, xyxy box in the original image, per-class scores) per kept box."""
    out = np.asarray(output, dtype=np.float32).reshape(-1, output.shape[-1])
    scores = out[:, 4:5] * out[:, 5:]
    result = []
    rows, cls = np.nonzero(scores > conf)
    # boxes only for the rows with a score above conf (a few of the 3,549 at 416 px)
    cand = np.unique(rows)
    cells, strides = make_grids(size)
    xy = (out[cand, :2] + cells[cand]) * strides[cand]
    wh = np.exp(out[cand, 2:4]) * strides[cand]
    boxes = np.empty((len(out), 4), dtype=np.float32)
    boxes[cand] = np.concatenate([xy - wh / 2, xy + wh / 2], axis=1) / ratio
    for c in np.unique(cls):
        r = rows[cls == c]
        keep = nms(boxes[r], scores[r, c], nms_iou)
        for k in r[keep]:
            result.append((int(c), float(scores[k, c]), boxes[k].astype(np.float64), scores[k]))
    result.sort(key=lambda t: -t[1])
    return result


class YoloxDetector(Detector):
    name = "yolox"

    def __init__(self, cfg: YoloxConfig, model_path: str | Path | None = None):
        import onnxruntime as ort

        self.cfg = cfg
        path = models.resolve("yolox-nano", model_path or cfg.model or None)
        self.model_path = path
        names = load_class_list(cfg.classes) if cfg.classes else list(classes.COCO_CLASSES)
        self.class_names = names
        hint = models.FETCH_HINT.format(name="yolox-nano")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(cfg.threads)
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own (Fail, InvalidProtobuf, ...) types
            raise ModelError(f"{path}: not a loadable ONNX model ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0][:200]}); {hint}") from None
        self._check_layout(path, hint)
        self._input = self.session.get_inputs()[0].name
        # Registry id of each model class; the per-class vector is scattered onto the registry.
        unknown = [n for n in names if n not in classes.CLASS_NAMES]
        if unknown:
            log.warning("%s: classes not in semmap's registry are reported as 'unknown': %s",
                        path, ", ".join(unknown[:10]) + (" ..." if len(unknown) > 10 else ""))
        self._ids = np.array([classes.CLASS_NAMES.index(n) if n in classes.CLASS_NAMES else classes.UNKNOWN
                              for n in names], dtype=np.int64)

    def _check_layout(self, path: Path, hint: str) -> None:
        size, nc = int(self.cfg.input_size), len(self.class_names)
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        want_in = [1, 3, size, size]
        rows = sum((size // s) ** 2 for s in STRIDES)
        want_out = [1, rows, 5 + nc]
        if len(ins) != 1 or not _shape_ok(ins[0].shape, want_in) or ins[0].type != "tensor(float)":
            got = ", ".join(f"{i.name} {i.shape} {i.type}" for i in ins)
            raise ModelError(f"{path}: input must be one float tensor {want_in} (YOLOX layout, input_size "
                             f"{size}); the model has {got}; {hint}")
        if len(outs) < 1 or not _shape_ok(outs[0].shape, want_out):
            got = ", ".join(f"{o.name} {o.shape}" for o in outs)
            raise ModelError(f"{path}: output must be {want_out} (YOLOX layout: {rows} rows over strides "
                             f"8/16/32 of 4 box + 1 objectness + {nc} class scores); the model has {got}; "
                             f"{hint}, or give the model's own class list (detectors.yolox.classes)")

    def infer(self, rgb: np.ndarray) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        size = int(self.cfg.input_size)
        x, ratio = letterbox(rgb, size)
        out = self.session.run(None, {self._input: x})[0]
        if out.shape[-1] != 5 + len(self.class_names):  # symbolic dims checked only here
            raise ModelError(f"{self.model_path}: output has {out.shape[-1]} columns, expected "
                             f"{5 + len(self.class_names)}")
        return decode(out, size, ratio, float(self.cfg.confidence), float(self.cfg.nms_iou))

    def detect(self, frame: Frame) -> list[Detection]:
        dets = []
        for c, score, box, per_class in self.infer(frame.rgb):
            vec = np.zeros(classes.NUM_CLASSES, dtype=np.float32)
            np.maximum.at(vec, self._ids, per_class.astype(np.float32))
            dets.append(Detection(box=box, score=score, class_id=int(self._ids[c]), source=self.name,
                                  dynamic=False, class_scores=vec))
        return dets

    def close(self) -> None:
        self.session = None  # onnxruntime frees the session with its last reference

    def set_config(self, cfg: YoloxConfig | PipelineConfig) -> None:
        """Thresholds take effect at once; model, size, threads and classes need a rebuild
        (the pipeline rebuilds the detector when one of those ``rebuild`` fields changes)."""
        if isinstance(cfg, PipelineConfig):
            cfg = cfg.detectors.yolox
        self.cfg = cfg


def _shape_ok(shape: list, want: list[int]) -> bool:
    """A fixed dim must equal the wanted one; symbolic (str/None) dims are accepted."""
    if len(shape) != len(want):
        return False
    return all(not isinstance(d, int) or d == w for d, w in zip(shape, want))


def create(config: PipelineConfig) -> YoloxDetector:
    return YoloxDetector(config.detectors.yolox)
