"""Truth files of real recordings (semmap_core.truth) and ``semmap eval --truth``: a hand-made map
with known answers, the shared kitchen's truth file, and the errors of bad truth files."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from semmap_app.cli import cli
from semmap_core.classes import class_id
from semmap_core.map_io import write_map
from semmap_core.results import DeletedObject, ObjectView
from semmap_core.truth import TruthFileError, load_truth, score_against_truth

TRUTH = {
    "format": "semmap-truth", "version": 1, "static_scene": True,
    "evaluated_classes": ["chair", "cup", "dining table"],
    "objects": [
        {"id": "chair-a", "class_name": "chair", "position": [0.0, 0.0, 2.0]},
        {"id": "chair-b", "class_name": "chair", "position": [2.0, 0.0, 2.0]},
        {"id": "chair-opt", "class_name": "chair", "position": [4.0, 0.0, 2.0], "optional": True},
        {"id": "cup", "class_name": "cup", "position": [0.0, 1.0, 2.0]},
        {"id": "table", "class_name": "dining table", "position": [0.0, 0.0, 5.0], "match_box": [2.0, 1.0, 1.0]},
    ],
}


def _obj(oid, name, pos, dynamic=False):
    return ObjectView(oid, class_id(name), dynamic, -1, np.asarray(pos, float), np.full(3, 0.4), 10, 0.9, 0.0, 1.0,
                      np.zeros((0, 4)))


def _write_truth(tmp_path, doc=TRUTH):
    p = tmp_path / "truth.json"
    p.write_text(json.dumps(doc))
    return p


# The hand-made map: chair-a matched 0.1 m off, a second chair 0.3 m from chair-a (a duplicate), the
# optional chair matched (not scored), a cup 0.6 m from the cup (beyond 0.5 m: a false positive, so the
# cup is missed), a table 1.1 m from the table's centre but inside its match box grown by 0.25 m
# (matched, 1.1 m error), a book (not an evaluated class: ignored), a dynamic moving object (dynamic_left).
MAP = [_obj(1, "chair", [0.1, 0.0, 2.0]), _obj(2, "chair", [0.0, 0.3, 2.0]), _obj(3, "chair", [4.0, 0.2, 2.0]),
       _obj(4, "cup", [0.0, 1.6, 2.0]), _obj(5, "dining table", [1.1, 0.0, 5.0]), _obj(6, "book", [9.0, 9.0, 9.0]),
       _obj(7, "moving object", [1.0, 1.0, 1.0], dynamic=True)]
# deleted during the run: a chair at chair-b (churn), a dynamic person there (not churn), a cup far off
DELETED = [DeletedObject(_obj(8, "chair", [2.1, 0.0, 2.0]), 40, 1.3),
           DeletedObject(_obj(9, "person", [2.0, 0.0, 2.0], dynamic=True), 50, 1.7),
           DeletedObject(_obj(10, "cup", [7.0, 0.0, 2.0]), 60, 2.0)]


def _check_known_answers(s: dict) -> None:
    # required: chair-a, chair-b, cup, table (4); matched: chair-a, table
    assert s["matched"] == 2 and s["required"] == 4
    # scored map objects: chairs 1, 2, cup 4, table 5 (the optional chair's match is not scored)
    assert s["precision"] == pytest.approx(2 / 4)
    assert s["recall"] == pytest.approx(2 / 4)
    assert s["duplicates"] == 1 and s["false_positive_ids"] == [4]
    assert sorted(s["missed_ids"]) == ["chair-b", "cup"]
    assert s["matched_optional"] == 1
    # mean over chair-a (0.1), the optional chair (0.2) and the table (1.1)
    assert s["position_error_m"] == pytest.approx((0.1 + 0.2 + 1.1) / 3)
    assert s["churn"] == 1 and s["churned"][0]["truth_id"] == "chair-b" and s["churned"][0]["frame"] == 40
    assert s["dynamic_left"] == 1


def test_hand_made_map_scores_as_worked_out(tmp_path):
    truth = load_truth(_write_truth(tmp_path))
    _check_known_answers(score_against_truth(MAP, DELETED, truth))


def test_the_assignment_takes_the_nearer_pair(tmp_path):
    # a greedy pass giving map chair a its nearest truth (l) would leave b, which only l's gate
    # admits, unmatched; the optimal assignment pairs a with r and b with l
    truth = load_truth(_write_truth(tmp_path, {**TRUTH, "objects": [
        {"id": "l", "class_name": "chair", "position": [0.8, 0, 2.0]},
        {"id": "r", "class_name": "chair", "position": [1.3, 0, 2.0]}]}))
    a, b = _obj(1, "chair", [1.0, 0.0, 2.0]), _obj(2, "chair", [0.75, 0.0, 2.0])
    s = score_against_truth([a, b], [], truth)
    assert s["matched"] == 2 and s["position_error_m"] == pytest.approx((0.3 + 0.05) / 2)
    far = load_truth(_write_truth(tmp_path, {**TRUTH, "objects": TRUTH["objects"][:2]}))
    assert score_against_truth([a, b], [], far)["matched"] == 0  # > 0.5 m from (0, 0, 2) and (2, 0, 2)


def test_a_non_static_scene_has_no_churn_or_dynamic_left(tmp_path):
    truth = load_truth(_write_truth(tmp_path, {**TRUTH, "static_scene": False}))
    s = score_against_truth(MAP, DELETED, truth)
    assert s["churn"] == 0 and s["dynamic_left"] is None


def test_eval_cli_scores_a_saved_map_with_a_truth_file(tmp_path):
    truth = _write_truth(tmp_path)
    map_path = tmp_path / "map.json"
    write_map(map_path, MAP, DELETED, 100, {})
    out = tmp_path / "metrics.json"
    res = CliRunner().invoke(cli, ["eval", "some-real-recording", "--map", str(map_path), "--truth", str(truth),
                                   "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "churn" in res.output and "dynamic_left" in res.output
    _check_known_answers(json.loads(out.read_text()))


@pytest.mark.parametrize("doc, message", [
    ("not json", "not JSON"),
    ({"format": "other", "version": 1}, "not a semmap truth file"),
    ({**TRUTH, "version": 2}, "version 2 is not supported"),
    ({**TRUTH, "evaluated_classes": []}, "evaluated_classes"),
    ({**TRUTH, "evaluated_classes": ["chair", "unicorn"]}, "'unicorn' is not a known class"),
    ({**TRUTH, "objects": [{"id": "x", "class_name": "tv", "position": [0, 0, 0]}]}, "not in evaluated_classes"),
    ({**TRUTH, "objects": [{"id": "x", "class_name": "chair", "position": [0, 0]}]}, "objects[0] (x).position"),
    ({**TRUTH, "objects": [{"id": "x", "class_name": "chair", "position": [0, "a", 0]}]}, "list of 3 numbers"),
    ({**TRUTH, "objects": [{"id": "x", "class_name": "chair", "position": [0, 0, 0], "match_box": [1, 0, 1]}]},
     "positive"),
    ({**TRUTH, "objects": [TRUTH["objects"][0], TRUTH["objects"][0]]}, "duplicate id"),
    ({**TRUTH, "static_scene": "yes"}, "static_scene"),
    ({**TRUTH, "match_distance": -1}, "match_distance"),
])
def test_a_bad_truth_file_is_named_with_its_fault(tmp_path, doc, message):
    p = tmp_path / "bad.json"
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(TruthFileError) as e:
        load_truth(p)
    assert str(p) in str(e.value) and message in str(e.value)


def test_a_missing_truth_file_exits_2_naming_it(tmp_path):
    res = CliRunner().invoke(cli, ["eval", "x", "--map", str(tmp_path / "m.json"), "--truth", str(tmp_path / "no.json")])
    assert res.exit_code != 0 and isinstance(res.exception, TruthFileError)
    assert "no.json" in str(res.exception)


def test_the_shared_kitchen_truth_file_loads(shared):
    t = load_truth(shared / "data/7scenes-redkitchen/truth.json")
    assert t.static_scene and "chair" in t.evaluated_classes
    assert len(t.required) >= 6 and any(o.match_box is not None for o in t.objects)
