"""Truth files for real recordings (format ``semmap-truth`` version 1) and scoring a map against one.

A truth file is JSON::

    {"format": "semmap-truth", "version": 1,
     "static_scene": true,                       # nothing moves: dynamic map objects are errors
     "evaluated_classes": ["chair", "cup", ...], # map objects of other classes are not scored
     "objects": [{"id": "chair-1", "class_name": "chair", "position": [x, y, z],
                  "optional": false,             # optional: neither required nor a false positive
                  "match_box": [dx, dy, dz]},    # optional: full size of a box centred on position
                 ...],
     "match_distance": 0.5, "match_margin": 0.25} # optional, the defaults of the matching rule

Positions are in the recording's world frame (the frame of its poses), metres.

Matching rule: a static map object of an evaluated class may match a truth object of the same
class when its centre lies within ``match_distance`` of the truth position, or, for a truth object
with ``match_box``, inside that box grown by ``match_margin`` on each side. The pairs are chosen by
an optimal assignment minimising the summed centre distance (Hungarian). Then:

- precision = matched required objects / (static evaluated map objects - those matched to optional
  truth objects); recall = matched required / required truth objects; position error = mean centre
  distance over matched pairs (optional ones included);
- duplicates = unmatched static evaluated map objects that pass the gate of some required truth
  object (a second map object of a mapped thing; near optional ones only: not scored); the rest of
  the unmatched are false positives;
- churn = static deleted objects (``deleted`` of the run) that pass the gate of a required truth
  object of a static scene: a real object was deleted although it never went away;
- dynamic_left = dynamic map objects in the final map of a static scene.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from .classes import CLASS_NAMES, class_id
from .errors import SemmapError
from .results import DeletedObject, ObjectView

FORMAT = "semmap-truth"
VERSION = 1


class TruthFileError(SemmapError):
    """A truth file is missing, not JSON or not a valid semmap-truth file."""


@dataclass(frozen=True)
class TruthObject:
    id: str
    class_name: str
    class_id: int
    position: np.ndarray  # (3,) world frame, metres
    optional: bool = False
    match_box: np.ndarray | None = None  # (3,) full size of the matching box centred on position
    visible_span: np.ndarray | None = None  # (3,) informational: the extent of the visible part


@dataclass(frozen=True)
class RecordingTruth:
    path: str
    objects: tuple[TruthObject, ...]
    evaluated_classes: tuple[str, ...]
    static_scene: bool
    match_distance: float = 0.5
    match_margin: float = 0.25

    @property
    def required(self) -> tuple[TruthObject, ...]:
        return tuple(o for o in self.objects if not o.optional)

    def gate(self, position: np.ndarray, t: TruthObject) -> bool:
        """The matching rule's distance test for one map position (class not checked)."""
        p = np.asarray(position, dtype=float)
        if float(np.linalg.norm(p - t.position)) <= self.match_distance:
            return True
        if t.match_box is not None:
            half = t.match_box / 2.0 + self.match_margin
            return bool(np.all(np.abs(p - t.position) <= half))
        return False


def _vec3(p: Path, where: str, v: Any, positive: bool = False) -> np.ndarray:
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        for x in v)):
        raise TruthFileError(f"{p}: {where} must be a list of 3 numbers, got {v!r}")
    a = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(a)) or (positive and np.any(a <= 0)):
        raise TruthFileError(f"{p}: {where} must be finite{' and positive' if positive else ''}, got {v!r}")
    return a


def load_truth(path: str | Path) -> RecordingTruth:
    """Read and validate a truth file; every error names the file and the entry."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise TruthFileError(f"{p}: truth file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise TruthFileError(f"{p}: cannot read the truth file ({e})") from None
    except json.JSONDecodeError as e:
        raise TruthFileError(f"{p}: not JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise TruthFileError(f"{p}: not a semmap truth file (\"format\" must be {FORMAT!r})")
    if doc.get("version") != VERSION:
        raise TruthFileError(f"{p}: truth file version {doc.get('version')!r} is not supported (only {VERSION})")
    classes = doc.get("evaluated_classes")
    if not (isinstance(classes, list) and classes and all(isinstance(c, str) for c in classes)):
        raise TruthFileError(f"{p}: \"evaluated_classes\" must be a non-empty list of class names")
    for c in classes:
        if c not in CLASS_NAMES:
            raise TruthFileError(f"{p}: evaluated class {c!r} is not a known class name")
    static = doc.get("static_scene", False)
    if not isinstance(static, bool):
        raise TruthFileError(f"{p}: \"static_scene\" must be true or false, got {static!r}")
    rule = {}
    for key, default in (("match_distance", 0.5), ("match_margin", 0.25)):
        v = doc.get(key, default)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
            raise TruthFileError(f"{p}: \"{key}\" must be a number >= 0, got {v!r}")
        rule[key] = float(v)
    raw = doc.get("objects")
    if not isinstance(raw, list):
        raise TruthFileError(f"{p}: \"objects\" must be a list")
    objects, seen = [], set()
    for k, o in enumerate(raw):
        where = f"objects[{k}]"
        if not isinstance(o, dict):
            raise TruthFileError(f"{p}: {where} must be an object")
        oid = o.get("id")
        if not isinstance(oid, str) or not oid:
            raise TruthFileError(f"{p}: {where}: \"id\" must be a non-empty string")
        where = f"{where} ({oid})"
        if oid in seen:
            raise TruthFileError(f"{p}: {where}: duplicate id")
        seen.add(oid)
        name = o.get("class_name")
        if name not in CLASS_NAMES:
            raise TruthFileError(f"{p}: {where}: unknown class_name {name!r}")
        if name not in classes:
            raise TruthFileError(f"{p}: {where}: class {name!r} is not in evaluated_classes")
        optional = o.get("optional", False)
        if not isinstance(optional, bool):
            raise TruthFileError(f"{p}: {where}: \"optional\" must be true or false")
        box = o.get("match_box")
        span = o.get("visible_span")
        objects.append(TruthObject(
            id=oid, class_name=name, class_id=class_id(name), position=_vec3(p, f"{where}.position", o.get("position")),
            optional=optional, match_box=None if box is None else _vec3(p, f"{where}.match_box", box, positive=True),
            visible_span=None if span is None else _vec3(p, f"{where}.visible_span", span)))
    return RecordingTruth(str(p), tuple(objects), tuple(classes), static, **rule)


def _match(truth: RecordingTruth, objects: Sequence[ObjectView]) -> list[tuple[int, int, float]]:
    """Optimal class-equal pairs (map index, truth index, distance) under the matching rule."""
    if not objects or not truth.objects:
        return []
    big = 1e6
    cost = np.full((len(objects), len(truth.objects)), big)
    for i, o in enumerate(objects):
        for j, t in enumerate(truth.objects):
            if o.class_id == t.class_id and truth.gate(o.position, t):
                cost[i, j] = float(np.linalg.norm(np.asarray(o.position, float) - t.position))
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j), float(cost[i, j])) for i, j in zip(rows, cols) if cost[i, j] < big]


def score_against_truth(objects: Sequence[ObjectView], deleted: Sequence[DeletedObject],
                        truth: RecordingTruth) -> dict:
    """Score the final map (and the objects deleted during the run) against a truth file."""
    evaluated = {class_id(c) for c in truth.evaluated_classes}
    statics = [o for o in objects if not o.dynamic and o.class_id in evaluated]
    pairs = _match(truth, statics)
    matched_map = {i for i, _, _ in pairs}
    matched_truth = {j: (i, d) for i, j, d in pairs}
    req_pairs = [(i, j, d) for i, j, d in pairs if not truth.objects[j].optional]
    n_optional_matched = len(pairs) - len(req_pairs)
    required = [j for j, t in enumerate(truth.objects) if not t.optional]

    report, duplicates, false_ids = [], 0, []
    for i, o in enumerate(statics):
        if i in matched_map:
            j = next(j for a, j, _ in pairs if a == i)
            t = truth.objects[j]
            report.append({"kind": "matched", "id": int(o.id), "class": o.class_name, "updates": int(o.updates),
                           "truth_id": t.id, "truth_class": t.class_name, "optional": t.optional, "error_m": matched_truth[j][1]})
            continue
        near = [t for t in truth.objects if t.class_id == o.class_id and truth.gate(o.position, t)]
        kind = "duplicate" if near else "false positive"
        if near and all(t.optional for t in near):
            n_optional_matched += 1  # a second piece of an optional object: not scored either
        else:
            duplicates += bool(near)
        if not near:
            false_ids.append(int(o.id))
        report.append({"kind": kind, "id": int(o.id), "class": o.class_name, "updates": int(o.updates),
                       "truth_id": near[0].id if near else None, "truth_class": near[0].class_name if near else None,
                       "optional": bool(near and near[0].optional),
                       "error_m": None})
    scored = len(statics) - n_optional_matched
    missed = [truth.objects[j] for j in required if j not in matched_truth]

    churn, churned = 0, []
    if truth.static_scene:
        for d in deleted:
            o = d.object
            if o.dynamic or o.class_id not in evaluated:
                continue
            hit = [t for t in truth.required if t.class_id == o.class_id and truth.gate(o.position, t)]
            if hit:
                churn += 1
                churned.append({"id": int(o.id), "class": o.class_name, "truth_id": hit[0].id,
                                "frame": int(d.frame), "time": float(d.time)})
    dynamic_left = sum(1 for o in objects if o.dynamic) if truth.static_scene else None
    precision = (len(req_pairs) / scored) if scored else (1.0 if not required else 0.0)
    recall = (len(req_pairs) / len(required)) if required else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    errors = [d for _, _, d in pairs]
    return {
        "precision": precision, "recall": recall, "f1": f1,
        "position_error_m": float(np.mean(errors)) if errors else None,
        "matched": len(req_pairs), "matched_optional": n_optional_matched, "required": len(required),
        "map_objects": len(statics), "duplicates": duplicates, "false_positives": len(false_ids),
        "churn": churn, "dynamic_left": dynamic_left,
        "missed_ids": [t.id for t in missed], "false_positive_ids": false_ids,
        "churned": churned, "objects": report,
        "missed": [{"truth_id": t.id, "class": t.class_name} for t in missed],
    }
