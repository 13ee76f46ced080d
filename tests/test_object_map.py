"""Object map (paper section 4) on hand-made segments and synthetic depth images."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.classes import MOVING_OBJECT, class_id
from semmap_core.config import PipelineConfig
from semmap_core.frame import NO_TRACK, Detection, Frame, Intrinsics, Segment
from semmap_core.geometry import invert_pose, transform_points
from semmap_core.mapping import ObjectMap
from semmap_core.mapping.expectation import FrustumRays
from semmap_core.mapping.expectation import expect as expect_objects
from semmap_core.mapping.store import FrameView
from semmap_core.mapping.update import create, to_map

INTR = Intrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
CHAIR = class_id("chair")
PERSON = class_id("person")
TV = class_id("tv")


def cfg(**assoc) -> PipelineConfig:
    c = PipelineConfig()
    c.semantics.merge_enabled = False
    c.persistence.confirm_updates = 3  # these hand-made sequences confirm objects after 3 views
    for k, v in assoc.items():
        sec, key = k.split("__")
        setattr(getattr(c, sec), key, v)
    return c


def pose(pos=(0.0, 0.0, 0.0), yaw=0.0) -> np.ndarray:
    """world_from_camera for a camera at pos looking along world +z rotated by yaw about world y."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    T[:3, 3] = pos
    return T


def frame(i, t, T=None, depth=4.0) -> Frame:
    d = np.full((INTR.height, INTR.width), depth, np.float32)
    return Frame(i, t, np.zeros((INTR.height, INTR.width, 3), np.uint8), d, INTR,
                 world_from_camera=pose() if T is None else T)


def seg(center_world, size, cls=CHAIR, T=None, dynamic=False, track=NO_TRACK, n=5) -> Segment:
    """A segment (camera frame) of a box of ``size`` at ``center_world``, given by a grid of points."""
    T = pose() if T is None else T
    g = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pw = np.asarray(center_world) + g * np.asarray(size)
    pc = transform_points(invert_pose(T), pw)
    c = transform_points(invert_pose(T), np.asarray(center_world, float)[None])[0]
    det = Detection(np.array([10.0, 10.0, 50.0, 50.0]), 0.9, cls, "sim", dynamic=dynamic, track_id=track)
    return Segment(det, c, pc.min(0), pc.max(0), pc.astype(np.float32))


def run(m, frames_segs):
    out = []
    for f, segs in frames_segs:
        out.append(m.update(segs, f))
    return out


def test_static_weighted_mean_and_size():
    m = ObjectMap(cfg(association__box_rule="mean"))  # the paper's rule
    positions = [(0.0, 0.0, 3.0), (0.1, 0.0, 3.0), (0.2, 0.0, 3.0), (0.3, 0.0, 3.0)]
    sizes = [0.5, 0.6, 0.7, 0.8]
    for i, (p, s) in enumerate(zip(positions, sizes)):
        objs, _ = m.update([seg(p, (s, s, s))], frame(i, i * 0.1))
    assert len(objs) == 1
    o = objs[0]
    # weighted mean with weight = prior updates equals the running mean
    np.testing.assert_allclose(o.position, np.mean(positions, axis=0), atol=1e-9)
    np.testing.assert_allclose(o.size, [np.mean(sizes)] * 3, atol=1e-6)
    assert o.updates == 4 and not o.dynamic and o.associated and o.expected
    assert o.first_seen == 0.0 and o.last_seen == pytest.approx(0.3)
    mo = m.get(o.id)
    assert len(mo.points) > 0 and mo.class_probs is not None and mo.gamma > 0


def test_dynamic_position_set_and_trajectory():
    m = ObjectMap(cfg())
    xs = [0.0, 0.2, 0.4, 0.6, 0.8]
    for i, x in enumerate(xs):
        objs, _ = m.update([seg((x, 0, 3), (0.5, 1.7, 0.4), cls=PERSON, dynamic=True)], frame(i, i * 0.1))
    o = objs[0]
    assert o.dynamic and o.class_id == PERSON
    np.testing.assert_allclose(o.position, (0.8, 0, 3), atol=1e-9)
    assert o.trajectory.shape == (5, 4)
    np.testing.assert_allclose(o.trajectory[:, 1], xs, atol=1e-9)
    np.testing.assert_allclose(o.trajectory[:, 0], [0, 0.1, 0.2, 0.3, 0.4])


def test_missing_pose_and_nan_pose_are_counted_skips():
    m = ObjectMap(cfg())
    for i in range(3):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i * 0.1))
    before = [(o.id, o.persistence, o.updates) for o in m.objects()]
    f = frame(3, 0.3)
    f.world_from_camera = None
    objs, deleted = m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], f)
    bad = np.full((4, 4), np.nan)
    objs2, _ = m.update([], frame(4, 0.4, T=bad))
    assert [(o.id, o.persistence, o.updates) for o in objs2] == before and deleted == []
    assert [s.frame for s in m.skipped] == [3, 4]
    assert "pose" in m.skipped[0].reason and m.frames == 3


def test_expected_but_missed_is_deleted_with_time_and_frame():
    m = ObjectMap(cfg())
    for i in range(5):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 15))
    oid = m.objects()[0].id
    deleted = []
    i = 5
    while not deleted and i < 2000:
        # depth 4 m behind the object's place: the place is seen empty
        objs, deleted = m.update([], frame(i, i / 15))
        if not deleted:
            assert objs[0].expected and not objs[0].associated
        i += 1
    assert deleted and deleted[0].object.id == oid
    assert deleted[0].frame == i - 1 and deleted[0].time == pytest.approx((i - 1) / 15)
    assert deleted[0].object.persistence < m.cfg.persistence.delete_below
    assert m.objects() == []


def test_unexpected_static_untouched_out_of_view_and_occluded():
    c = cfg()
    m = ObjectMap(c)
    for i in range(5):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 15))
    p0 = m.objects()[0].persistence
    # looking away (yaw 180 deg): not expected, not touched for a long time
    for i in range(5, 200):
        objs, deleted = m.update([], frame(i, i / 15, T=pose(yaw=np.pi)))
        assert not deleted and not objs[0].expected
    # occluded: depth 1.5 m at the projection, nearer than the object's near side (2.75 m) by > 0.3 m
    for i in range(200, 400):
        objs, deleted = m.update([], frame(i, i / 15, depth=1.5))
        assert not deleted and not objs[0].expected
    # beyond the expectation range
    for i in range(400, 450):
        objs, deleted = m.update([], frame(i, i / 15, T=pose((0, 0, -3))))
        assert not deleted and not objs[0].expected
    assert objs[0].persistence == p0
    # the object's own front face at the projection (depth 2.75 m) is not an occluder
    objs, _ = m.update([], frame(450, 30.0, depth=2.76))
    assert objs[0].expected


def test_not_expected_when_mostly_outside_image():
    m = ObjectMap(cfg())
    # a 2 m wide object at 3 m whose centre projects 5 px inside the right image border: its
    # projected box spans u = 118..198 px, 52 % of it inside the 160 px image
    x = (INTR.width - 5 - INTR.cx) / INTR.fx * 3.0
    for i in range(3):
        m.update([seg((x, 0, 3), (2.0, 0.5, 0.5))], frame(i, i / 15))
    objs, _ = m.update([], frame(3, 0.2))
    assert objs[0].expected
    m.cfg.association.min_visible_fraction = 0.6
    objs, _ = m.update([], frame(3, 0.2))
    assert not objs[0].expected
    m.cfg.association.min_visible_fraction = 0.0
    objs, _ = m.update([], frame(4, 0.3))
    assert objs[0].expected


def test_association_track_id_then_class_rules():
    strict = ObjectMap(cfg())
    for i in range(3):
        strict.update([seg((0, 0, 3), (0.5, 0.9, 0.5), cls=CHAIR, track=7)], frame(i, i / 15))
    # default: the tracking id associates only a compatible class
    strict.update([seg((0.3, 0, 3), (0.5, 0.9, 0.5), cls=TV, track=7)], frame(3, 0.2))
    assert len(strict) == 2
    m = ObjectMap(cfg(association__track_class_check=False))
    for i in range(3):
        m.update([seg((0, 0, 3), (0.5, 0.9, 0.5), cls=CHAIR, track=7)], frame(i, i / 15))
    (chair,) = m.objects()
    # the paper's step 1: tracking id wins even for another class, within max_distance
    objs, _ = m.update([seg((0.3, 0, 3), (0.5, 0.9, 0.5), cls=TV, track=7)], frame(3, 0.2))
    # ... and one confused frame does not relabel it: the class is the fused distribution's arg-max
    assert len(objs) == 1 and objs[0].class_id == CHAIR and objs[0].updates == 4
    for i in range(4, 8):
        objs, _ = m.update([seg((0.3, 0, 3), (0.5, 0.9, 0.5), cls=TV, track=7)], frame(i, i / 15))
    assert len(objs) == 1 and objs[0].class_id == TV
    # same tracking id but beyond max_distance: not associated -> new object
    objs, _ = m.update([seg((1.5, 0, 3), (0.5, 0.9, 0.5), cls=TV, track=7)], frame(8, 0.6))
    assert len(m) == 2
    m2 = ObjectMap(cfg())
    for i in range(3):
        m2.update([seg((0, 0, 3), (0.5, 0.9, 0.5), cls=CHAIR)], frame(i, i / 15))
    # class differs, no track: new object; same base class but dynamic: compatible
    m2.update([seg((0.1, 0, 3), (0.5, 0.9, 0.5), cls=TV)], frame(3, 0.2))
    assert len(m2) == 2
    m2.update([seg((0.05, 0, 3), (0.5, 0.9, 0.5), cls=CHAIR, dynamic=True)], frame(4, 0.27))
    chair = [o for o in m2.objects() if o.class_id == CHAIR][0]
    assert chair.dynamic and chair.updates == 4
    np.testing.assert_allclose(chair.position, (0.05, 0, 3), atol=1e-9)


def _with_piece(s: Segment, offset) -> Segment:
    """``s`` plus a copy of its points shifted by ``offset`` (camera frame): a neighbour's piece."""
    pts = np.concatenate([s.points, s.points + np.asarray(offset, np.float32)])
    return Segment(s.detection, pts.mean(0), pts.min(0), pts.max(0), pts)


def test_a_static_object_seen_moving_once_keeps_its_evidence_where_it_stands():
    """A motion false alarm fused with a chair's box makes the chair dynamic for one frame; back
    static in its place, the voxels of its earlier detections still outweigh one segment that
    carries a neighbour's piece. A chair that did move starts its evidence afresh where it stops."""
    def chair_then(moves):
        m = ObjectMap(cfg())
        for i in range(8):
            m.update([seg((0, 0, 3), (0.5, 0.9, 0.5))], frame(i, i / 15))
        for k, x in enumerate(moves):  # dynamic detections along the way
            m.update([seg((x, 0, 3), (0.5, 0.9, 0.5), dynamic=True)], frame(8 + k, (8 + k) / 15))
        x = moves[-1]
        i = 8 + len(moves)
        m.update([_with_piece(seg((x, 0, 3), (0.5, 0.9, 0.5)), (0.8, 0, 0))], frame(i, i / 15))
        (o,) = [o for o in m.objects() if o.class_id == CHAIR]
        return o

    stayed = chair_then([0.0])
    assert not stayed.dynamic
    np.testing.assert_allclose(stayed.position, (0, 0, 3), atol=0.06)  # not pulled towards the piece
    assert stayed.size[0] < 0.7
    moved = chair_then([0.5, 1.0, 1.5, 2.0])
    assert not moved.dynamic
    assert moved.position[0] > 2.2 and moved.size[0] > 1.1  # the old voxels at x = 0 are gone: one detection's box


def test_motion_only_box_keeps_the_class_of_a_moving_object():
    m = ObjectMap(cfg())
    for i in range(3):
        m.update([seg((0, 0, 3), (0.5, 1.7, 0.4), cls=PERSON, dynamic=True)], frame(i, i / 15))
    objs, _ = m.update([seg((0.1, 0, 3), (0.5, 1.7, 0.4), cls=MOVING_OBJECT, dynamic=True)], frame(3, 0.2))
    assert len(m) == 1 and objs[0].class_id == PERSON and objs[0].updates == 4


def test_min_iou_and_best_iou_one_to_one():
    # (duplicate_inside off: the tiny object made below lies inside the first one's box, and that
    # rule would then merge it into it, see test_a_piece_inside_an_objects_box_is_a_duplicate...)
    m = ObjectMap(cfg(association__box_rule="mean", association__duplicate_inside=0.0))
    for i in range(3):
        m.update([seg((0, 0, 3), (0.4, 0.4, 0.4)), seg((0.6, 0, 3), (1.0, 1.0, 1.0))], frame(i, i / 15))
    a, b = sorted(m.objects(), key=lambda o: o.position[0])
    # both detections are within 1 m of both objects: best IoU decides, one to one
    objs, _ = m.update([seg((0.35, 0, 3), (1.0, 1.0, 1.0)), seg((0.3, 0, 3), (0.4, 0.4, 0.4))], frame(3, 0.2))
    assert len(objs) == 2
    a2, b2 = m.get(a.id), m.get(b.id)
    assert a2.updates == 4 and b2.updates == 4
    assert a2.size[0] == pytest.approx(0.4, abs=1e-6) and b2.size[0] == pytest.approx(1.0, abs=1e-6)
    # IoU of sizes below min_iou: a tiny detection makes a new object
    m.cfg.association.min_iou = 0.5
    m.update([seg((0.0, 0, 3), (0.1, 0.1, 0.1))], frame(4, 0.27))
    assert len(m) == 3


def test_unexpected_dynamic_object_predicted_out_of_the_map():
    m = ObjectMap(cfg())
    for i in range(10):
        m.update([seg((0, 0, 3), (0.5, 1.7, 0.4), cls=PERSON, dynamic=True)], frame(i, i / 15))
    deleted, i = [], 10
    while not deleted:
        objs, deleted = m.update([], frame(i, i / 15, T=pose(yaw=np.pi)))
        i += 1
    # rate 1.5 /s: a person out of view is gone well within 2 s
    assert (i - 10) / 15 < 2.0 and deleted[0].object.dynamic


def test_tentative_object_not_reported_and_dropped():
    m = ObjectMap(cfg())
    objs, _ = m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(0, 0.0))
    assert objs == [] and len(m) == 1  # one detection: tentative, not reported
    objs, deleted = m.update([], frame(1, 0.07))
    objs, deleted = m.update([], frame(2, 0.13))
    assert len(m) == 0 and deleted == []  # never reported, so not reported as deleted


def test_grid_expectation_equals_brute_force():
    rng = np.random.default_rng(3)
    c = cfg(association__min_expected_area=0.0)
    m = ObjectMap(c)
    P = rng.uniform(-10, 10, (1500, 3))
    for k, p in enumerate(P):
        create(m.store, c, to_map(seg(p, (0.3, 0.3, 0.3)), np.eye(4), c.segmentation.voxel_size), 0.0)
    for trial in range(5):
        T = pose(rng.uniform(-5, 5, 3), rng.uniform(-np.pi, np.pi))
        f = frame(trial, 1.0, T=T, depth=0.0)
        f.depth[:] = 100.0  # nothing occludes
        exp = expect_objects(m.store, c, FrameView(f, T, 1.0), FrustumRays()).expected
        # brute force over every object
        brute = []
        for o in m.store.objects.values():
            pc = transform_points(invert_pose(T), o.position[None])[0]
            if pc[2] <= 0 or np.linalg.norm(pc) > c.association.expectation_range:
                continue
            u = pc[0] / pc[2] * INTR.fx + INTR.cx
            v = pc[1] / pc[2] * INTR.fy + INTR.cy
            cu = []
            for s in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T:
                q = transform_points(invert_pose(T), (o.position + s * o.size / 2)[None])[0]
                z = max(q[2], 1e-3)
                cu.append((q[0] / z * INTR.fx + INTR.cx, q[1] / z * INTR.fy + INTR.cy))
            cu = np.array(cu)
            area = np.ptp(cu[:, 0]) * np.ptp(cu[:, 1])
            ins = (np.clip(cu[:, 0].max(), 0, INTR.width) - np.clip(cu[:, 0].min(), 0, INTR.width)) * \
                  (np.clip(cu[:, 1].max(), 0, INTR.height) - np.clip(cu[:, 1].min(), 0, INTR.height))
            if 0 <= u < INTR.width and 0 <= v < INTR.height and ins / area >= 0.5:
                brute.append(o.id)
        assert sorted(exp) == sorted(brute) and len(brute) > 0


def test_merge_combines_state():
    m = ObjectMap(cfg(association__box_rule="mean"))
    for i in range(3):
        m.update([seg((0, 0, 3), (0.4, 0.4, 0.4), track=1), seg((0.6, 0, 3), (0.4, 0.4, 0.4), track=2)],
                 frame(i, i / 15))
    a, b = sorted(m.objects(), key=lambda o: o.position[0])
    na, nb = len(m.get(a.id).points), len(m.get(b.id).points)
    m.merge(a.id, b.id)
    assert len(m) == 1
    o = m.get(a.id)
    assert o.updates == 6
    np.testing.assert_allclose(o.size, [1.0, 0.4, 0.4], atol=1e-6)
    np.testing.assert_allclose(o.position, [0.3, 0, 3], atol=1e-6)
    assert na <= len(o.points) <= na + nb
    assert [v.id for v in m.objects()] == [a.id]
    # the dropped object's track now leads to the kept one
    m.update([seg((0.5, 0, 3), (1.0, 0.4, 0.4), track=2)], frame(3, 0.2))
    assert m.get(a.id).updates == 7


def test_deepcopy_is_independent():
    import copy

    m = ObjectMap(cfg())
    for i in range(3):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 15))
    snap = copy.deepcopy(m)
    m.update([seg((0.2, 0, 3), (0.5, 0.5, 0.5))], frame(3, 0.2))
    assert snap.objects()[0].updates == 3 and m.objects()[0].updates == 4


def test_evidence_box_ignores_what_only_some_views_contain():
    """box_rule 'evidence': a floor patch in 3 of 10 detections does not stretch the box."""
    m = ObjectMap(cfg(association__evidence_fraction=0.5))
    rng = np.random.default_rng(0)
    for i in range(10):
        s = seg((0, 0, 3), (0.5, 0.5, 0.5), n=8)
        if i % 3 == 0:  # plus a 1 m patch of "floor" below and in front of it
            floor = np.stack([rng.uniform(-0.5, 0.5, 200), np.full(200, 0.3), rng.uniform(2.0, 3.0, 200)], 1)
            s.points = np.vstack([s.points, floor]).astype(np.float32)
            s.center = s.points.mean(0)
        objs, _ = m.update([s], frame(i, i / 15))
    o = objs[0]
    # the box of the seen voxels (5 cm grid): 0.5 m object -> 0.55-0.6 m, centred within a voxel
    assert np.all(o.size < 0.65) and np.all(o.size >= 0.5)
    np.testing.assert_allclose(o.position, (0, 0, 3), atol=0.05)
    paper = ObjectMap(cfg(association__box_rule="mean"))
    for i in range(10):
        s = seg((0, 0, 3), (0.5, 0.5, 0.5), n=8)
        if i % 3 == 0:
            floor = np.stack([rng.uniform(-0.5, 0.5, 200), np.full(200, 0.3), rng.uniform(2.0, 3.0, 200)], 1)
            s.points = np.vstack([s.points, floor]).astype(np.float32)
            s.center = s.points.mean(0)
        pobjs, _ = paper.update([s], frame(i, i / 15))
    assert np.linalg.norm(pobjs[0].position - (0, 0, 3)) > np.linalg.norm(o.position - (0, 0, 3))
    assert len(m.get(o.id).points) > 0


def test_evidence_box_keeps_the_footprint_group_seen_most():
    """A chair's segments hold part of the chair beside it (both touch a table) in 4 of 10 views:
    with the floor known, the box is the chair's own footprint; without footprint groups (or for
    a table, whose legs and top ends stand apart) it spans both."""
    floor = (np.array([0.0, 1.0, 0.0]), 0.5)  # camera frame = map frame here: y down, floor 0.5 m below

    def fit(cls, link):
        m = ObjectMap(cfg(association__evidence_link=link))
        for i in range(10):
            s = seg((0, 0.1, 3), (0.45, 0.8, 0.45), cls=cls, n=8)
            if i % 5 < 2:  # the neighbour's near half, 0.8 m away
                extra = seg((0.7, 0.1, 3), (0.25, 0.8, 0.45), cls=cls, n=8).points
                s.points = np.vstack([s.points, extra]).astype(np.float32)
                s.box_max = s.points.max(0)
                s.center = s.points.mean(0)
            objs, _ = m.update([s], frame(i, i / 15), floor=floor)
        return objs[0]

    own = fit(CHAIR, 0.2)
    assert own.size[0] < 0.6 and abs(own.position[0]) < 0.05
    assert fit(CHAIR, 0.0).size[0] > 0.9
    assert fit(class_id("dining table"), 0.2).size[0] > 0.9


def test_a_detection_that_only_shows_part_of_another_object_starts_none():
    """A plant's box behind a chair holds the top of the chair's back, and eq. 1 picks it: a
    segment inside the reported chair that fills the plant's box poorly (box_fit 0.3) starts no
    object; one that fills its box (a plant that the chair's box took in) does, and so does the
    poor one with the rule off."""
    plant = class_id("potted plant")

    def plants(fit, share):
        m = ObjectMap(cfg(association__explained_by_map=share))
        for i in range(5):
            m.update([seg((0, 0.1, 3), (0.5, 0.9, 0.5), n=11)], frame(i, i / 15))
        for i in range(5, 10):
            back = seg((0, -0.25, 2.8), (0.4, 0.2, 0.1), cls=plant)  # inside the chair's box, on its voxels
            back.box_fit = fit
            objs, _ = m.update([back], frame(i, i / 15))
        return [o for o in objs if o.class_id == plant]

    assert plants(0.3, 0.8) == []
    assert len(plants(0.9, 0.8)) == 1
    assert len(plants(0.3, 0.0)) == 1


def test_a_detection_of_a_hidden_object_whose_segment_is_the_occluder_starts_none():
    """A plant mapped 4 m away, then hidden behind something 2 m away: its detector box (the
    plant's projected box) segments to the occluder, which starts no object, and the plant is
    neither moved nor missed. A box much larger than the plant's (a second object in front,
    nearer so larger) still starts one."""
    plant = class_id("potted plant")
    x = 100.0 * 0.5 / 3.8  # the plant's half-width in pixels at its near side (f = 100)
    plant_box = np.array([80 - x, 60 - x, 80 + x, 60 + x])

    def run_with(box, dynamic=False):
        m = ObjectMap(cfg(association__behind_occluder=True))
        for i in range(5):
            s = seg((0, 0, 4), (1.0, 1.0, 0.4), cls=plant, n=11)
            s.detection.box = plant_box.copy()
            m.update([s], frame(i, i / 15, depth=3.8))
        p0 = m.objects()[0]
        for i in range(5, 10):
            front = seg((0, 0, 2.0), (0.4, 0.2, 0.1), cls=plant, dynamic=dynamic)  # eq. 1 took the occluder
            front.detection.box = np.asarray(box, float)
            objs, _ = m.update([front], frame(i, i / 15, depth=2.0))
        return p0, objs, len(m)

    p0, objs, n = run_with(plant_box)
    assert [o.id for o in objs] == [p0.id] and n == 1
    assert np.allclose(objs[0].position, p0.position) and objs[0].persistence == pytest.approx(p0.persistence)
    assert run_with(plant_box, dynamic=True)[2] == 1  # a motion false alarm fused with the box: the same
    _, objs, _ = run_with([40, 20, 120, 100])  # IoU with the plant's box ~0.1
    assert len(objs) == 2
    assert run_with([40, 20, 120, 100], dynamic=True)[2] == 2


def test_an_object_whose_box_jumps_onto_its_neighbour_is_merged_with_it():
    """Two chairs 0.8 m apart, seen apart (2D boxes apart) in 6 frames; then chair A's SORT id
    moves to detections of chair B's back, which drag A's box onto B (most-seen footprint). A
    stands on something else now, so the frames it was seen apart from B no longer count and
    the piece inside B's box joins B; with that forgetting off, the map keeps both on chair B."""
    floor = (np.array([0.0, 1.0, 0.0]), 0.5)  # camera frame = map frame: y down, floor 0.5 m below

    def chair(x, track, box, z=3.0, depth=0.45):
        s = seg((x, 0.1, z), (0.45, 0.8, depth), track=track, n=10)
        s.detection.box = np.array(box, float)
        return s

    def final(jump):
        c = cfg(semantics__apart_jump=jump)
        c.semantics.merge_enabled = True
        m = ObjectMap(c)
        for i in range(6):
            m.update([chair(0.0, 1, [10, 10, 40, 60]), chair(0.8, 2, [60, 10, 90, 60])], frame(i, i / 15), floor=floor)
        assert m.merger.seen_apart(*sorted(o.id for o in m.objects()))
        for i in range(6, 30):
            back = chair(0.8, 1, [60, 10, 90, 60], z=3.18, depth=0.08)  # B's back: inside B, not B's centre
            objs, _ = m.update([back], frame(i, i / 15, depth=3.0), floor=floor)
        return objs

    assert [round(float(o.position[0]), 1) for o in final(0.5)] == [0.8]
    assert [round(float(o.position[0]), 1) for o in final(10.0)] == [0.8, 0.8]  # B and the piece of it


def test_apart_counts_are_forgotten_once_an_object_has_crept_away_from_where_they_began():
    """The merger's apart counts are about where an object stood: once its box has moved more
    than semantics.apart_jump (0.5 m) from there, over one update or several, they are dropped;
    a box that only wobbles keeps them."""
    def forgets(xs):
        m = ObjectMap(cfg(association__box_rule="mean"))  # position = running mean of the detections
        calls = []
        m.merger.forget_apart = lambda ids: calls.append(set(ids))
        for i, x in enumerate(xs):
            m.update([seg((x, 0, 3), (0.5, 0.9, 0.5), track=4)], frame(i, i / 15))
        return len(calls)

    # position 0 -> 0.45 -> 0.6: no step over 0.5 m, 0.6 m in all
    assert forgets([0.0, 0.9, 0.9]) == 1
    assert forgets([0.0, 0.4, -0.2, 0.3, -0.1, 0.2]) == 0  # wobbles within 0.5 m of where it began


def test_duplicates_of_one_class_inside_each_other_merge():
    # two detections of one chair in one frame (one-to-one association) found two objects
    dup = [seg((0.0, 0, 3), (0.8, 0.8, 0.8)), seg((0.15, 0, 3), (0.6, 0.6, 0.6))]
    off = ObjectMap(cfg(association__merge_duplicates=False))
    run(off, [(frame(i, i / 15), dup) for i in range(3)])
    assert len(off) == 2
    m = ObjectMap(cfg())
    run(m, [(frame(i, i / 15), dup) for i in range(3)])
    assert len(m) == 1
    (o,) = m.objects()
    assert o.class_id == CHAIR and -0.1 <= o.position[0] <= 0.25
    # neighbours side by side (chairs around a table) and objects of other classes stay apart
    m = ObjectMap(cfg())
    side = [seg((0.0, 0, 3), (0.45, 0.45, 0.9)), seg((0.6, 0, 3), (0.45, 0.45, 0.9)),
            seg((0.05, 0, 3), (0.5, 0.5, 0.5), cls=TV)]
    run(m, [(frame(i, i / 15), side) for i in range(3)])
    assert len(m) == 3


def test_a_piece_inside_an_objects_box_is_a_duplicate_unless_seen_apart():
    # a chair and its back mapped again as a thin object inside the chair's box: the chair's
    # centre is not inside the piece's box, so only the inside rule joins them
    both = [seg((0.0, 0, 3), (0.45, 0.9, 0.45)), seg((0.0, 0, 3.17), (0.45, 0.9, 0.1))]
    maps = {}
    for name in ("seen apart", "not seen apart"):
        m = ObjectMap(cfg(association__duplicate_inside=0.0))
        run(m, [(frame(i, i / 15), both) for i in range(3)])
        assert len(m) == 2
        if name == "seen apart":  # two chair detections in boxes apart updated them, twice
            ids = [o.id for o in m.objects()]
            left, right = (Detection(np.array(b, float), 0.9, CHAIR, "sim") for b in ([0, 0, 40, 80], [60, 0, 100, 80]))
            for _ in range(m.cfg.semantics.merge_apart):
                m.merger.count_apart([(ids[0], left), (ids[1], right)])
        m.cfg.association.duplicate_inside = 0.8
        run(m, [(frame(i, i / 15), both) for i in range(3, 5)])
        maps[name] = m
    assert len(maps["seen apart"]) == 2
    (o,) = maps["not seen apart"].objects()
    assert abs(o.position[2] - 3.0) < 0.05 and o.size[2] > 0.4  # the chair, not the piece


def test_a_piece_half_out_of_an_objects_box_is_a_duplicate_by_default():
    """A chair's back mapped again, its thin box three quarters inside the chair's (it sticks out
    behind): one object with the default duplicate_inside (0.5), two at 0.8; two chairs whose
    boxes overlap by a fifth stay two."""
    both = [seg((0.0, 0, 3), (0.45, 0.9, 0.45)), seg((0.0, 0, 3.2), (0.45, 0.9, 0.1))]
    counts = {}
    for share in (None, 0.8):
        m = ObjectMap(cfg() if share is None else cfg(association__duplicate_inside=share))
        run(m, [(frame(i, i / 15), both) for i in range(5)])
        counts[share] = len(m)
    assert counts == {None: 1, 0.8: 2}
    m = ObjectMap(cfg())
    run(m, [(frame(i, i / 15), [seg((0.0, 0, 3), (0.45, 0.9, 0.45)), seg((0.36, 0, 3), (0.45, 0.9, 0.45))])
            for i in range(5)])
    assert len(m) == 2


def test_object_in_an_unsegmented_detection_box_is_not_missed():
    # the detector sees the object (its box holds the object's projection) but segmentation
    # dropped the box: no miss, as long as the depth there shows a surface at the object's depth
    m = ObjectMap(cfg())
    for i in range(5):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 15))
    box = Detection(np.array([60.0, 40.0, 100.0, 80.0]), 0.8, CHAIR, "sim")  # around the centre (80, 60)
    p0 = m.objects()[0].persistence
    for i in range(5, 200):
        objs, deleted = m.update([], frame(i, i / 15, depth=3.0), unsegmented=[box])
        assert not deleted
    o = objs[0]
    assert o.expected and not o.associated and o.persistence == pytest.approx(p0, abs=0.02)
    assert m.get(o.id).misses == 0
    # an empty place (depth 4 m behind the object) counts as missed even inside such a box, and so
    # does a box of an incompatible class (presence evidence off: the depth at 3 m shows the object)
    tv = Detection(np.array([60.0, 40.0, 100.0, 80.0]), 0.8, TV, "sim")
    for unseg, depth in (([box], 4.0), ([tv], 3.0)):
        m2 = ObjectMap(cfg(persistence__presence_fraction=0.0))
        for i in range(5):
            m2.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 15))
        m2.update([], frame(5, 5 / 15, depth=depth), unsegmented=unseg)
        assert m2.get(m2.objects()[0].id).misses == 1


def test_dynamic_object_in_an_unsegmented_box_is_predicted_out():
    # a person walking off beyond the range stays in its (unsegmented) box: its map object is not
    # missed there, but it must not freeze in place either (office seed 4 had one for 9 s)
    m = ObjectMap(cfg())
    for i in range(10):
        m.update([seg((0, 0, 3), (0.5, 1.7, 0.4), cls=PERSON, dynamic=True)], frame(i, i / 15))
    box = Detection(np.array([0.0, 0.0, 160.0, 120.0]), 0.8, PERSON, "sim", dynamic=True)
    deleted, i = [], 10
    while not deleted and i < 100:
        objs, deleted = m.update([], frame(i, i / 15, depth=3.0), unsegmented=[box])
        i += 1
    assert deleted and deleted[0].object.dynamic and (i - 10) / 15 < 2.0


def _misses_to_delete(m, depth, segment=None, floor=None, seen=30, limit=100):
    """Misses (frames with no detection, each showing ``depth``) until ``m`` deletes the object
    that ``segment`` (default: a 0.5 m box 3 m ahead) made over ``seen`` frames; None: not within ``limit``."""
    for i in range(seen):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5)) if segment is None else segment()], frame(i, i / 30),
                 floor=floor)
    for i in range(seen, seen + limit):
        f = frame(i, i / 30)
        f.depth[:] = depth
        if m.update([], f, floor=floor)[1]:
            return i - seen + 1
    return None


def test_a_miss_that_sees_through_the_place_counts_more():
    # an empty place (the depth shows the wall 1 m behind) deletes within a few misses; a present
    # object the detector misses (the depth shows its own surface) survives those misses
    gone = {depth: _misses_to_delete(ObjectMap(cfg()), depth) for depth in (4.0, 3.0)}
    assert gone[4.0] is not None and gone[4.0] <= 15  # p_miss_empty 0.3: 11 misses
    assert gone[3.0] is None or gone[3.0] > 40  # the paper's P_M: about 50 misses at 30 Hz
    # p_miss_empty = p_miss: the paper's filter, the empty place takes as long as a detector miss
    m = ObjectMap(cfg(persistence__p_miss_empty=0.6))
    for i in range(30):
        m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 30))
    for i in range(30, 38):
        _, deleted = m.update([], frame(i, i / 30, depth=4.0))
        assert not deleted


def test_a_present_object_the_detector_keeps_missing_is_not_deleted_in_plain_view():
    # the depth shows the object's own surface where its points are (a 0.5 m box at 3 m: its front
    # face at 2.75 m): the detector failed, not the object; with presence evidence off (the paper)
    # the same misses delete it within about 50 frames
    near_face = 2.75
    assert _misses_to_delete(ObjectMap(cfg()), near_face, limit=300) is None
    off = _misses_to_delete(ObjectMap(cfg(persistence__presence_fraction=0.0)), near_face, limit=300)
    assert off is not None and off < 100
    # an object not yet confirmed gets no such pass: a false detection is dropped as before
    m = ObjectMap(cfg())
    m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(0, 0.0))
    for i in range(1, 5):
        f = frame(i, i / 30)
        f.depth[:] = near_face
        m.update([], f)
    assert len(m.store.objects) == 0


def test_presence_evidence_keeps_an_object_detected_at_a_real_rate_but_not_a_false_one():
    # both objects' surfaces stay in view (depth 2.75 m, the boxes' front faces). One is detected
    # in 1 of 4 frames, as YOLOX detects a real chair; the other (a false detection) 5 times, then
    # never again: its detection rate falls below presence_min_rate and its misses count again
    near_face = 2.75

    def frames_survived(every):
        m = ObjectMap(cfg())
        for i in range(5):
            m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 30))
        for i in range(5, 600):
            f = frame(i, i / 30)
            f.depth[:] = near_face
            hit = every and i % every == 0
            if m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))] if hit else [], f)[1]:
                return i
        return None

    assert frames_survived(every=4) is None
    gone = frames_survived(every=0)
    assert gone is not None and gone < 200  # 45 misses to fall below 0.1, then the paper's ~50


def test_an_object_cut_off_by_the_image_border_is_deleted_when_its_place_shows_empty():
    """The camera moves up until the object's box is mostly below the image (centre out of it, 44 %
    of the box in it): not expected, so no detector miss counts; but where the depth shows the
    space behind its points in view, the place is empty and the object goes within ~11 frames. Its
    own surface in view (present, only cut off) keeps it."""
    def frames_to_delete(depth):
        m = ObjectMap(cfg())
        for i in range(30):
            m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 30))
        for i in range(30, 90):
            f = frame(i, i / 30, T=pose((0.0, -1.83, 0.0)), depth=depth)
            objs, deleted = m.update([], f)
            assert not any(o.expected for o in objs)
            if deleted:
                return i - 29
        return None

    gone = frames_to_delete(4.0)
    assert gone is not None and gone <= 15
    assert frames_to_delete(2.75) is None


def test_points_hidden_by_something_in_front_do_not_hide_that_the_place_is_empty():
    # a chair seen across a table: the lower 40 % of its points (image rows >= 62) are hidden by
    # the table 1 m in front of it. Once the chair is gone, its visible points see the wall 1 m
    # behind: the place is empty, although only 60 % of all its points see behind it. A chair
    # still there shows its own surface (3 m) above the table and survives the detector's misses.
    gone = {}
    for back in (4.0, 3.0):
        depth = np.full((INTR.height, INTR.width), back, np.float32)
        depth[62:] = 2.0  # the table top in front
        gone[back] = _misses_to_delete(ObjectMap(cfg()), depth)
    assert gone[4.0] is not None and gone[4.0] <= 15  # p_miss_empty 0.3: 11 misses
    assert gone[3.0] is None or gone[3.0] > 40


def test_a_detection_does_not_join_a_neighbour_it_does_not_overlap():
    # two chairs 0.8 m apart (inside the paper's 1 m association distance); only B is detected
    a, b = (0.0, 0.0, 3.0), (0.8, 0.0, 3.0)
    for margin, expect in ((0.1, 2), (-1.0, 1)):
        m = ObjectMap(cfg(association__overlap_margin=margin))
        for i in range(3):
            m.update([seg(a, (0.45, 0.9, 0.45))], frame(i, i / 15))
        for i in range(3, 6):
            m.update([seg(b, (0.45, 0.9, 0.45))], frame(i, i / 15))
        objs = [o for o in m.objects() if not o.dynamic]
        assert len(objs) == expect, margin
        if expect == 2:
            assert any(np.allclose(o.position, a, atol=1e-6) for o in objs)


def test_the_floor_under_a_removed_object_does_not_hide_that_its_place_is_empty():
    # a chair-like object whose stored points are 60 % footprint on the floor (y = 0.5 m below
    # the camera): once it is gone, the depth shows the wall 1 m behind its body but the floor
    # right at its footprint. With the floor known, the footprint is left out of the test and
    # the empty place deletes the object within ~11 misses; without it, it takes the paper's ~50.
    v = np.arange(INTR.height, dtype=np.float64)[:, None]
    floor_z = np.where(v > INTR.cy + 0.5, 0.5 * INTR.fy / np.maximum(v - INTR.cy, 1e-6), np.inf)
    depth = np.minimum(np.broadcast_to(floor_z, (INTR.height, INTR.width)), 4.0).astype(np.float32)
    rng = np.random.default_rng(2)
    body = np.column_stack([rng.uniform(-0.2, 0.2, 200), rng.uniform(0.0, 0.4, 200), rng.uniform(2.8, 3.2, 200)])
    feet = np.column_stack([rng.uniform(-0.2, 0.2, 300), np.full(300, 0.5), rng.uniform(2.8, 3.2, 300)])
    pts = np.vstack([body, feet])
    det = Detection(np.array([10.0, 10.0, 50.0, 50.0]), 0.9, CHAIR, "sim")
    gone = {}
    for with_floor in (True, False):
        floor = (np.array([0.0, 1.0, 0.0]), 0.5) if with_floor else None
        gone[with_floor] = _misses_to_delete(
            ObjectMap(cfg()), depth, floor=floor,
            segment=lambda: Segment(det, pts.mean(0), pts.min(0), pts.max(0), pts.astype(np.float32)))
    assert gone[True] is not None and gone[True] <= 15  # p_miss_empty 0.3: 11 misses
    assert gone[False] is None or gone[False] > 40


def test_grid_query_box_finds_the_same_ids_by_cell_loop_and_by_scan():
    # query_box scans the occupied cells when the box spans more cells than are occupied, else
    # loops over the box's cells; both must give every object whose cell the box overlaps, also
    # after objects move between cells and cells empty
    from semmap_core.mapping.store import Grid as _Grid

    rng = np.random.default_rng(4)
    grid = _Grid(1.0)
    pos = {i: rng.uniform(-20, 20, 3) for i in range(300)}
    for i, p in pos.items():
        grid.insert(i, p)
    for i in range(0, 300, 3):  # moves, some into new cells, some emptying theirs
        pos[i] = pos[i] + rng.uniform(-3, 3, 3)
        grid.move(i, pos[i])
    for i in range(1, 300, 7):
        grid.remove(i)
        del pos[i]
    for _ in range(40):
        c, half = rng.uniform(-20, 20, 3), rng.uniform(0.5, 30.0)
        lo, hi = c - half, c + half
        k0, k1 = np.floor(lo), np.floor(hi)
        want = {i for i, p in pos.items() if np.all((np.floor(p) >= k0) & (np.floor(p) <= k1))}
        got = grid.query_box(lo, hi)
        assert len(got) == len(set(got)) and set(got) == want


def test_a_changed_voxel_size_reaches_the_merger_and_rekeys_the_evidence():
    """set_config with another segmentation.voxel_size: the merger's eq. 8 distance and every
    object's evidence use the new size (keys of one grid only, so the box stays on the object)."""
    m = ObjectMap(cfg())
    for i in range(4):
        m.update([seg((1.0, 0.0, 3.0), (0.4, 0.4, 0.4))], frame(i, i / 30))
    (o,) = m.objects()
    m.set_config(cfg(segmentation__voxel_size=0.1))
    assert m.merger.merge_distance_m == pytest.approx(m.cfg.semantics.merge_distance * 0.1)
    m.update([seg((1.0, 0.0, 3.0), (0.4, 0.4, 0.4))], frame(4, 4 / 30))
    (after,) = m.objects()
    assert after.id == o.id
    np.testing.assert_allclose(after.position, [1.0, 0.0, 3.0], atol=0.1)
    assert np.all(after.size < 0.65)
    # every evidence voxel's centre, read on the new grid, lies on the object
    from semmap_core.geometry import voxel_indices

    ev = m.get(o.id).evidence
    centres = (voxel_indices(ev.keys) + 0.5) * 0.1
    assert np.all(np.abs(centres - [1.0, 0.0, 3.0]) <= 0.3)


def test_a_changed_p_miss_reaches_existing_objects():
    """persistence.p_miss set with set_config applies to the misses of objects made before."""
    def misses(switch_to):
        m = ObjectMap(cfg(persistence__presence_fraction=0.0))
        for i in range(30):
            m.update([seg((0, 0, 3), (0.5, 0.5, 0.5))], frame(i, i / 30))
        if switch_to is not None:
            m.set_config(cfg(persistence__presence_fraction=0.0, persistence__p_miss=switch_to))
        for i in range(30, 130):
            if m.update([], frame(i, i / 30, depth=3.0))[1]:  # its own surface: a plain miss
                return i - 29
        return None

    kept = misses(None)
    assert kept is None or kept > 40  # the paper's P_M 0.6
    assert misses(0.2) is not None and misses(0.2) < 15


def test_a_config_naming_a_removed_map_step_warns_once_and_loads(tmp_path, caplog):
    import logging

    from semmap_core.config import pipeline as config_module

    p = tmp_path / "old.toml"
    p.write_text("[association]\nin_front_of = true\nmax_distance = 0.8\n[persistence]\nmax_extent_scale = 1.0\n")
    config_module._warned_retired.clear()
    with caplog.at_level(logging.WARNING, logger="semmap.config"):
        c = PipelineConfig.load(p)
        PipelineConfig.load(p)
    assert c.association.max_distance == 0.8 and not hasattr(c.association, "in_front_of")
    warned = [r.getMessage() for r in caplog.records if "removed after the step audit" in r.getMessage()]
    assert len(warned) == 2 and any("association.in_front_of" in w for w in warned), warned
