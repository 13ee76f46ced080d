"""Metrics on hand-made maps built from the simulator's truth."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.classes import PERSON, class_id
from semmap_core.evaluation import Evaluator, score_map
from semmap_core.frame import Frame
from semmap_core.map_io import object_to_dict
from semmap_core.results import DeletedObject, FrameResult, ObjectView
from semmap_core.sim import Simulator


def view(oid, cls, pos, size, dynamic=False) -> ObjectView:
    return ObjectView(oid, cls, dynamic, -1, np.asarray(pos, float), np.asarray(size, float), 5, 0.9, 0.0, 1.0,
                      np.zeros((0, 4)))


def as_map(objs) -> dict:
    return {"objects": [object_to_dict(o) for o in objs], "deleted": [], "frames": 1, "config": {}}


def true_map(truth, shift=(0.0, 0.0, 0.0)):
    return [view(1000 + int(o.id), o.class_id, o.center + shift, o.size) for o in truth.objects
            if o.alive and not o.dynamic]


@pytest.fixture(scope="module")
def sim():
    return Simulator("office", seed=3, frames=900, width=160, height=120, noise=False, layout="fixed")


@pytest.fixture(scope="module")
def truths(sim):
    return [sim.render(i).truth for i in range(0, 900, 6)]


@pytest.fixture(scope="module")
def late(sim):
    return sim.render(880).truth  # after the removal (0.4 T) and the move (0.6 T)


def test_true_map_is_perfect(late):
    s = score_map(as_map(true_map(late)), late)
    assert s["precision"] == 1.0 and s["recall"] == 1.0 and s["f1"] == 1.0
    assert s["position_error_m"] == 0.0 and s["size_error_m"] == 0.0
    assert s["ghosts"] == 0 and s["duplicates"] == 0 and s["static_lost"] == 0
    assert s["true_objects"] == sum(o.alive and not o.dynamic for o in late.objects)


def test_shifted_map_reports_the_shift(late):
    s = score_map(as_map(true_map(late, (0.2, 0.0, 0.0))), late)
    assert s["position_error_m"] == pytest.approx(0.2, abs=1e-9)
    assert s["precision"] == 1.0 and s["recall"] == 1.0
    s = score_map(as_map(true_map(late, (0.12, -0.16, 0.0))), late)
    assert s["position_error_m"] == pytest.approx(0.2, abs=1e-9)


def test_duplicate_and_missing_object(late):
    objs = true_map(late)
    n = len(objs)
    dup = objs[3]
    objs = objs[1:] + [view(5000, dup.class_id, dup.position + [0.1, 0, 0], dup.size)]  # drop one, duplicate one
    s = score_map(as_map(objs), late)
    assert s["map_objects"] == n and s["matched"] == n - 1
    assert s["precision"] == pytest.approx((n - 1) / n) and s["recall"] == pytest.approx((n - 1) / n)
    assert s["duplicates"] == 1


def test_object_report_says_why_each_object_counts(late):
    objs = true_map(late)
    gone, dup, relabel = objs[0], objs[3], objs[5]
    far = view(7000, class_id("chair"), [50.0, 50.0, 0.5], [0.5, 0.5, 1.0])
    wrong = view(6000, class_id("toilet"), relabel.position, relabel.size)
    objs = [o for o in objs if o is not gone and o is not relabel]
    objs += [view(5000, dup.class_id, dup.position + [0.1, 0, 0], dup.size), far, wrong]
    s = score_map(as_map(objs), late)
    kinds = {o["id"]: o for o in s["objects"]}
    assert len(kinds) == len(objs)
    assert kinds[5000]["kind"] == "duplicate" and kinds[5000]["truth_id"] == dup.id - 1000
    assert kinds[5000]["error_m"] == pytest.approx(0.1, abs=1e-9)
    assert kinds[7000]["kind"] == "false positive" and kinds[7000]["truth_id"] is None
    assert kinds[6000]["kind"] == "wrong class" and kinds[6000]["truth_id"] == relabel.id - 1000
    matched = [o for o in s["objects"] if o["kind"] == "matched"]
    assert len(matched) == s["matched"] and all(o["error_m"] == 0.0 for o in matched)
    assert {m["truth_id"] for m in s["missed"]} == {gone.id - 1000, relabel.id - 1000}


def test_wrong_class_is_not_a_match_but_a_duplicate_owner(late):
    objs = true_map(late)
    chair = next(o for o in objs if o.class_id == class_id("chair"))
    objs.append(view(6000, class_id("bench"), chair.position, chair.size))  # chair also mapped as bench
    s = score_map(as_map(objs), late)
    assert s["duplicates"] == 1 and s["matched"] == len(objs) - 1


def test_removed_and_moved_objects_left_in_the_map_are_ghosts(sim, late):
    removed = next(o for o in sim.scene.objects if o.removed_at is not None)
    moved = next(o for o in sim.scene.objects if o.moved_at is not None)
    objs = true_map(late)
    objs.append(view(7000, removed.class_id, removed.position + removed.local_center, removed.local_size))
    s = score_map(as_map(objs), late)
    assert s["ghosts"] == 1 and s["precision"] == pytest.approx((len(objs) - 1) / len(objs))
    objs.append(view(7001, moved.class_id, moved.position + moved.local_center, moved.local_size))
    assert score_map(as_map(objs), late)["ghosts"] == 2


def test_parts_merge_fraction():
    sim = Simulator("office", seed=3, frames=900, width=160, height=120, noise=False, parts=True, layout="fixed")
    tr = sim.render(100).truth
    objs = true_map(tr)
    base = score_map(as_map(objs), tr)
    assert base["parts_merged"] == 1.0 and base["parts_objects"] >= 6
    split = [o for o in tr.objects if o.has_parts][0]
    for k, p in enumerate(p for p in tr.parts if p.parent == split.id):
        objs.append(view(8000 + k, split.class_id, p.center, p.size))
    objs = [o for o in objs if o.id != 1000 + split.id]
    s = score_map(as_map(objs), tr)
    assert s["parts_merged"] == pytest.approx((base["parts_objects"] - 1) / base["parts_objects"])
    assert s["duplicates"] == 1


def _result(frame_truth, objects, deleted=()):
    h, w = frame_truth.instance.shape
    frame = Frame(frame_truth.index, frame_truth.time, np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32),
                  _INTR, frame_truth.world_from_camera, frame_truth)
    return FrameResult(frame, {}, [], [], [], objects, list(deleted), {})


_INTR = Simulator("office", frames=1, width=160, height=120).intrinsics


def test_streaming_dynamic_metrics_and_lost_objects(truths):
    ev = Evaluator(min_observed_frames=1)
    person_rows = None
    for tr in truths:
        i = tr.index
        objs = true_map(tr)
        if person_rows is None:
            person_rows = np.flatnonzero(tr.dynamic)
        for r in person_rows:
            if tr.alive[r] and tr.pixels[r] > 0:  # persons are in the map while in view
                pid = 9000 + int(tr.ids[r]) + (100 if i >= 450 else 0)  # new map ids from frame 450
                objs.append(view(pid, PERSON, tr.centers[r] + [0.1, 0, 0], tr.sizes[r], dynamic=True))
        ev.add(_result(tr, objs))
    s = ev.summary()
    assert s["dynamic_coverage"] == 1.0
    assert s["trajectory_error_m"] == pytest.approx(0.1, abs=1e-6)
    def seen(r, before):
        return any(t.alive[r] and t.pixels[r] > 0 for t in truths if (t.index < 450) == before)

    expected = sum(seen(r, True) and seen(r, False) for r in person_rows)
    assert expected >= 1 and s["id_switches"] == expected  # one per person in view before and after frame 450
    assert s["precision"] == 1.0 and s["recall"] == 1.0 and s["static_lost"] == 0 and s["ghosts"] == 0
    # a map that loses a present object and never shows persons
    ev2 = Evaluator(min_observed_frames=1)
    for k, tr in enumerate(truths[:60]):
        i = tr.index
        objs = true_map(tr)
        gone = objs.pop(0) if k == 30 else None
        objs = objs[1:] if k > 30 else objs
        ev2.add(_result(tr, objs, [DeletedObject(gone, i, tr.time)] if gone else []))
    s2 = ev2.summary()
    assert s2["static_lost"] == 1 and s2["recall"] < 1.0
    gone_row = truths[30].row(true_map(truths[30])[0].id - 1000)
    shown = bool(truths[30].visible[gone_row])  # deleted in a frame that shows it, or not
    assert s2["static_lost_out_of_view"] == (0 if shown else 1)
    assert s2["dynamic_coverage"] in (None, 0.0)


def test_lingering_dynamic_object_is_a_ghost(truths):
    ev = Evaluator(min_observed_frames=1)
    for tr in truths[:40]:
        objs = true_map(tr) + [view(99, PERSON, [0.0, 0.0, -5.0], [0.5, 0.5, 1.7], dynamic=True)]
        ev.add(_result(tr, objs))
    s = ev.summary()
    assert s["ghosts"] == 1 and s["ghosts_ever"] == 1 and s["dynamic_ghosts_ever"] == 1


def test_eval_command_scores_a_map_file_and_runs_the_mapper(tmp_path):
    import json

    from typer.testing import CliRunner

    from semmap_app.cli import cli

    uri = "sim://office?seed=3&frames=24&size=160x120&layout=fixed"
    sim = Simulator("office", seed=3, frames=24, width=160, height=120, layout="fixed")
    tr = sim.render(23).truth
    from semmap_core.map_io import write_map

    write_map(tmp_path / "map.json", true_map(tr), [], 24, {})
    out = tmp_path / "m.json"
    res = CliRunner().invoke(cli, ["eval", uri, "--map", str(tmp_path / "map.json"), "--json", str(out), "--objects"])
    assert res.exit_code == 0, res.output
    assert "map objects at the last frame" in res.output and "matched" in res.output
    m = json.loads(out.read_text())
    for k in ("precision", "recall", "f1", "position_error_m", "size_error_m", "ghosts", "static_lost",
              "id_switches", "dynamic_coverage", "frames"):
        assert k in m
    assert m["precision"] == 1.0 and m["frames"] == 24
    out2 = tmp_path / "run.json"
    res = CliRunner().invoke(cli, ["eval", uri, "--json", str(out2), "--export-map", str(tmp_path / "run_map.json")])
    assert res.exit_code == 0, res.output
    m2 = json.loads(out2.read_text())
    assert m2["frames"] == 24 and 0.0 <= m2["precision"] <= 1.0 and len(m2["per_frame"]) == 24
    assert (tmp_path / "run_map.json").exists()
    res = CliRunner().invoke(cli, ["eval", "/no/such/recording"])
    assert res.exit_code != 0


def test_static_ghost_counts_from_when_the_empty_place_is_seen(sim, truths):
    removed = next(o for o in sim.scene.objects if o.removed_at is not None)
    place = removed.position_at(removed.removed_at - 1e-6) + removed.local_center

    def in_view(tr) -> bool:
        pc = tr.world_from_camera[:3, :3].T @ (place - tr.world_from_camera[:3, 3])
        if pc[2] <= 0 or np.linalg.norm(pc) > 5.0:
            return False
        u, v = pc[0] / pc[2] * _INTR.fx + _INTR.cx, pc[1] / pc[2] * _INTR.fy + _INTR.cy
        return 0 <= u < _INTR.width and 0 <= v < _INTR.height

    hidden_until = removed.removed_at + 2.0  # a wall 0.1 m in front of the camera until then
    seen = next(tr.time for tr in truths if tr.time >= hidden_until and in_view(tr))
    ev = Evaluator(min_observed_frames=1)
    first_ghost = None
    for tr in truths:
        objs = true_map(tr) + [view(7000, removed.class_id, place, removed.local_size)]  # never deleted
        r = _result(tr, objs)
        if tr.time < hidden_until:
            r.frame.depth[:] = 0.1
        ev.add(r)
        if first_ghost is None and ev.ghost_ids:
            first_ghost = tr.time
    assert ev.ghost_ids == {7000} and not ev.dynamic_ghost_ids  # a static ghost
    assert seen + 3.0 <= first_ghost <= seen + 3.0 + 0.3  # truths are 0.2 s apart
    assert first_ghost > removed.removed_at + 3.0 + 1.5  # later than counting from the removal


def test_a_loss_counts_as_out_of_view_only_when_the_frame_does_not_show_the_object(truths):
    for out_of_view in (1, 0):
        ev = Evaluator(min_observed_frames=1)
        for k, tr in enumerate(truths):
            objs = true_map(tr)
            # an object observed before, deleted in a frame that shows it or not
            # (one with no other object within 1 m, which would hold it: a loss of nothing)
            pick = next((o for o in objs if k > 30 and ev.observed.get(o.id - 1000, 0) >= 1
                         and bool(tr.visible[tr.row(o.id - 1000)]) != bool(out_of_view)
                         and all(np.linalg.norm(p.position - o.position) > 1.0 for p in objs if p is not o)), None)
            if pick is not None:
                ev.add(_result(tr, [o for o in objs if o is not pick], [DeletedObject(pick, tr.index, tr.time)]))
                break
            ev.add(_result(tr, objs, []))
        assert pick is not None
        s = ev.summary()
        assert s["static_lost"] == 1 and s["static_lost_out_of_view"] == out_of_view
