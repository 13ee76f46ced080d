"""The JSON map file: what ``Pipeline.export_map`` writes, ``semmap eval --map`` reads and
``semmap run --load-map`` continues from.

Format (version 2; the README documents it)::

    {"format": "semmap-map", "version": 2, "frames": N, "config": {...},
     "end_time": t | null, "next_id": n, "floor": [nx, ny, nz, c] | null,
     "objects": [{"id", "class_id", "class_name", "dynamic", "track_id", "position" [x,y,z],
                  "size" [dx,dy,dz], "updates", "persistence", "first_seen", "last_seen",
                  "trajectory" [[t,x,y,z],...], "class_probs" {class name: p, top 5} | null,
                  "state": {"filter": {...}, "class_probs" {name: p, all > 0} | null, "gamma",
                            "misses", "missed_views", "points" ARRAY, "evidence_keys" ARRAY,
                            "evidence_counts" ARRAY}}],
     "deleted": [{...same keys but "state"..., "deleted_frame", "deleted_time"}],
     ...extra keys}

ARRAY = {"dtype": "<f4" | "<i8", "shape": [...], "base64": little-endian bytes} (exact and ~4x
smaller than JSON numbers). Version 1 is version 2 without "end_time", "next_id", "floor" and
"state"; both are read (an object without "state" loads with a fresh filter, see
``ObjectMap.load_saved``). Positions are map-frame metres (the recording's world frame), times
recording seconds; "end_time" is the map's last frame's time.
"""
from __future__ import annotations

import base64
import binascii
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
VERSION = 2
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
              config: Any, extra: dict | None = None, state: dict | None = None) -> None:
    """Write the map atomically. ``config`` is a PipelineConfig or a plain dict. ``state``
    (``ObjectMap.saved_state()``) adds what ``--load-map`` needs to continue the map: the end
    time, next id, floor and each object's "state"."""
    cfg = config.model_dump(mode="json") if hasattr(config, "model_dump") else dict(config or {})
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "frames": int(frames), "config": cfg}
    states = {}
    if state is not None:
        end = state.get("end_time")
        doc.update({"end_time": None if end is None else float(end), "next_id": int(state["next_id"]),
                    "floor": state.get("floor")})
        states = state.get("objects", {})
    doc["objects"] = []
    for o in objects:
        d = object_to_dict(o)
        if o.id in states:
            d["state"] = _state_to_dict(states[o.id])
        doc["objects"].append(d)
    doc["deleted"] = [{**object_to_dict(d.object), "deleted_frame": int(d.frame), "deleted_time": float(d.time)}
                      for d in deleted]
    for k, v in (extra or {}).items():
        if k in doc:
            raise ValueError(f"extra key {k!r} would overwrite a map field")
        doc[k] = v
    atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=False))


def _array_to_dict(a: np.ndarray, dtype: str) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype=np.dtype(dtype))
    return {"dtype": dtype, "shape": list(a.shape), "base64": base64.b64encode(a.tobytes()).decode("ascii")}


def _state_to_dict(st: dict) -> dict[str, Any]:
    probs = st.get("class_probs")
    if probs is not None:
        p = np.asarray(probs, dtype=float)
        probs = {class_name(int(i)): float(p[i]) for i in np.flatnonzero(p > 0)}
    return {"filter": st["filter"], "class_probs": probs, "gamma": float(st.get("gamma", 0.0)),
            "misses": int(st.get("misses", 0)), "missed_views": int(st.get("missed_views", 0)),
            "points": _array_to_dict(np.asarray(st["points"]).reshape(-1, 3), "<f4"),
            "evidence_keys": _array_to_dict(st["evidence_keys"], "<i8"),
            "evidence_counts": _array_to_dict(st["evidence_counts"], "<i8")}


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
    version = doc.get("version", VERSION)
    if (doc.get("format", FORMAT) != FORMAT or isinstance(version, bool) or not isinstance(version, int)
            or version > VERSION):
        raise MapFileError(f"{p}: format {doc.get('format')!r} version {doc.get('version')!r} is not "
                           f"{FORMAT} version <= {VERSION}")
    doc.setdefault("deleted", [])
    doc.setdefault("frames", 0)
    doc.setdefault("config", {})
    if not isinstance(doc["deleted"], list):
        raise MapFileError(f"{p}: 'deleted' must be a list")
    decoded: dict[int, tuple[Any, dict[str, Any]]] = {}  # object index -> (its "state" entry, decoded)
    for key in ("objects", "deleted"):
        for i, o in enumerate(doc[key]):
            _validate(p, f"{key}[{i}]", o)
            if key == "objects" and o.get("state") is not None:
                decoded[i] = (o["state"], _decode_state(p, f"objects[{i}].state", o["state"]))
    seen: set[int] = set()
    for i, o in enumerate(doc["objects"]):
        if o["id"] in seen:  # a continued map would hold two objects under one id
            raise MapFileError(f"{p}: objects[{i}].id {o['id']} appears twice")
        seen.add(o["id"])
    end = doc.get("end_time")
    if end is not None and (isinstance(end, bool) or not isinstance(end, (int, float)) or not math.isfinite(end)):
        raise MapFileError(f"{p}: end_time must be a finite number or null, got {end!r}")
    nid = doc.get("next_id", 0)
    if isinstance(nid, bool) or not isinstance(nid, int) or nid < 0:
        raise MapFileError(f"{p}: next_id must be an integer >= 0, got {nid!r}")
    floor = doc.get("floor")
    if floor is not None and not (isinstance(floor, list) and len(floor) == 4 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in floor)):
        raise MapFileError(f"{p}: floor must be 4 finite numbers [nx, ny, nz, c] or null, got {floor!r}")
    out = _MapDoc(doc)
    out.decoded = decoded
    return out


class _MapDoc(dict):
    """A ``read_map`` document: a plain dict of the file's JSON, holding the object states the
    validation decoded so that the first ``saved_states`` call does not decode them again."""

    decoded: dict[int, tuple[Any, dict[str, Any]]] | None = None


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


def _decode_array(p: Path, where: str, a: Any, dtype: str, cols: int | None = None) -> np.ndarray:
    if not isinstance(a, dict) or a.get("dtype") != dtype or not isinstance(a.get("shape"), list):
        raise MapFileError(f"{p}: {where} must be an array entry with dtype {dtype!r}, shape and base64")
    shape = a["shape"]
    if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape) or (
            cols is not None and (len(shape) != 2 or shape[1] != cols)) or (cols is None and len(shape) != 1):
        raise MapFileError(f"{p}: {where}.shape {shape!r} is not " + ("[N, %d]" % cols if cols else "[N]"))
    try:
        raw = base64.b64decode(a.get("base64", ""), validate=True)
    except (binascii.Error, TypeError, ValueError) as exc:
        raise MapFileError(f"{p}: {where}.base64 is not base64: {exc}") from None
    if len(raw) != int(np.prod(shape)) * np.dtype(dtype).itemsize:
        raise MapFileError(f"{p}: {where} holds {len(raw)} bytes, its shape {shape} needs "
                           f"{int(np.prod(shape)) * np.dtype(dtype).itemsize}")
    return np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape).astype(np.dtype(dtype).newbyteorder("="))


def _decode_state(p: Path, where: str, st: Any) -> dict[str, Any]:
    """An object's saved state (version 2) as ``ObjectMap.load_saved`` takes it; errors name the
    file and the entry."""
    from .persistence import PersistenceFilter

    if not isinstance(st, dict):
        raise MapFileError(f"{p}: {where} is not an object")
    for k in ("filter", "points", "evidence_keys", "evidence_counts"):
        if k not in st:
            raise MapFileError(f"{p}: {where} has no {k!r}")
    try:
        PersistenceFilter.from_state(st["filter"])
    except ValueError as exc:
        raise MapFileError(f"{p}: {where}.filter: {exc}") from None
    points = _decode_array(p, f"{where}.points", st["points"], "<f4", 3)
    if not np.isfinite(points).all():
        raise MapFileError(f"{p}: {where}.points must be finite")
    keys = _decode_array(p, f"{where}.evidence_keys", st["evidence_keys"], "<i8")
    counts = _decode_array(p, f"{where}.evidence_counts", st["evidence_counts"], "<i8")
    if len(keys) != len(counts) or (len(keys) and (np.any(np.diff(keys) <= 0) or counts.min() < 1)):
        raise MapFileError(f"{p}: {where}: evidence_keys must be sorted and distinct, with one count >= 1 each")
    probs = None
    if st.get("class_probs") is not None:
        cp = st["class_probs"]
        if not isinstance(cp, dict) or any(k not in CLASS_NAMES for k in cp) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 1 for v in cp.values()):
            raise MapFileError(f"{p}: {where}.class_probs must map class names to probabilities")
        probs = np.zeros(NUM_CLASSES)
        for name, v in cp.items():
            probs[class_id(name)] = float(v)
    out: dict[str, Any] = {"filter": st["filter"], "points": points, "evidence_keys": keys,
                           "evidence_counts": counts, "class_probs": probs}
    for k, lo in (("gamma", 0.0), ("misses", 0), ("missed_views", 0)):
        v = st.get(k, lo)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (
                isinstance(lo, int) and not isinstance(v, int)):
            raise MapFileError(f"{p}: {where}.{k} must be a {'number' if k == 'gamma' else 'whole number'} >= 0, "
                               f"got {v!r}")
        out[k] = v
    return out


def saved_states(doc: dict[str, Any], path: str | Path = "map") -> dict[int, dict[str, Any]]:
    """Per object id of a ``read_map`` document: its saved state (version 2), decoded for
    ``ObjectMap.load_saved``; objects without one (version 1) are absent."""
    p = Path(path)
    # Handed out once: the caller may change the arrays (a transform, a new voxel size).
    decoded = getattr(doc, "decoded", None) or {}
    if isinstance(doc, _MapDoc):
        doc.decoded = None

    def state(i: int, entry: Any) -> dict[str, Any]:
        held = decoded.get(i)
        return held[1] if held is not None and held[0] is entry else _decode_state(p, f"objects[{i}].state", entry)

    return {int(o["id"]): state(i, o["state"]) for i, o in enumerate(doc["objects"]) if o.get("state") is not None}


def map_end_time(doc: dict[str, Any]) -> float | None:
    """The time of the map's last frame: "end_time" (version 2), else the latest time the file
    holds (objects' last_seen, deletions); None for an empty version-1 map."""
    if doc.get("end_time") is not None:
        return float(doc["end_time"])
    times = [float(o.get("last_seen", 0.0)) for o in doc["objects"]]
    times += [float(o.get("deleted_time", 0.0)) for o in doc.get("deleted", [])]
    return max(times) if times else None


def read_transform(spec: str) -> np.ndarray:
    """``--map-from-world``: a 4x4 rigid transform from a file (16 numbers, whitespace or comma
    separated, or a JSON 4x4 list) or from the 16 numbers themselves (row-major)."""
    from .geometry import is_rigid

    p = Path(spec)
    where = f"--map-from-world {spec}"
    text = spec
    if p.is_file():
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise MapFileError(f"{p}: cannot read the transform: {exc}") from None
        where = f"{p}"
    try:
        vals = [float(x) for x in text.replace("[", " ").replace("]", " ").replace(",", " ").split()]
    except ValueError:
        raise MapFileError(f"{where}: not 16 numbers (a 4x4 transform, row-major)") from None
    if len(vals) != 16 or not all(math.isfinite(v) for v in vals):
        raise MapFileError(f"{where}: {len(vals)} numbers, a 4x4 transform needs 16 finite ones (row-major)")
    T = np.array(vals).reshape(4, 4)
    if not is_rigid(T, tol=1e-4):
        raise MapFileError(f"{where}: not a rigid transform (rotation and translation, last row 0 0 0 1)")
    return T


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
