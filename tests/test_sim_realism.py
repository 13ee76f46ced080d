"""The calibrated simulator (issue 30): correlated misses, visibility-dependent detection,
replayable detections, clutter false boxes, parallax motion false alarms, per-seed object sets,
odometry drift, and the old models and layout still selectable."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.classes import class_id, class_name
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detector
from semmap_core.detectors.simulated import (OLD_MODELS, SimDetector, held_draw, size_factor, visibility_factor,
                                             with_old_models)
from semmap_core.detectors.simulated_motion import parallax_residual
from semmap_core.frame import Intrinsics
from semmap_core.sim import Simulator
from semmap_core.sim.scenes import office
from semmap_core.recording import open_source

SMALL = dict(width=160, height=120)


def _runs(flags: np.ndarray, value: bool) -> list[int]:
    out, n = [], 0
    for f in flags:
        if f == value:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out + ([n] if n else [])


@pytest.mark.parametrize("p, hold", [(0.7, 3.0), (0.4, 5.0), (0.9, 1.0)])
def test_miss_runs_are_correlated_with_the_configured_mean(p, hold):
    # A long synthetic stream at a constant detection probability: hit while the held draw < p.
    flags = np.array([held_draw(3, 1, 17, f, hold) < p for f in range(40_000)])
    assert flags.mean() == pytest.approx(p, abs=0.02)  # the hit rate is p whatever the hold
    misses, hits = _runs(flags, False), _runs(flags, True)
    assert np.mean(misses) == pytest.approx(hold / p, rel=0.1)
    assert np.mean(hits) == pytest.approx(hold / (1 - p), rel=0.1)
    if hold > 1:  # independent frames would give runs of 1 / p
        assert np.mean(misses) > 1.5 / p


def test_held_draw_is_the_same_whatever_the_order_frames_are_asked_in():
    fwd = [held_draw(5, 1, 3, f, 4.0) for f in range(300)]
    back = [held_draw(5, 1, 3, f, 4.0) for f in reversed(range(300))][::-1]
    assert fwd == back
    assert fwd != [held_draw(6, 1, 3, f, 4.0) for f in range(300)]  # the seed matters


def test_detection_probability_falls_with_visible_fraction_and_size():
    vis = np.linspace(0, 1, 21)
    f = visibility_factor(vis, 0.1, 0.7)
    assert f[0] == 0 and f[-1] == 1 and np.all(np.diff(f) >= 0) and f[2] == 0  # 0.1: never
    s = size_factor(np.array([5.0, 15.0, 60.0, 300.0]), 15.0, 2.0)
    assert np.all(np.diff(s) > 0) and s[1] == pytest.approx(0.5)
    # On a simulated frame: the same object seen less is less likely detected.
    fr = Simulator("office", seed=2, frames=30, **SMALL).render(10)
    det = SimDetector(PipelineConfig().detectors.sim)
    r = int(np.flatnonzero(fr.truth.visible)[0])
    ps = [det.detection_probability(fr.truth, r, v, 80.0) for v in (1.0, 0.6, 0.3, 0.05)]
    assert ps[0] > ps[1] > ps[2] > ps[3] == 0.0
    assert det.detection_probability(fr.truth, r, 1.0, 80.0, inside=0.2) < ps[0]  # truncation


@pytest.fixture(scope="module")
def frames():
    sim = Simulator("office", seed=4, frames=200, noise=False, persons=0, width=320, height=240)
    return sim, [sim.render(i) for i in range(0, 200, 2)]


def _key(dets):
    return [(d.class_id, round(d.score, 9), tuple(np.round(d.box, 6))) for d in dets]


def test_replays_of_a_frame_give_identical_detections(frames):
    sim, fs = frames
    cfg = PipelineConfig()
    a = build_detector("sim", cfg)
    seq = [_key(a.detect(f)) for f in fs]
    b = build_detector("sim", cfg)  # a fresh detector, frames in reverse (a seek back)
    assert [_key(b.detect(f)) for f in fs[::-1]][::-1] == seq
    assert _key(a.detect(sim.render(fs[7].index))) == seq[7]  # the same frame rendered again
    m1, m2 = build_detector("sim-motion", cfg), build_detector("sim-motion", cfg)
    assert [_key(m1.detect(f)) for f in fs] == [_key(m2.detect(f)) for f in fs]


def test_calibrated_boxes_are_not_the_instance_boxes_and_misses_come_in_runs(frames):
    _, fs = frames
    det = build_detector("sim", PipelineConfig())
    exact = near = 0
    seen: dict[int, list[bool]] = {}
    for f in fs:
        tr = f.truth
        dets = det.detect(f)
        for oid, box in tr.boxes.items():
            r = tr.row(oid)
            if not tr.alive[r] or tr.pixels[r] < 2000:
                continue
            own = [d for d in dets if d.class_id == tr.class_ids[r]]
            dist = [np.abs(d.box - box).max() for d in own]
            hit = bool(dist) and min(dist) < 0.5 * max(box[2] - box[0], box[3] - box[1])
            seen.setdefault(oid, []).append(hit)
            if hit:
                near += 1
                exact += min(dist) < 1e-6
    assert near > 30 and exact == 0
    rates = [np.mean(v) for v in seen.values() if len(v) >= 10]
    assert 0.3 < np.mean(rates) < 0.98  # misses happen, not every frame


def test_false_boxes_stay_at_fixed_world_places(frames):
    sim, fs = frames
    cfg = PipelineConfig().with_value("detectors.sim.false_on", 0.5).with_value(
        "detectors.sim.false_places", {"tv": 6.0, "cup": 6.0})
    det = build_detector("sim", cfg)
    places = det.clutter_places(fs[0].truth)
    assert len(places) >= 4 and all(p[0] in (class_id("tv"), class_id("cup")) for p in places)
    again = build_detector("sim", cfg).clutter_places(fs[50].truth)
    assert [(c, tuple(p)) for c, p, _ in places] == [(c, tuple(p)) for c, p, _ in again]
    # Each false box sits where a place of its class projects, and a place that fires keeps
    # firing for a few frames (its own on/off persistence).
    shown = 0
    for f in fs:
        T = np.linalg.inv(f.truth.world_from_camera)
        for d in det._clutter_boxes(f, f.truth, T, f.depth.shape[1], f.depth.shape[0]):
            grow = 0.3 * (d.box[2:] - d.box[:2]) + 2  # corner noise; boxes are clipped at the border
            inside = False
            for cls, p, _ in places:
                q = T[:3, :3] @ p + T[:3, 3]
                if q[2] > 0 and cls == d.class_id:
                    uv = np.array([f.intrinsics.fx * q[0] / q[2] + f.intrinsics.cx,
                                   f.intrinsics.fy * q[1] / q[2] + f.intrinsics.cy])
                    inside |= bool(np.all(uv >= d.box[:2] - grow) and np.all(uv <= d.box[2:] + grow))
            assert inside
            shown += 1
    assert shown >= 10


def test_parallax_residual_is_large_on_near_geometry_only():
    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    depth = np.full((48, 64), 4.0, np.float32)
    depth[:, :16] = 0.8  # a near surface on the left
    res = parallax_residual(depth, intr, np.array([0.02, 0.0, 0.0]), step=4)
    assert res[:, :4].min() > 0.8 and res[:, 5:].max() < 1e-9
    assert parallax_residual(depth, intr, np.zeros(3), step=4).max() == 0  # a pure turn: none


def test_motion_false_alarms_on_a_static_scene_come_from_parallax():
    sim = Simulator("office", seed=1, frames=240, persons=0, noise=False, width=320, height=240)
    cfg = PipelineConfig().with_value("detectors.sim_motion.parallax_rate", 10.0)  # many, to look at them
    det = build_detector("sim-motion", cfg)
    off = build_detector("sim-motion", cfg.with_value("detectors.sim_motion.parallax_rate", 0.0))
    nearer = n = 0
    for i in range(1, 240, 2):
        f = sim.render(i)
        assert off.detect(f) == []  # no person, turns below 1 rad/s: no other false alarm
        for d in det.detect(f):
            x0, y0, x1, y1 = np.round(d.box).astype(int)
            box_d = f.depth[y0:y1, x0:x1]
            n += 1
            nearer += np.median(box_d[box_d > 0]) < np.median(f.depth[f.depth > 0])
    assert n >= 10 and nearer >= 0.8 * n  # on near geometry


def test_seeds_give_different_object_sets_with_any_yaw():
    sets = []
    yaws = []
    for seed in range(1, 7):
        sc = office(seed)
        names = sorted(class_name(o.class_id) for o in sc.objects if not o.dynamic)
        sets.append(tuple(names))
        yaws += [o.yaw for o in sc.objects if not o.dynamic]
    assert len(set(sets)) == 6 and len({len(s) for s in sets}) >= 3
    quarter = np.abs(np.angle(np.exp(4j * np.array(yaws)))) < 1e-6  # multiples of 90 degrees
    assert (~quarter).mean() > 0.5
    # The fixed layout is the same set for every seed (the original office).
    fixed = {tuple(sorted(o.class_id for o in office(s, layout="fixed").objects if not o.dynamic)) for s in (1, 2)}
    assert len(fixed) == 1


def test_turned_objects_render_inside_their_true_boxes():
    sim = Simulator("office", seed=3, frames=300, noise=False, **SMALL)
    from semmap_core.geometry import backproject, transform_points

    checked = 0
    for i in (0, 100, 200):
        f = sim.render(i)
        pts, pix = backproject(f.depth, f.intrinsics)
        world = transform_points(f.world_from_camera, pts)
        inst = f.truth.instance.ravel()[pix]
        for o in f.truth.objects:
            sel = inst == o.id
            if sel.sum() < 20 or sim.scene.object(o.id).yaw == 0:
                continue
            inside = np.all((world[sel] >= o.box_min - 0.01) & (world[sel] <= o.box_max + 0.01), axis=1)
            assert inside.mean() > 0.999
            checked += 1
    assert checked >= 3


def test_drift_changes_the_reported_pose_not_the_truth():
    exact = open_source("sim://office?seed=3&frames=300&size=80x60")
    drift = open_source("sim://office?seed=3&frames=300&size=80x60&drift=1")
    a, b = exact.frame(299), drift.frame(299)
    assert np.array_equal(a.truth.world_from_camera, b.truth.world_from_camera)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.truth.centers, b.truth.centers)
    assert np.array_equal(a.world_from_camera, a.truth.world_from_camera)
    err = np.linalg.norm(b.world_from_camera[:3, 3] - b.truth.world_from_camera[:3, 3])
    assert 0.005 < err < 0.5
    R = b.world_from_camera[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)  # still a rigid pose
    first = drift.frame(0)
    assert np.array_equal(first.world_from_camera, first.truth.world_from_camera)  # drift starts at 0
    again = open_source("sim://office?seed=3&frames=300&size=80x60&drift=1")
    assert np.array_equal(again.frame(150).world_from_camera, drift.frame(150).world_from_camera)  # replayable


def test_old_models_and_layout_still_selectable():
    cfg = with_old_models(PipelineConfig())
    for path, value in OLD_MODELS.items():
        section, sub, leaf = path.split(".")
        assert getattr(getattr(getattr(cfg, section), sub), leaf) == value
    sim = Simulator("office", seed=7, frames=100, noise=False, layout="fixed", width=96, height=72)
    det = build_detector("sim", cfg.with_value("detectors.sim.miss_rate", 0.0).with_value(
        "detectors.sim.false_positives", 0.0).with_value("detectors.sim.jitter", 0.0))
    f = sim.render(40)
    boxes = {tuple(d.box) for d in det.detect(f)}
    # The old model: every eligible object's box is exactly its instance box.
    from semmap_core.detectors.simulated import eligible

    rows = eligible(f.truth, cfg.detectors.sim.min_area, cfg.detectors.sim.max_range, f.truth.instance.size)
    assert len(rows) and all(tuple(f.truth.boxes[int(f.truth.ids[r])]) in boxes for r in rows)
    assert len(open_source("sim://office?layout=fixed&frames=2")) == 2
    for bad in ("sim://office?layout=round", "sim://warehouse?layout=varied", "sim://office?drift=-1"):
        with pytest.raises(Exception, match="sim://"):
            open_source(bad)
