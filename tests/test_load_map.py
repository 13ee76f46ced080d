"""Maps that continue (issue 32, item 3): a map saved after frames 0-199 of a simulated office and
loaded by a second run over frames 200-899 scores as one uninterrupted 900-frame run, and the chair
the scene removes while the camera is away (at 12 s, its place next seen later) is deleted by the
second run within 3 s of its empty place coming into view.

Seed 1 of the varied office (a tuning seed, below 1000): its removed chair is mapped in frames
0-199 and its place is out of view when it goes (the evaluator first sees it 5.8 s later).
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.evaluation import Evaluator
from semmap_core.map_io import read_map
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source

SEED, SPLIT, FRAMES = 1, 200, 900
URI = f"sim://office?seed={SEED}&frames={FRAMES}&size=320x240"

pytestmark = pytest.mark.slow  # two runs of the simulator: 900 + 700 frames, ~40-60 s on 2 loaded cores


def _pipeline() -> Pipeline:
    cfg = PipelineConfig()
    return Pipeline(cfg, build_detectors("sim,sim-motion", cfg))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The uninterrupted run (its map saved after frame SPLIT - 1, its evaluator copied there) and
    the continued run from the saved map, scored by the copied evaluator (so both share frames
    0-199's history of what was observed)."""
    saved = tmp_path_factory.mktemp("load_map") / "first.json"
    src = open_source(URI)
    whole, ev = _pipeline(), Evaluator()
    ev_cont = None
    for frame in src:
        ev.add(whole.process(frame))
        if frame.index == SPLIT - 1:
            whole.export_map(saved)
            ev_cont = copy.deepcopy(ev)
    whole.close()
    cont = _pipeline()
    assert cont.load_map(saved) == []  # a version-2 map of the same config: nothing to warn about
    deletions = {}
    for i in range(SPLIT, FRAMES):
        res = cont.process(src.frame(i))
        ev_cont.add(res)
        for d in res.deleted:
            deletions[d.object.id] = d.time
    cont.close()
    src.close()
    return {"whole": ev.summary(), "cont": ev_cont.summary(), "ev_cont": ev_cont, "saved": read_map(saved),
            "deletions": deletions, "gap": cont.loaded_gap, "scene": src.sim.scene}


def test_continued_map_scores_as_one_run(runs):
    whole, cont = runs["whole"], runs["cont"]
    brief = {k: (round(whole[k], 3), round(cont[k], 3)) for k in ("precision", "recall", "f1")}
    for k in ("precision", "recall"):
        assert abs(cont[k] - whole[k]) <= 0.02 * whole[k], brief
    assert runs["gap"] == pytest.approx(1 / 30)  # one clock: the gap is one frame
    assert cont["ghosts"] == 0 and cont["static_lost_out_of_view"] == 0, brief


def test_object_removed_while_away_is_deleted_once_seen(runs):
    gone = [o for o in runs["scene"].objects if o.removed_at is not None]
    assert len(gone) == 1
    event = next(e for e in runs["ev_cont"].events if e.true_id == gone[0].id)
    # The camera was away when it went: its empty place comes into view later, in the second run.
    assert event.seen is not None and event.seen - event.time >= 1.0, (event.time, event.seen)
    # The saved map holds it (a chair near the place), with its filter and evidence.
    saved = [o for o in runs["saved"]["objects"] if not o["dynamic"] and o["class_name"] == "chair"
             and np.linalg.norm(np.asarray(o["position"]) - event.center) < 0.5]
    assert len(saved) == 1 and saved[0]["state"] is not None
    oid = saved[0]["id"]
    assert oid in runs["deletions"], "the removed chair's loaded object was never deleted"
    t = runs["deletions"][oid]
    assert event.time <= t <= event.seen + 3.0, (event.time, event.seen, t)
