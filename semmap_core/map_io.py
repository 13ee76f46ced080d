"""The JSON map file: what ``Pipeline.export_map`` writes and ``semmap eval --map`` reads.

Format (version 1; the README documents it)::

    {"format": "semmap-map", "version": 1, "frames": N, "config": {...},
     "objects": [{"id", "class_id", "class_name", "dynamic", "track_id", "position" [x,y,z],
                  "size" [dx,dy,dz], "updates", "persistence", "first_seen", "last_seen",
                  "trajectory" [[t,x,y,z],...], "class_probs" {class name: p, top 5} | null}],
     "deleted": [{...same keys..., "deleted_frame", "deleted_time"}],
     ...extra keys}

Positions are map-frame metres (the recording's world frame), times recording seconds.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .classes import CLASS_NAMES, NUM_CLASSES, class_id, class_name
from .errors import SemmapError
from .io_utils import atomic_write_text
from .results import DeletedObject, ObjectView

FORMAT = "semmap-map"
VERSION = 1
TOP_K = 5
_REQUIRED = {"id": int, "class_id": int, "dynamic": bool, "position": list, "size": list}


class MapFileError(SemmapError):
    """A map file is missing, not JSON or not a semmap map."""


def object_to_dict(o: ObjectView) -> dict[str, Any]:
    probs = None
    if o.class_probs is not None:
        p = np.asarray(o.class_probs, dtype=float)
        top = [int(i) for i in np.argsort(-p)[:TOP_K] if p[i] > 0]
        probs = {class_name(i): round(float(p[i]), 6) for i in top}
    traj = np.asarray(o.trajectory, dtype=float).reshape(-1, 4) if o.trajectory is not None else np.zeros((0, 4))
    return {
        "id": int(o.id), "class_id": int(o.class_id), "class_name": class_name(o.class_id),
        "dynamic": bool(o.dynamic), "track_id": int(o.track_id),
        "position": [float(x) for x in o.position], "size": [float(x) for x in o.size],
        "updates": int(o.updates), "persistence": float(o.persistence),
        "first_seen": float(o.first_seen), "last_seen": float(o.last_seen),
        "trajectory": [[float(x) for x in row] for row in traj],
        "class_probs": probs,
    }


def write_map(path: str | Path, objects: list[ObjectView], deleted: list[DeletedObject], frames: int,
              config: Any, extra: dict | None = None) -> None:
    """Write the map atomically. ``config`` is a PipelineConfig or a plain dict."""
    cfg = config.model_dump(mode="json") if hasattr(config, "model_dump") else dict(config or {})
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "frames": int(frames), "config": cfg,
                           "objects": [object_to_dict(o) for o in objects],
                           "deleted": [{**object_to_dict(d.object), "deleted_frame": int(d.frame),
                                        "deleted_time": float(d.time)} for d in deleted]}
    for k, v in (extra or {}).items():
        if k in doc:
            raise ValueError(f"extra key {k!r} would overwrite a map field")
        doc[k] = v
    atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=False))


def read_map(path: str | Path) -> dict[str, Any]:
    """Read and validate a map file; errors name the file and the bad entry."""
    p = Path(path)
    if not p.is_file():
        raise MapFileError(f"{p}: map file not found")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MapFileError(f"{p}: not a JSON file: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("objects"), list):
        raise MapFileError(f"{p}: not a semmap map (needs an 'objects' list)")
    if doc.get("format", FORMAT) != FORMAT or int(doc.get("version", VERSION)) > VERSION:
        raise MapFileError(f"{p}: format {doc.get('format')!r} version {doc.get('version')!r} is not "
                           f"{FORMAT} version <= {VERSION}")
    doc.setdefault("deleted", [])
    doc.setdefault("frames", 0)
    doc.setdefault("config", {})
    for key in ("objects", "deleted"):
        for i, o in enumerate(doc[key]):
            _validate(p, f"{key}[{i}]", o)
    return doc


def _validate(p: Path, where: str, o: Any) -> None:
    if not isinstance(o, dict):
        raise MapFileError(f"{p}: {where} is not an object")
    for k, typ in _REQUIRED.items():
        if k not in o:
            raise MapFileError(f"{p}: {where} has no {k!r}")
        if typ is int and (not isinstance(o[k], int) or isinstance(o[k], bool)):
            raise MapFileError(f"{p}: {where}.{k} must be an integer, got {o[k]!r}")
        if typ is bool and not isinstance(o[k], bool):
            raise MapFileError(f"{p}: {where}.{k} must be true or false, got {o[k]!r}")
    for k in ("position", "size"):
        v = o[k]
        if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)):
            raise MapFileError(f"{p}: {where}.{k} must be 3 finite numbers, got {v!r}")
    if not 0 <= o["class_id"] < NUM_CLASSES:
        raise MapFileError(f"{p}: {where}.class_id {o['class_id']} is not a registered class")
    if "class_probs" in o and o["class_probs"] is not None:
        if not isinstance(o["class_probs"], dict) or any(k not in CLASS_NAMES for k in o["class_probs"]):
            raise MapFileError(f"{p}: {where}.class_probs must map class names to probabilities")


def object_from_dict(o: dict[str, Any]) -> ObjectView:
    probs = None
    if o.get("class_probs"):
        probs = np.zeros(NUM_CLASSES)
        for name, v in o["class_probs"].items():
            probs[class_id(name)] = float(v)
    traj = np.asarray(o.get("trajectory") or [], dtype=float).reshape(-1, 4)
    return ObjectView(int(o["id"]), int(o["class_id"]), bool(o["dynamic"]), int(o.get("track_id", -1)),
                      np.asarray(o["position"], dtype=float), np.asarray(o["size"], dtype=float),
                      int(o.get("updates", 0)), float(o.get("persistence", 1.0)), float(o.get("first_seen", 0.0)),
                      float(o.get("last_seen", 0.0)), traj, probs)


def objects_from_map(doc: dict[str, Any]) -> tuple[list[ObjectView], list[DeletedObject]]:
    """The map's objects and deleted objects as the pipeline's own types."""
    objs = [object_from_dict(o) for o in doc["objects"]]
    dels = [DeletedObject(object_from_dict(o), int(o.get("deleted_frame", 0)), float(o.get("deleted_time", 0.0)))
            for o in doc.get("deleted", [])]
    return objs, dels
