"""Moving-object detector (Yi et al. 2013): the block model against the reference C++, synthetic
movers with a static and a panning camera, walking people in the IST lab, false alarms on 7-Scenes."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from semmap_core import classes
from semmap_core.config import MotionConfig, PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.detectors.motion import BlockModel, MotionDetector
from semmap_core.frame import Frame, Intrinsics
from semmap_core.fusion import fuse
from semmap_core.geometry import iou_xyxy


def frame(i, rgb):
    h, w = rgb.shape[:2]
    return Frame(i, i / 30.0, rgb, np.zeros((h, w), np.float32), Intrinsics(w, h, 585, 585, w / 2, h / 2))


def read_rgb(path):
    bgr = cv2.imread(str(path))
    assert bgr is not None, path
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@pytest.mark.parametrize("case", ["static", "pan"])
def test_block_model_matches_reference(shared, case):
    """Given the reference's homographies and frames, masks agree on >= 99 % of pixels (we get
    all of them) and the model state follows the C++ one step by step."""
    d = np.load(shared / "oracles" / "fastmcd_probmodel.npz")
    frames, hs = d[f"{case}_frames"], d[f"{case}_H"]
    masks, states = d[f"{case}_masks_cpp"], d[f"{case}_model_cpp"]
    model = BlockModel(MotionConfig(), frames[0].shape)
    model.init(frames[0])
    for k in range(len(hs)):
        model.motion_compensate(hs[k].reshape(3, 3))
        mask = model.update(frames[k + 1])
        assert (mask == masks[k]).mean() >= 0.99, f"frame {k + 1}"
        st = model.state()
        np.testing.assert_allclose(st[:, 0], states[k][:, 0], atol=1e-3)  # means
        np.testing.assert_allclose(st[:, 1], states[k][:, 1], rtol=1e-5, atol=1e-3)  # variances
        np.testing.assert_allclose(st[:, 2], states[k][:, 2], atol=1e-5)  # ages
    assert masks.any()  # the oracle has foreground to agree on


def textured(h, w, seed=0):
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (h, w), dtype=np.uint8), (0, 0), 3)
    tex = cv2.normalize(tex, None, 30, 200, cv2.NORM_MINMAX)
    return np.dstack([tex] * 3)


CHECKER = np.where((np.indices((64, 64)) // 8).sum(axis=0) % 2 == 0, 230, 20).astype(np.uint8)[..., None]


@pytest.mark.parametrize("pan", [0, 3])
def test_moving_square(pan):
    """A 64x64 checkerboard moving 6 px per frame over texture, camera still or panning 3 px."""
    big = textured(480 + 10, 640 + 12 * 3 + 10)
    det = build_detectors("motion", PipelineConfig())[0]
    ious = []
    for i in range(12):
        ox = i * pan
        img = big[:480, ox:ox + 640].copy()
        x = 200 + 6 * i
        img[200:264, x:x + 64] = CHECKER
        dets = det.detect(frame(i, img))
        if i == 0:
            assert dets == []  # the first frame only initialises the model
        if i >= 5:  # the apparent model must be older than one frame before anything is foreground
            assert dets, f"frame {i}: no motion box"
            ious.append(iou_xyxy(np.array([[x, 200, x + 64, 264]], float), np.array([d.box for d in dets]))[0].max())
            for d in dets:
                assert d.class_id == classes.MOVING_OBJECT and d.dynamic and d.source == "motion"
                assert 0 < d.score <= 1
    assert np.median(ious) > 0.5, ious
    if pan:
        assert abs(det.klt.H[0, 2] - pan) < 0.5  # current -> previous: x_prev = x + pan


def test_min_area_and_restart():
    """Boxes of at most min_area are dropped (the rest unchanged); a frame index going backwards
    restarts the model."""
    big = textured(480, 640)
    small = MotionDetector(MotionConfig(min_area=0))
    big_only = MotionDetector(MotionConfig(min_area=2000))
    areas = []
    for i in range(12):
        img = big.copy()
        img[200:264, 200 + 6 * i:264 + 6 * i] = CHECKER
        img[100:130, 400 - 4 * i:430 - 4 * i] = CHECKER[:30, :30]  # a 30x30 mover: under 2000 px
        every = small.detect(frame(i, img))
        large = big_only.detect(frame(i, img))
        areas += [d.area for d in every]
        assert [tuple(d.box) for d in large] == [tuple(d.box) for d in every if d.area > 2000]
    assert min(areas) <= 2000 < max(areas)  # both kinds of box occurred
    assert big_only.detect(frame(3, big)) == []  # replay from an earlier frame: a fresh model
    assert big_only.model.age.max() == 1  # re-initialised: one update since the restart


@pytest.fixture(scope="module")
def ist_run(shared):
    """Motion on every IST lab frame, YOLOX on every second frame with people, then fusion."""
    from semmap_core.detectors.yolox import YoloxDetector

    cfg = PipelineConfig().with_value("detectors.yolox.model",
                                      str(shared / "models" / "yolox-nano" / "yolox_nano.onnx"))
    motion = MotionDetector(cfg.detectors.motion)
    yolox = YoloxDetector(cfg.detectors.yolox)
    paths = sorted((shared / "data" / "ist-lab-people" / "images1").glob("images*.jpg"))
    assert len(paths) == 108
    rows = []
    for i, p in enumerate(paths):
        f = frame(i, read_rgb(p))
        mo = motion.detect(f)
        if 26 <= i <= 100 and i % 2 == 0:  # people walk through the lab in frames 26-100
            persons = [d for d in yolox.detect(f) if d.class_id == classes.PERSON]
            rows.append((persons, mo, fuse({"yolox": persons, "motion": mo}, cfg.fusion)))
    return rows


def test_ist_motion_boxes_cover_walking_people(ist_run):
    """Measured: 93 % of the 104 YOLOX person boxes are covered at least half by one motion box."""
    covered = []
    for persons, mo, _ in ist_run:
        for p in persons:
            inter = [max(0, min(p.box[2], m.box[2]) - max(p.box[0], m.box[0]))
                     * max(0, min(p.box[3], m.box[3]) - max(p.box[1], m.box[1])) for m in mo]
            covered.append(max(inter, default=0) / p.area >= 0.5)
    assert len(covered) > 60
    assert np.mean(covered) >= 0.85


def test_ist_fusion_yields_dynamic_persons(ist_run):
    """Measured: 79 % of the 38 frames with people have a fused dynamic person (IoU > 0.3 rule; people
    walking close together merge into one motion blob, which is what keeps this from 100 %)."""
    with_fused = []
    for persons, _mo, fused in ist_run:
        if not persons:
            continue
        f = [d for d in fused if d.source == "fused"]
        with_fused.append(bool(f))
        for d in f:
            assert d.class_id == classes.PERSON and d.dynamic and d.class_scores is not None
        # every person is dynamic anyway: person is in fusion.dynamic_classes
        assert all(d.dynamic for d in fused if d.class_id == classes.PERSON)
    assert np.mean(with_fused) >= 0.7


def test_false_alarms_on_static_kitchen(shared):
    """7-Scenes frames 0-149: a static kitchen, a hand-held moving camera.

    Measured with the defaults (see the report and ``semmap bench detectors``): 59 % of frames
    have at least one motion box, 2.1 boxes per frame, boxes cover 3.4 % of the image on average
    (frames 0-399: 69 %, 1.35, 1.8 %). A homography cannot align a close-range 3D scene (parallax),
    so some false alarms are inherent to the method, as the paper notes; the bound guards against
    regressions such as a drifting exposure compensation, which covered 10 % and more.
    """
    det = MotionDetector(MotionConfig())
    folder = shared / "data" / "7scenes-redkitchen" / "frames"
    n_boxes, area = [], []
    for i in range(150):
        dets = det.detect(frame(i, read_rgb(folder / f"frame-{i:06d}.color.jpg")))
        n_boxes.append(len(dets))
        cover = np.zeros((480, 640), bool)
        for d in dets:
            x0, y0, x1, y1 = d.box.astype(int)
            cover[y0:y1, x0:x1] = True
        area.append(cover.mean())
    assert np.mean(n_boxes) <= 2.5
    assert np.mean(area) <= 0.05
    assert np.mean(np.array(n_boxes) > 0) <= 0.75


def test_set_config_takes_section_or_pipeline_config():
    det = MotionDetector(MotionConfig())
    det.detect(frame(0, textured(96, 128)))
    det.set_config(PipelineConfig().with_value("detectors.motion.min_area", 50.0))
    assert det.cfg.min_area == 50.0 and det.model is not None  # a threshold: the model is kept
    det.set_config(MotionConfig(block_size=8))
    assert det.model is None  # the block size needs a fresh model


@pytest.mark.parametrize("compensate", [False, True])
def test_exposure_step(compensate):
    """A 15 % global brightness step (auto-exposure) on a still scene: without compensation most of
    the image turns foreground; with it (the default) almost nothing does."""
    tex = textured(240, 320)
    det = MotionDetector(MotionConfig(exposure_compensation=compensate))
    for i in range(6):
        det.detect(frame(i, tex))
    darker = cv2.convertScaleAbs(tex, alpha=0.85)
    det.detect(frame(6, darker))
    fg = (det.last_mask > 0).mean()
    if compensate:
        assert fg < 0.01 and det.gain == pytest.approx(0.85, abs=0.02)
    else:
        assert fg > 0.1  # measured 15 %
