"""Unit tests of semmap_core.semantics on small hand-made cases (no other stage involved)."""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import pytest

from semmap_core.classes import MOVING_OBJECT, NUM_CLASSES, class_id
from semmap_core.config import PipelineConfig, SemanticsConfig
from semmap_core.frame import Detection, Frame, Intrinsics
from semmap_core.mapping.labels import RENDER_WIDTH
from semmap_core.mapping.merger import FORGET_STEPS, OverSegmentationMerger
from semmap_core.semantics import (class_similarity, detection_distribution, fuse_class_probs, merge_class_probs,
                                   semantic_state_bytes, top_classes)

CHAIR, BENCH, TV, LAPTOP = (class_id(n) for n in ("chair", "bench", "tv", "laptop"))
TABLE, CUP = class_id("dining table"), class_id("cup")
CFG = SemanticsConfig()


def det(cid: int, score: float = 0.8, box=(0, 0, 10, 10), scores=None) -> Detection:
    return Detection(box=np.array(box, dtype=float), score=score, class_id=cid, source="test",
                     class_scores=None if scores is None else np.asarray(scores, dtype=float))


def confused(peak: int, other: int, p_peak: float = 0.6, p_other: float = 0.3) -> np.ndarray:
    """A detector distribution like the simulator's: peak, some mass on the confusable class."""
    s = np.full(NUM_CLASSES, (1 - p_peak - p_other) / (NUM_CLASSES - 2))
    s[peak], s[other] = p_peak, p_other
    return s


# ---- detection_distribution --------------------------------------------------------------------
def test_distribution_from_scores_is_normalised_and_padded():
    s = np.zeros(80)
    s[CHAIR], s[BENCH] = 0.6, 0.2  # YOLOX-like: 80 independent sigmoid scores
    p = detection_distribution(det(CHAIR, 0.6, scores=s))
    assert p.shape == (NUM_CLASSES,)
    assert p.sum() == pytest.approx(1.0)
    assert p[CHAIR] == pytest.approx(0.75) and p[BENCH] == pytest.approx(0.25)


def test_distribution_fallback_is_peaked_on_class_with_score():
    p = detection_distribution(det(TV, 0.7))
    assert p.sum() == pytest.approx(1.0)
    assert int(np.argmax(p)) == TV and p[TV] == pytest.approx(0.7)
    assert np.allclose(np.delete(p, TV), 0.3 / (NUM_CLASSES - 1))
    # scores all zero or NaN -> the same fallback, never a division by zero
    bad = np.full(NUM_CLASSES, np.nan)
    assert np.allclose(detection_distribution(det(TV, 0.7, scores=bad)), p)
    assert np.allclose(detection_distribution(det(TV, 0.7, scores=np.zeros(NUM_CLASSES))), p)


# ---- eq. 4 ---------------------------------------------------------------------------------------
def test_fuse_follows_eq4_and_counts_gamma():
    p1, g1 = fuse_class_probs(None, 0.0, det(CHAIR, 0.9), CFG)
    assert g1 == 1.0 and np.allclose(p1, detection_distribution(det(CHAIR, 0.9)))
    d2 = det(BENCH, 0.8, scores=confused(BENCH, CHAIR))
    p2, g2 = fuse_class_probs(p1, g1, d2, CFG)
    expect = (1 * p1 + detection_distribution(d2)) / 2
    assert g2 == 2.0 and np.allclose(p2, expect / expect.sum())
    assert p2.sum() == pytest.approx(1.0)
    assert p1[CHAIR] == pytest.approx(0.9)  # input not modified
    # third chair view: gamma weights the past twice as much as the new view
    p3, g3 = fuse_class_probs(p2, g2, det(CHAIR, 0.9), CFG)
    assert g3 == 3.0 and np.allclose(p3, (2 * p2 + p1) / 3)
    assert int(np.argmax(p3)) == CHAIR


def test_fuse_ignores_detections_at_or_below_sigma_low():
    p, g = fuse_class_probs(None, 0.0, det(CHAIR, 0.9), CFG)
    p2, g2 = fuse_class_probs(p, g, det(TV, CFG.sigma_low), CFG)
    assert g2 == g and np.array_equal(p2, p)
    # a first, weak view initialises a provisional distribution with gamma 0 ...
    q, gq = fuse_class_probs(None, 0.0, det(TV, 0.2), CFG)
    assert gq == 0.0 and int(np.argmax(q)) == TV
    # ... that the first real view replaces completely
    q2, gq2 = fuse_class_probs(q, gq, det(CHAIR, 0.9), CFG)
    assert gq2 == 1.0 and np.allclose(q2, detection_distribution(det(CHAIR, 0.9)))


def test_fuse_motion_only_detection_keeps_classes():
    p, g = fuse_class_probs(None, 0.0, det(class_id("person"), 0.9), CFG)
    p2, g2 = fuse_class_probs(p, g, det(MOVING_OBJECT, 0.9), CFG)
    assert g2 == g and np.array_equal(p2, p)


# ---- similarity ----------------------------------------------------------------------------------
def test_similarity_separates_confusions_from_other_classes():
    cfg = CFG
    chair = detection_distribution(det(CHAIR, 0.9))
    assert class_similarity(chair, chair) == pytest.approx(1.0)
    # an object mostly seen as chair (a few confusions), then reported as bench
    obj, g = None, 0.0
    for d in [det(CHAIR, 0.8, scores=confused(CHAIR, BENCH))] * 4 + [det(BENCH, 0.8, scores=confused(BENCH, CHAIR))]:
        obj, g = fuse_class_probs(obj, g, d, cfg)
    bench_report = detection_distribution(det(BENCH, 0.8, scores=confused(BENCH, CHAIR)))
    tv_report = detection_distribution(det(TV, 0.8, scores=confused(TV, LAPTOP)))
    assert class_similarity(obj, bench_report) >= cfg.min_similarity
    assert class_similarity(obj, tv_report) < 0.1
    # unrelated peaked fallbacks are far apart even at low scores (where BC is not)
    a, b = detection_distribution(det(CHAIR, 0.5)), detection_distribution(det(TV, 0.5))
    assert class_similarity(a, b) < 0.05
    bhattacharyya = float(np.sum(np.sqrt(a * b)))
    assert bhattacharyya > 0.5  # why the cosine: BC calls these two "similar"
    assert class_similarity(None, a) == 0.0 and class_similarity(a, np.zeros(NUM_CLASSES)) == 0.0


def test_similarity_is_symmetric_and_bounded():
    rng = np.random.default_rng(0)
    for _ in range(20):
        p, q = rng.random(NUM_CLASSES), rng.random(NUM_CLASSES)
        s = class_similarity(p, q)
        assert 0.0 <= s <= 1.0 and s == pytest.approx(class_similarity(q, p))


# ---- merge of class state ------------------------------------------------------------------------
def test_merge_class_probs_weights_by_gamma():
    pa = detection_distribution(det(CHAIR, 0.9))
    pb = detection_distribution(det(BENCH, 0.9))
    p, g = merge_class_probs(pa, 3.0, pb, 1.0)
    assert g == 4.0 and np.allclose(p, (3 * pa + pb) / 4) and p.sum() == pytest.approx(1.0)
    p0, g0 = merge_class_probs(pa, 0.0, pb, 0.0)
    assert g0 == 0.0 and np.allclose(p0, (pa + pb) / 2)
    assert merge_class_probs(None, 2.0, pb, 1.0)[1] == 3.0
    assert np.allclose(merge_class_probs(None, 2.0, pb, 1.0)[0], pb)
    assert merge_class_probs(None, 0.0, None, 0.0) == (None, 0.0)


def test_top_classes_and_state_bytes():
    p = confused(CHAIR, BENCH, 0.7, 0.2)
    top = top_classes(p, 2)
    assert [n for n, _ in top] == ["chair", "bench"] and top[0][1] == pytest.approx(0.7)
    assert semantic_state_bytes(np.float32, 80) == 324  # the paper's 38 KB / 119 labels ~ 327 B
    assert top_classes(None) == []


def test_config_section_defaults():
    s = PipelineConfig().semantics
    assert (s.sigma_low, s.sigma_high, s.sigma_same, s.sigma_merge) == (0.24, 0.6, 0.9, 10)
    with pytest.raises(Exception):
        PipelineConfig().with_value("semantics.sigma_same", 1.5)


# ---- over-segmentation merge ---------------------------------------------------------------------
INTR = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
VOXEL = 0.05


@dataclass
class Obj:
    id: int
    points: np.ndarray
    class_probs: np.ndarray | None = None
    updates: int = 1
    dynamic: bool = False
    gamma: float | None = None
    position: np.ndarray = field(init=False)
    size: np.ndarray = field(init=False)

    def __post_init__(self):
        lo, hi = self.points.min(0), self.points.max(0)
        self.position, self.size = (lo + hi) / 2, hi - lo


def slab(lo, hi, step=VOXEL) -> np.ndarray:
    """Voxel-centre points filling the box [lo, hi] (map frame = camera frame here)."""
    axes = [np.arange(lo[i], hi[i] + 1e-9, step) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def frame(i=0, depth=None) -> Frame:
    d = np.zeros((480, 640), np.float32) if depth is None else depth
    return Frame(index=i, timestamp=i / 30, rgb=np.zeros((480, 640, 3), np.uint8), depth=d, intrinsics=INTR,
                 world_from_camera=np.eye(4))


def box_of(*objs, pad=10.0) -> tuple:
    pts = np.concatenate([o.points for o in objs])
    u = pts[:, 0] / pts[:, 2] * INTR.fx + INTR.cx
    v = pts[:, 1] / pts[:, 2] * INTR.fy + INTR.cy
    return (u.min() - pad, v.min() - pad, u.max() + pad, v.max() + pad)


def chair_parts(probs=None):
    # seat: 0.45 x 0.05 x 0.45 at 2.0-2.45 m depth; back: standing on the seat's far edge (touching)
    seat = Obj(1, slab((-0.2, 0.2, 2.0), (0.25, 0.25, 2.45)), probs, updates=12)
    back = Obj(2, slab((-0.2, -0.3, 2.45), (0.25, 0.15, 2.5)), probs, updates=5)
    return seat, back


def run(merger, objs, dets, n, depth=None):
    out = []
    for i in range(n):
        out.append(merger.step(objs, dets, frame(i, depth)))
    return out


def test_parts_inside_one_box_merge_after_sigma_merge_frames():
    chair = detection_distribution(det(CHAIR, 0.9))
    seat, back = chair_parts(chair)
    far = Obj(3, slab((1.5, -0.2, 3.0), (1.8, 0.2, 3.3)), chair, updates=50)  # another chair, elsewhere
    box = box_of(seat, back)
    dets = [det(CHAIR, 0.9, box), det(MOVING_OBJECT, 0.9, (0, 0, 640, 480))]  # motion box: never votes
    m = OverSegmentationMerger(CFG, VOXEL)
    res = run(m, [seat, back, far], dets, CFG.sigma_merge + 1)
    assert all(r == [] for r in res[:-1])  # count must exceed sigma_merge (10), i.e. reach 11
    assert res[-1] == [(1, 2)]  # the seat has more updates: it is kept
    assert m.counts == {}  # the dropped object's pairs are forgotten
    # the label image shows both parts; the far chair, outside every box, is not even rendered
    shown = set(np.unique(m.last_label_image).tolist())
    assert {1, 2} <= shown and 3 not in shown
    labels, _ = m.render([seat, back, far], frame())
    assert {1, 2, 3} <= set(np.unique(labels).tolist())


def test_low_score_box_does_not_vote():
    seat, back = chair_parts()
    m = OverSegmentationMerger(CFG, VOXEL)
    res = run(m, [seat, back], [det(CHAIR, CFG.sigma_high, box_of(seat, back))], 20)
    assert all(r == [] for r in res) and m.counts == {}


def test_object_partly_outside_box_is_not_a_member():
    seat, back = chair_parts()
    b = box_of(seat, back)
    box = (b[0], b[1], b[0] + 0.7 * (b[2] - b[0]), b[3])  # cuts ~30 % of both parts off
    m = OverSegmentationMerger(CFG, VOXEL)
    assert run(m, [seat, back], [det(CHAIR, 0.9, box)], 15)[-1] == [] and m.counts == {}


def test_pair_too_far_apart_is_counted_but_not_merged():
    seat = Obj(1, slab((-0.2, 0.0, 2.0), (0.2, 0.2, 2.3)))
    other = Obj(2, slab((-0.2, -0.6, 2.6), (0.2, -0.35, 2.9)))  # 46 cm gap: > 4 voxels (20 cm)
    m = OverSegmentationMerger(CFG, VOXEL)
    res = run(m, [seat, other], [det(CHAIR, 0.9, box_of(seat, other))], 15)
    assert all(r == [] for r in res) and m.counts[(1, 2)] == 15
    # with sigma_dist of 10 voxels (50 cm) they do merge
    m2 = OverSegmentationMerger(CFG.model_copy(update={"merge_distance": 10.0}), VOXEL)
    assert run(m2, [seat, other], [det(CHAIR, 0.9, box_of(seat, other))], 11)[-1] == [(1, 2)]


def test_objects_seen_apart_by_two_detections_of_a_class_are_never_merged():
    # two tables end to end, seen along their length: both inside the near table's box
    table = detection_distribution(det(TABLE, 0.9))
    near = Obj(1, slab((-0.4, 0.2, 2.0), (0.4, 0.25, 2.8)), table, updates=40)
    far = Obj(2, slab((-0.4, 0.1, 2.95), (0.4, 0.15, 3.7)), table, updates=30)  # 16 cm gap: < sigma_dist
    boxes = [det(TABLE, 0.9, box_of(near, far))]
    # a side view: each table in its own box, the boxes apart
    side = [det(TABLE, 0.9, (100, 200, 300, 300)), det(TABLE, 0.9, (310, 200, 500, 300))]
    m = OverSegmentationMerger(CFG, VOXEL)
    for _ in range(CFG.merge_apart):
        m.count_apart([(1, side[0]), (2, side[1])])
    assert m.seen_apart(2, 1)
    res = run(m, [near, far], boxes, CFG.sigma_merge + 5)
    assert m.counts[(1, 2)] == CFG.sigma_merge + 5 and all(r == [] for r in res)
    # seen apart once fewer, or by a table and a chair, or in boxes one inside the other, they merge
    for updated, times in (([(1, side[0]), (2, side[1])], CFG.merge_apart - 1),
                           ([(1, side[0]), (2, det(CHAIR, 0.9, (310, 200, 500, 300)))], CFG.merge_apart),
                           ([(1, side[0]), (2, det(TABLE, 0.9, (150, 220, 250, 290)))], CFG.merge_apart)):
        m2 = OverSegmentationMerger(CFG, VOXEL)
        for _ in range(times):
            m2.count_apart(updated)
        assert not m2.seen_apart(1, 2)
        assert run(m2, [near, far], boxes, CFG.sigma_merge + 1)[-1] == [(1, 2)]


def test_depth_order_hidden_object_is_not_rendered():
    front = Obj(1, slab((-0.5, -0.5, 1.5), (0.5, 0.5, 1.55)))  # a wall-like board in front
    hidden = Obj(2, slab((-0.1, -0.1, 2.5), (0.1, 0.1, 2.7)))  # entirely behind it
    m = OverSegmentationMerger(CFG, VOXEL)
    labels, _ = m.render([front, hidden], frame())
    assert 1 in labels and 2 not in labels
    # measured depth nearer than an object (something unmapped in front) hides it too
    depth = np.full((480, 640), 1.0, np.float32)
    labels2, _ = m.render([hidden], frame(depth=depth))
    assert (labels2 == -1).all()
    labels3, _ = m.render([hidden], frame(depth=np.full((480, 640), 2.6, np.float32)))
    assert 2 in labels3


def test_class_check_keeps_cup_off_the_table():
    table_p = detection_distribution(det(TABLE, 0.9))
    cup_p = detection_distribution(det(CUP, 0.9))
    table = Obj(1, slab((-0.5, 0.3, 2.0), (0.5, 0.35, 2.8)), table_p, updates=30)
    legs = Obj(2, slab((-0.5, 0.4, 2.0), (-0.45, 0.8, 2.05)), table_p, updates=3)  # touching piece
    cup = Obj(3, slab((0.0, 0.2, 2.3), (0.05, 0.25, 2.35)), cup_p, updates=20)  # on the table
    dets = [det(TABLE, 0.9, box_of(table, legs, cup))]
    m = OverSegmentationMerger(CFG, VOXEL)
    assert run(m, [table, legs, cup], dets, 11)[-1] == [(1, 2)]
    m_nocheck = OverSegmentationMerger(CFG.model_copy(update={"merge_class_check": False}), VOXEL)
    merged = run(m_nocheck, [table, legs, cup], dets, 11)[-1]
    assert (1, 3) in merged  # what the check prevents


def test_chained_pairs_give_applicable_order_and_dynamic_objects_never_merge():
    a = Obj(1, slab((-0.3, 0.0, 2.0), (-0.1, 0.2, 2.2)), updates=1)
    b = Obj(2, slab((-0.05, 0.0, 2.0), (0.05, 0.2, 2.2)), updates=9)
    c = Obj(3, slab((0.1, 0.0, 2.0), (0.3, 0.2, 2.2)), updates=4)
    person = Obj(4, slab((0.35, 0.0, 2.0), (0.4, 0.2, 2.2)), dynamic=True, updates=99)
    m = OverSegmentationMerger(CFG, VOXEL)
    merges = run(m, [a, b, c, person], [det(CHAIR, 0.9, box_of(a, b, c, person))], 11)[-1]
    assert len(merges) == 2 and all(4 not in p for p in merges)
    dropped = set()
    for keep, drop in merges:
        assert keep not in dropped and drop not in dropped
        dropped.add(drop)
    assert dropped == {1, 3}  # b (most updates) survives


def test_merger_forgets_deleted_objects_and_deep_copies():
    seat, back = chair_parts()
    m = OverSegmentationMerger(CFG, VOXEL)
    run(m, [seat, back], [det(CHAIR, 0.9, box_of(seat, back))], 5)
    snap = copy.deepcopy(m)
    assert m.counts == {(1, 2): 5}
    for _ in range(FORGET_STEPS):  # back out of view for a while: the count is kept
        m.step([seat], [], frame())
    assert m.counts == {(1, 2): 5}
    m.step([seat], [], frame())  # ... and forgotten once the object has been absent too long
    assert m.counts == {} and snap.counts == {(1, 2): 5}


def test_no_pose_or_disabled_gives_nothing():
    seat, back = chair_parts()
    f = frame()
    f.world_from_camera = None
    m = OverSegmentationMerger(CFG, VOXEL)
    assert m.step([seat, back], [det(CHAIR, 0.9, box_of(seat, back))], f) == []
    off = OverSegmentationMerger(CFG.model_copy(update={"merge_enabled": False, "sigma_merge": 0}), VOXEL)
    assert off.step([seat, back], [det(CHAIR, 0.9, box_of(seat, back))], frame()) == []


def test_label_image_is_reduced_and_nothing_rendered_without_a_possible_pair():
    seat, back = chair_parts()
    m = OverSegmentationMerger(CFG, VOXEL)
    labels, k = m.render([seat, back], frame())
    assert labels.shape == (480 // k, 640 // k) and labels.shape[1] <= RENDER_WIDTH and k == 8
    # two chairs 1 m apart, one box around each: no box can hold a pair -> nothing is rendered
    other = Obj(3, seat.points + np.array([1.0, 0.0, 0.0]))
    dets = [det(CHAIR, 0.9, box_of(seat)), det(CHAIR, 0.9, box_of(other))]
    assert m.pairs_in_boxes([seat, other], dets, frame()) == set() and m.last_label_image is None
    assert m.pairs_in_boxes([seat, back], [det(CHAIR, 0.9, box_of(seat, back))], frame()) == {(1, 2)}
    assert m.last_label_image is not None


def test_box_margin_tolerates_a_slightly_tight_box():
    seat, back = chair_parts()
    b = box_of(seat, back, pad=0.0)
    cut = 0.07 * (b[2] - b[0])  # the box misses ~7 % of both parts' width on the right
    tight = (b[0], b[1], b[2] - cut, b[3])
    m = OverSegmentationMerger(CFG, VOXEL)  # default box_margin 0.05
    assert m.pairs_in_boxes([seat, back], [det(CHAIR, 0.9, tight)], frame()) == {(1, 2)}
    exact = OverSegmentationMerger(CFG.model_copy(update={"box_margin": 0.0}), VOXEL)  # the paper's eq. 7
    assert exact.pairs_in_boxes([seat, back], [det(CHAIR, 0.9, tight)], frame()) == set()


def test_merge_similarity_needs_both_classes_close_to_the_box():
    chair = detection_distribution(det(CHAIR, 0.9))
    bench = detection_distribution(det(BENCH, 0.9, scores=confused(BENCH, CHAIR, 0.7, 0.2)))
    sim = class_similarity(chair, bench)
    assert 0.25 < sim < 0.5  # similar enough to associate (min_similarity), not to merge
    seat, back = chair_parts(chair)
    back.class_probs = bench
    box = det(CHAIR, 0.9, box_of(seat, back))
    assert OverSegmentationMerger(CFG, VOXEL).pairs_in_boxes([seat, back], [box], frame()) == set()
    loose = OverSegmentationMerger(CFG.model_copy(update={"merge_similarity": 0.25}), VOXEL)
    assert loose.pairs_in_boxes([seat, back], [box], frame()) == {(1, 2)}


def test_weak_dissimilar_piece_pairs_only_with_a_strong_similar_object():
    chair = detection_distribution(det(CHAIR, 0.9))
    plant = detection_distribution(det(class_id("potted plant"), 0.9))
    seat, back = chair_parts(chair)
    seat.gamma, back.class_probs, back.gamma = 40.0, plant, 3.0  # the back: a few wrong views
    box = det(CHAIR, 0.9, box_of(seat, back))
    off = OverSegmentationMerger(CFG.model_copy(update={"merge_weak_fraction": 0.0}), VOXEL)
    assert off.pairs_in_boxes([seat, back], [box], frame()) == set()
    # seat and back touch but their boxes do not overlap: no pair under the default IoU gate
    assert OverSegmentationMerger(CFG, VOXEL).pairs_in_boxes([seat, back], [box], frame()) == set()
    m = OverSegmentationMerger(CFG.model_copy(update={"merge_weak_fraction": 0.25, "merge_weak_iou": 0.0}), VOXEL)
    assert m.pairs_in_boxes([seat, back], [box], frame()) == {(1, 2)}
    back.gamma = 30.0  # seen as a plant about as often as the chair as a chair: a separate object
    assert m.pairs_in_boxes([seat, back], [box], frame()) == set()


def test_weak_object_pairs_only_with_the_similar_object_whose_box_it_overlaps():
    # A table, a "chair" object made of its front (a few chair boxes whose winning cluster was the
    # table) and a cup standing on its top: both weak next to the table, only the chair overlaps it.
    table_p = detection_distribution(det(TABLE, 0.9))
    table = Obj(1, slab((-0.5, 0.0, 2.2), (0.5, 0.3, 2.8)), table_p, gamma=40.0)
    dup = Obj(2, slab((-0.4, 0.0, 2.1), (0.4, 0.3, 2.6)), detection_distribution(det(CHAIR, 0.9)), gamma=3.0)
    cup = Obj(3, slab((0.0, -0.12, 2.3), (0.1, -0.05, 2.4)), detection_distribution(det(CUP, 0.9)), gamma=3.0)
    box = det(TABLE, 0.9, box_of(table, dup, cup))
    objs = [table, dup, cup]
    assert OverSegmentationMerger(CFG, VOXEL).pairs_in_boxes(objs, [box], frame()) == {(1, 2)}
    any_overlap = OverSegmentationMerger(CFG.model_copy(update={"merge_weak_iou": 0.0}), VOXEL)
    assert any_overlap.pairs_in_boxes(objs, [box], frame()) == {(1, 2), (1, 3)}
    dup.gamma = 20.0  # as strong as half the table's evidence: not weak, a separate object
    assert OverSegmentationMerger(CFG, VOXEL).pairs_in_boxes(objs, [box], frame()) == set()


def test_weak_piece_inside_a_similar_objects_box_pairs_unless_that_object_is_support_furniture():
    # A chair object (seat and back) and the top of its back mapped apart from a few "plant" boxes
    # (seen over a table): the piece lies inside the chair's 3D box, at an IoU of ~0.02.
    chair_p = detection_distribution(det(CHAIR, 0.9))
    chair = Obj(1, np.concatenate([slab((-0.2, 0.2, 2.0), (0.25, 0.25, 2.45)),
                                   slab((-0.2, -0.5, 2.45), (0.25, 0.15, 2.5))]), chair_p, gamma=40.0)
    plant_p = detection_distribution(det(class_id("potted plant"), 0.9))
    piece = Obj(2, slab((-0.15, -0.5, 2.45), (0.2, -0.35, 2.5)), plant_p, gamma=3.0)
    objs = [chair, piece]
    box = det(CHAIR, 0.9, box_of(chair, piece))
    assert OverSegmentationMerger(CFG, VOXEL).pairs_in_boxes(objs, [box], frame()) == {(1, 2)}
    iou_only = OverSegmentationMerger(CFG.model_copy(update={"merge_weak_inside": 0.0}), VOXEL)
    assert iou_only.pairs_in_boxes(objs, [box], frame()) == set()
    # the same shapes as a table and a cup standing in its box: things stand on a table
    chair.class_probs = detection_distribution(det(TABLE, 0.9))
    piece.class_probs = detection_distribution(det(CUP, 0.9))
    assert OverSegmentationMerger(CFG, VOXEL).pairs_in_boxes(objs, [det(TABLE, 0.9, box.box)], frame()) == set()


def test_distance_check_follows_replaced_points():
    seat = Obj(1, slab((-0.2, 0.0, 2.0), (0.2, 0.2, 2.3)))
    other = Obj(2, slab((-0.2, -0.6, 2.6), (0.2, -0.35, 2.9)))  # too far apart (46 cm)
    dets = [det(CHAIR, 0.9, box_of(seat, other, pad=40.0))]
    m = OverSegmentationMerger(CFG, VOXEL)
    assert all(r == [] for r in run(m, [seat, other], dets, 12))
    # the map replaces an object's points array when it grows: the cached answer must not stick
    other.points = np.concatenate([other.points, slab((-0.2, -0.3, 2.3), (0.2, -0.05, 2.6))])
    assert m.step([seat, other], dets, frame(12)) == [(1, 2)]


def test_class_similarity_of_strided_vectors_equals_the_norm_form():
    # the norms are np.linalg.norm's arithmetic also for a strided view (which it flattens first)
    rng = np.random.default_rng(8)
    m = rng.uniform(0, 1, (NUM_CLASSES, 3))
    p, q = m[:, 0], m[:, 2]
    want = float(np.clip(np.dot(p, q) / (np.linalg.norm(p) * np.linalg.norm(q)), 0.0, 1.0))
    assert class_similarity(p, q) == want
