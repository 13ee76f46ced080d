"""Quality bars of issue 4 on a short simulated office run (sim + sim-motion detectors, default noise).

A short version of the full check (``semmap eval sim://office?seed=N``): 300 frames (10 s; the chair
is removed at 4 s and another moved at 6 s) of seed 7 at 160x120 so that rendering stays cheap
(the detectors' and the evaluation's thresholds are fractions of the image). Asserted: recall >= 0.90,
no ghosts, dynamic coverage >= 0.90, the removed object's (and the moved object's old place's) map
object deleted within 3 s of the camera seeing the empty place, and no static object deleted while
out of view (every deleted static object was expected, or in view but cut off by the image border,
when it went), and no static object
lost; precision >= 0.90. The position error (this run 0.097 m) is asserted at about the level
reached, not at the issue's 0.10 m, which the full runs do not yet meet on every seed (the closing
note has them), so that a regression fails.
"""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.detectors.simulated import with_old_models
from semmap_core.evaluation import Evaluator
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source

# Pinned to the original office, the old simulated detectors and the mapping steps that were on
# by default then (the real-quality audit switched them off, docs/steps.md): what these bars
# measured, kept as a regression guard of those steps (the calibrated detector's bars are issue
# 30's, on the varied layout: tests/test_quality_sim.py).
URI = "sim://office?seed=7&frames=300&size=160x120&layout=fixed"
ISSUE4_STEPS = {
    "association.explained_by_map": 0.8, "association.behind_occluder": True,
    # the class rule built for the old detector's independent 5 % confusions
    "association.class_rule": "semantic",
}


def issue4_config() -> PipelineConfig:
    cfg = with_old_models(PipelineConfig())
    for key, value in ISSUE4_STEPS.items():
        cfg = cfg.with_value(key, value)
    return cfg


@pytest.fixture(scope="module")
def run():
    cfg = issue4_config()
    src = open_source(URI)
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    ev = Evaluator()
    frames = []
    deleted = []
    for frame in src:
        r = pipe.process(frame)
        ev.add(r)
        statics = {o.id: o.position.copy() for o in r.objects if not o.dynamic}
        frames.append((frame.timestamp, frame.world_from_camera, frame.depth, frame.intrinsics, statics))
        deleted.extend((d.object, len(frames) - 1) for d in r.deleted if not d.object.dynamic)
    pipe.close()
    src.close()
    return ev, frames, deleted


def _first_seen(center, t_event, frames):
    """First time at or after t_event when ``center`` projects into the image within 5 m, unoccluded."""
    for t, T, depth, intr, _ in frames:
        if t < t_event:
            continue
        pc = T[:3, :3].T @ (center - T[:3, 3])
        if pc[2] <= 0 or np.linalg.norm(pc) > 5.0:
            continue
        u, v = pc[0] / pc[2] * intr.fx + intr.cx, pc[1] / pc[2] * intr.fy + intr.cy
        if not (0 <= u < intr.width and 0 <= v < intr.height):
            continue
        d = float(depth[int(v), int(u)])
        if d > 0 and d < pc[2] - 0.5:
            continue
        return t
    return None


def _in_view(o, frame) -> bool:
    """Some corner of the object's box projects into the image in front of the camera."""
    _, T, _, intr, _ = frame
    signs = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    pc = (np.asarray(o.position) + signs * np.asarray(o.size) - T[:3, 3]) @ T[:3, :3]
    pc = pc[pc[:, 2] > 0.1]
    u, v = pc[:, 0] / pc[:, 2] * intr.fx + intr.cx, pc[:, 1] / pc[:, 2] * intr.fy + intr.cy
    return bool(np.any((u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)))


def test_static_map_bars(run):
    ev, frames, deleted = run
    s = ev.summary()
    assert s["recall"] >= 0.90, s
    assert s["static_lost"] == 0, s
    # none out of view: expected, or in view but cut off by the image border (its empty place seen)
    out_of_view = [o.id for o, k in deleted if not o.expected and not _in_view(o, frames[k])]
    assert not out_of_view, out_of_view
    assert s["ghosts_ever"] == 0 and s["ghosts"] == 0, s
    assert s["precision"] >= 0.90, s
    # a regression guard, not the bar: 0.131 m (precision 0.947) since the audit's removed steps left
    # the pinned set and split_touching is on by default (0.068 m, precision 1.0 before)
    assert s["position_error_m"] <= 0.135, s


def test_walking_persons_are_dynamic_in_the_map(run):
    ev, _, _ = run
    s = ev.summary()
    assert s["dynamic_objects_seen"] >= 1
    assert s["dynamic_coverage"] >= 0.90, s


def test_removed_and_moved_objects_deleted_within_3_s_of_seeing_the_place(run):
    ev, frames, _ = run
    assert len(ev.events) >= 2  # the removed chair and the moved chair's old place
    for e in ev.events:
        # The map objects standing for the object when it went: static ones within 0.5 m.
        before = [f for f in frames if f[0] < e.time][-1][4]
        owners = [i for i, p in before.items() if np.linalg.norm(p - e.center) < 0.5]
        assert owners, f"the map had no object at {e.center} before t={e.time}"
        t_seen = _first_seen(e.center, e.time, frames)
        assert t_seen is not None
        late = [f for f in frames if f[0] >= t_seen + 3.0]
        if not late:
            continue
        remaining = [i for i in owners if i in late[0][4]
                     and np.linalg.norm(late[0][4][i] - e.center) < 0.5]
        assert not remaining, f"objects {remaining} still at {e.center} 3 s after the place was seen at {t_seen}"
