"""YOLOX ONNX detector: the README's reference detections, an independent decoding, bad models."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from semmap_core import classes
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.detectors.yolox import YoloxDetector
from semmap_core.errors import ModelError
from semmap_core.frame import Frame, Intrinsics

# shared/README.md: "on it this model gives dog 0.855, bicycle 0.803, car 0.798, truck 0.306
# (threshold 0.3)" and on 7-Scenes frame 0 "dining table 0.838, chair 0.741, cup 0.667, chair 0.530".
# Boxes were derived once with this module's decoding and agree with the independent loop
# decoding below; they are where the objects are: in darknet's 768x576 dog.jpg the dog sits
# lower left, the bicycle spans the middle, the car (also scored as truck) is top right; in the
# kitchen the table fills the lower right, one chair back is left of it, the other behind it.
DOG = [("dog", 0.855, (132.8, 206.6, 325.7, 543.1)), ("bicycle", 0.803, (51.7, 137.2, 572.3, 423.6)),
       ("car", 0.798, (466.3, 78.4, 692.5, 171.3)), ("truck", 0.306, (464.2, 77.6, 682.8, 172.7))]
KITCHEN = [("dining table", 0.838, (202.6, 152.2, 637.1, 479.8)), ("chair", 0.741, (419.9, 143.5, 549.5, 210.8)),
           ("cup", 0.667, (366.5, 163.9, 402.5, 201.6)), ("chair", 0.530, (172.8, 121.1, 306.8, 364.5))]


def frame_of(path, index=0) -> Frame:
    bgr = cv2.imread(str(path))
    assert bgr is not None, path
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    return Frame(index, 0.0, rgb, np.zeros((h, w), np.float32), Intrinsics(w, h, 585, 585, w / 2, h / 2))


def make_cfg(model, **kw) -> PipelineConfig:
    cfg = PipelineConfig()
    cfg = cfg.with_value("detectors.yolox.model", str(model))
    for k, v in kw.items():
        cfg = cfg.with_value(f"detectors.yolox.{k}", v)
    return cfg


@pytest.fixture(scope="module")
def model(shared):
    return shared / "models" / "yolox-nano" / "yolox_nano.onnx"


def independent_decode(session, rgb, conf, nms_iou=0.45):
    """Plain loops over strides and cells, cv2.dnn.NMSBoxes per class: shares no code with yolox.py."""
    h, w = rgb.shape[:2]
    r = min(416 / h, 416 / w)
    canvas = np.full((416, 416, 3), 114, np.uint8)
    small = cv2.resize(rgb[:, :, ::-1], (int(w * r), int(h * r)), interpolation=cv2.INTER_LINEAR)
    canvas[:small.shape[0], :small.shape[1]] = small
    out = session.run(None, {"images": canvas.transpose(2, 0, 1)[None].astype(np.float32)})[0][0]
    cands: dict[int, list] = {}
    row = 0
    for stride in (8, 16, 32):
        n = 416 // stride
        for gy in range(n):
            for gx in range(n):
                dx, dy, lw, lh, obj = (float(v) for v in out[row, :5])
                cx, cy = (dx + gx) * stride, (dy + gy) * stride
                bw, bh = math.exp(lw) * stride, math.exp(lh) * stride
                box = ((cx - bw / 2) / r, (cy - bh / 2) / r, (cx + bw / 2) / r, (cy + bh / 2) / r)
                for c in range(80):
                    s = obj * float(out[row, 5 + c])
                    if s > conf:
                        cands.setdefault(c, []).append((s, box))
                row += 1
    assert row == 3549
    result = []
    for c, lst in cands.items():
        keep = cv2.dnn.NMSBoxes([[b[0], b[1], b[2] - b[0], b[3] - b[1]] for _, b in lst],
                                [s for s, _ in lst], conf, nms_iou)
        result += [(c, lst[k][0], lst[k][1]) for k in np.array(keep).ravel()]
    return sorted(result, key=lambda t: -t[1])


def check(dets, expected):
    assert len(dets) == len(expected), [(d.class_name, round(d.score, 3)) for d in dets]
    for d, (name, score, box) in zip(sorted(dets, key=lambda d: -d.score), expected):
        assert d.class_name == name
        assert abs(d.score - score) < 0.01
        assert np.abs(d.box - np.array(box)).max() < 2.0, (name, d.box)


@pytest.mark.parametrize("which", ["dog", "kitchen"])
def test_reference_detections(shared, model, which):
    if which == "dog":
        path, conf, expected = shared / "models" / "yolox-nano" / "dog.jpg", 0.3, DOG
    else:
        path, conf = shared / "data" / "7scenes-redkitchen" / "frames" / "frame-000000.color.jpg", 0.5
        expected = KITCHEN
    det = YoloxDetector(make_cfg(model, confidence=conf).detectors.yolox)
    frame = frame_of(path)
    dets = det.detect(frame)
    check(dets, expected)
    ref = independent_decode(det.session, frame.rgb, conf)
    assert len(ref) == len(dets)
    for d, (c, s, box) in zip(sorted(dets, key=lambda d: -d.score), ref):
        assert d.class_id == c and abs(d.score - s) < 1e-5
        assert np.abs(d.box - np.array(box)).max() < 0.01
    for d in dets:
        assert d.source == "yolox" and not d.dynamic
        assert d.class_scores.shape == (classes.NUM_CLASSES,)
        assert d.class_scores[d.class_id] == pytest.approx(d.score, abs=1e-6)
        assert np.all(d.class_scores[80:] == 0) and np.all(d.class_scores >= 0)


def test_paper_threshold_and_two_threads(shared, model):
    frame = frame_of(shared / "models" / "yolox-nano" / "dog.jpg")
    (det,) = build_detectors("yolox", make_cfg(model, threads=2))  # default confidence 0.5 (paper)
    check(det.detect(frame), DOG[:3])  # the 0.306 truck is below the paper's 0.5


def test_no_detections_is_an_empty_list(model):
    det = YoloxDetector(make_cfg(model).detectors.yolox)
    flat = np.full((480, 640, 3), 128, np.uint8)
    assert det.detect(Frame(0, 0.0, flat, np.zeros((480, 640), np.float32), Intrinsics(640, 480, 1, 1, 0, 0))) == []


# ---- bad and custom models ---------------------------------------------------------------------
# A tiny protobuf writer so the tests can build ONNX files without the onnx package.
def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _int(field, n):
    return _varint(field << 3) + _varint(n)


def _bytes(field, b):
    b = b.encode() if isinstance(b, str) else b
    return _varint((field << 3) | 2) + _varint(len(b)) + b


def _value_info(name, shape):
    dims = b"".join(_bytes(1, _int(1, d)) for d in shape)
    return _bytes(1, name) + _bytes(2, _bytes(1, _int(1, 1) + _bytes(2, dims)))  # float tensor


def onnx_model(in_shape, out_shape, constant: np.ndarray | None = None) -> bytes:
    """ONNX bytes: Identity(images) -> output, or a Constant output (input unused)."""
    if constant is None:
        node = _bytes(1, "images") + _bytes(2, "output") + _bytes(4, "Identity")
    else:
        tensor = b"".join(_int(1, d) for d in constant.shape) + _int(2, 1) + _bytes(9, constant.astype("<f4").tobytes())
        attr = _bytes(1, "value") + _bytes(5, tensor) + _int(20, 4)
        node = _bytes(2, "output") + _bytes(4, "Constant") + _bytes(5, attr)
    graph = (_bytes(1, node) + _bytes(2, "g") + _bytes(11, _value_info("images", in_shape))
             + _bytes(12, _value_info("output", out_shape)))
    return _int(1, 8) + _bytes(8, _bytes(1, "") + _int(2, 13)) + _bytes(7, graph)


def test_not_onnx_is_refused(tmp_path):
    p = tmp_path / "model.onnx"
    p.write_text("this is not a model")
    with pytest.raises(ModelError, match=r"model\.onnx.*not a loadable ONNX model.*semmap models fetch yolox-nano"):
        YoloxDetector(make_cfg(p).detectors.yolox)


@pytest.mark.parametrize("in_shape,out_shape,what", [
    ([1, 3, 640, 640], [1, 3, 640, 640], "input must be"),
    ([1, 3, 416, 416], [1, 3, 416, 416], "output must be"),
])
def test_wrong_shape_is_refused(tmp_path, in_shape, out_shape, what):
    p = tmp_path / "wrong.onnx"
    p.write_bytes(onnx_model(in_shape, out_shape))
    with pytest.raises(ModelError, match=f"{what}.*semmap models fetch yolox-nano"):
        YoloxDetector(make_cfg(p).detectors.yolox)


def test_missing_model_says_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setenv("SEMMAP_CACHE", str(tmp_path / "empty"))
    with pytest.raises(ModelError, match="semmap models fetch yolox-nano"):
        build_detectors("yolox", PipelineConfig())


def test_custom_model_with_its_own_class_list(tmp_path):
    """A YOLOX-layout model with 3 classes: one anchor decodes to a known box and class."""
    out = np.zeros((1, 3549, 8), np.float32)
    out[0, :, 2:4] = -5.0  # tiny boxes, zero objectness elsewhere
    row = 5 * 52 + 10  # stride 8, cell (x=10, y=5)
    out[0, row] = [0.5, 0.5, math.log(4.0), math.log(2.0), 0.9, 0.1, 0.2, 0.8]
    p = tmp_path / "custom.onnx"
    p.write_bytes(onnx_model([1, 3, 416, 416], [1, 3549, 8], constant=out))
    names = tmp_path / "classes.txt"
    names.write_text("forklift\nhelmet\npallet\n")
    cfg = make_cfg(p, classes=str(names), confidence=0.05)
    det = YoloxDetector(cfg.detectors.yolox)
    rgb = np.zeros((624, 832, 3), np.uint8)  # ratio 416/832 = 0.5
    dets = det.detect(Frame(0, 0.0, rgb, np.zeros((624, 832), np.float32), Intrinsics(832, 624, 1, 1, 0, 0)))
    got = sorted((d.class_name, round(d.score, 4), tuple(np.round(d.box, 3))) for d in dets)
    # centre (10.5, 5.5) * 8 = (84, 44), size (4, 2) * 8 = (32, 16), / 0.5
    box = (136.0, 72.0, 200.0, 104.0)
    assert got == [("forklift", 0.09, box), ("pallet", 0.72, box), ("unknown", 0.18, box)]
    pallet = next(d for d in dets if d.class_name == "pallet")
    assert pallet.class_scores[classes.class_id("pallet")] == pytest.approx(0.72)
    assert pallet.class_scores[classes.class_id("forklift")] == pytest.approx(0.09)
    # the same model with the COCO list has the wrong number of columns
    with pytest.raises(ModelError, match="85"):
        YoloxDetector(make_cfg(p).detectors.yolox)


def test_detect_command_json(shared, model):
    import json

    from typer.testing import CliRunner

    from semmap_app.cli import cli

    res = CliRunner().invoke(cli, ["detect", str(shared / "models" / "yolox-nano" / "dog.jpg"), "--model", str(model),
                                   "--detectors", "yolox,motion", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert [d["class"] for d in out["detections"]["yolox"]] == ["dog", "bicycle", "car"]
    assert out["detections"]["motion"] == []  # one image: nothing can move
    assert [(d["class"], d["dynamic"]) for d in out["fused"]] == [("dog", True), ("bicycle", True), ("car", True)]


def test_set_config_changes_threshold(shared, model):
    det = YoloxDetector(make_cfg(model, confidence=0.3).detectors.yolox)
    frame = frame_of(shared / "models" / "yolox-nano" / "dog.jpg")
    assert len(det.detect(frame)) == 4
    det.set_config(make_cfg(model, confidence=0.5))  # the pipeline passes the whole config
    assert [d.class_name for d in det.detect(frame)] == ["dog", "bicycle", "car"]
