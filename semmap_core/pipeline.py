"""The pipeline: detectors -> fusion -> SORT -> segmentation -> object map (-> layers), one
``FrameResult`` per frame with every stage's output and timing.

Config changes (``set_config``) take effect at the start of the next ``process``: stages whose
``rebuild`` fields changed are rebuilt, the others get the new section in place. ``snapshot`` /
``restore`` deep-copy the state (tracker, map, layers, counters) for replay.
"""
from __future__ import annotations

import copy
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import PipelineConfig, rebuild_paths
from .detectors import DetectorSet
from .detectors.base import Detector
from .frame import Detection, Frame
from .mapping import ObjectMap
from .results import DeletedObject, FrameResult

log = logging.getLogger("semmap.pipeline")

@dataclass
class _LoadedMap:
    """A saved map read by ``Pipeline.load_map``, waiting for the first frame's time."""

    path: str
    objects: list
    states: dict
    next_id: int
    end_time: float | None
    voxel_size: float
    floor: list | None
    map_age: float | None
    world_from_map: Any


class _Snapshot:
    """Opaque pipeline state for ``restore``."""

    def __init__(self, state: dict[str, Any]):
        self.state = state


class Pipeline:
    """Composes the stages. ``detectors`` may be None (then ``process`` needs ``detections``)."""

    def __init__(self, config: PipelineConfig | None = None, detectors: list[Detector] | None = None):
        from .tracking import Sort
        from .segmentation import Segmenter

        self._config = config if config is not None else PipelineConfig()
        self._pending: PipelineConfig | None = None
        self._lock = threading.Lock()
        self.detectors = DetectorSet(list(detectors)) if detectors else None
        self.tracker = Sort(self._config.tracking)
        self.segmenter = Segmenter(self._config.segmentation)
        self.map = ObjectMap(self._config)
        self.layers = self._make_layers(self._config)
        self.frames = 0
        self.deleted: list[DeletedObject] = []  # every object deleted so far (for the map export)
        self.rebuilt: list[str] = []  # stages rebuilt by the last applied config change
        self._loaded: _LoadedMap | None = None  # a saved map put into the map at the first frame (load_map)
        self.loaded_gap: float | None = None  # s between the loaded map's last frame and this run's first

    # ------------------------------------------------------------------ config
    @property
    def config(self) -> PipelineConfig:
        with self._lock:
            return self._pending if self._pending is not None else self._config

    def set_config(self, cfg: PipelineConfig) -> None:
        """Use ``cfg`` from the next ``process`` on (thread-safe; the last call wins)."""
        if not isinstance(cfg, PipelineConfig):
            raise TypeError(f"set_config needs a PipelineConfig, got {type(cfg).__name__}")
        with self._lock:
            self._pending = cfg

    def _apply_pending(self) -> None:
        with self._lock:
            new, self._pending = self._pending, None
        if new is None or new == self._config:
            return
        old = self._config
        changed = rebuild_paths(old, new)
        self.rebuilt = []
        if self.detectors is not None:
            self.rebuilt += [f"detect.{n}" for n in self.detectors.reconfigure(old, new)]
        if any(p.startswith("tracking.") for p in changed):
            from .tracking import Sort

            self.tracker = Sort(new.tracking)
            self.map.forget_tracks()  # the new tracker's ids start again at 1
            self.rebuilt.append("tracking")
        elif new.tracking != old.tracking:
            # SORT copies its three parameters at construction; they are safe to change between frames.
            self.tracker.max_age = int(new.tracking.max_age)
            self.tracker.min_hits = int(new.tracking.min_hits)
            self.tracker.iou_threshold = float(new.tracking.iou_threshold)
        if any(p.startswith("segmentation.") for p in changed):
            from .segmentation import Segmenter

            self.segmenter = Segmenter(new.segmentation)
            self.rebuilt.append("segmentation")
        elif new.segmentation != old.segmentation and hasattr(self.segmenter, "cfg"):
            self.segmenter.cfg = new.segmentation
        self.map.set_config(new)
        if (any(p.startswith("layers.") for p in changed) or new.layers.enabled != old.layers.enabled):
            self.layers = self._make_layers(new)
            self.rebuilt.append("layers")
        elif self.layers is not None and new.layers != old.layers and hasattr(self.layers, "set_config"):
            self.layers.set_config(new)
        self._config = new
        if self.rebuilt:
            log.info("config change rebuilt: %s", ", ".join(self.rebuilt))

    @staticmethod
    def _make_layers(cfg: PipelineConfig):
        if not cfg.layers.enabled:
            return None
        from .layers import MapLayers

        return MapLayers(cfg)

    # ------------------------------------------------------------------ one frame
    def process(self, frame: Frame, detections: dict[str, list[Detection]] | None = None) -> FrameResult:
        """Run every stage on one frame. ``detections`` (per detector name) replaces the detector
        stage when given (replays, benchmarks, tests)."""
        from .fusion import fuse

        self._apply_pending()
        cfg = self._config
        t_start = time.perf_counter()
        timings: dict[str, float] = {}
        if detections is None:
            if self.detectors is not None:
                t0 = time.perf_counter()
                detections, per = self.detectors.detect(frame)
                timings["detect"] = (time.perf_counter() - t0) * 1e3
                for name, ms in per.items():
                    timings[f"detect.{name}"] = ms
            else:
                detections = {}
                timings["detect"] = 0.0
        else:
            timings["detect"] = 0.0

        t0 = time.perf_counter()
        fused = fuse(detections, cfg.fusion)
        t1 = time.perf_counter()
        tracked = self.tracker.update(fused)
        t2 = time.perf_counter()
        segments = self.segmenter.segment(frame, tracked)
        t3 = time.perf_counter()
        if self._loaded is not None and math.isfinite(float(frame.timestamp)):
            self._put_loaded(float(frame.timestamp))
        n_skip = len(self.map.skipped)
        objects, deleted = self.map.update(segments, frame, [d for d, _ in self.segmenter.dropped],
                                           floor=self.segmenter.ground)
        t4 = time.perf_counter()
        timings["fusion"] = (t1 - t0) * 1e3
        timings["tracking"] = (t2 - t1) * 1e3
        timings["segmentation"] = (t3 - t2) * 1e3
        timings["map"] = (t4 - t3) * 1e3
        self.deleted.extend(deleted)
        self.frames += 1
        result = FrameResult(frame=frame, detections=detections, fused=fused, tracked=tracked,
                             segments=segments, objects=objects, deleted=deleted, timings_ms=timings,
                             skipped=list(self.map.skipped[n_skip:]), floor=getattr(self.segmenter, "ground", None))
        if self.layers is not None:
            t5 = time.perf_counter()
            result.layers = self.layers.update(result) or {}
            timings["layers"] = (time.perf_counter() - t5) * 1e3
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return result

    # ------------------------------------------------------------------ replay and export
    def snapshot(self) -> _Snapshot:
        """Deep copy of the state that a replay needs (tracker, segmenter (its floor), map, layers,
        counters, config)."""
        self._apply_pending()
        return _Snapshot(copy.deepcopy({"tracker": self.tracker, "segmenter": self.segmenter,
                                        "map": self.map, "layers": self.layers,
                                        "frames": self.frames, "deleted": self.deleted,
                                        "config": self._config, "loaded": self._loaded}))

    def restore(self, snap: _Snapshot) -> None:
        """Go back to a snapshot (the snapshot stays valid: it can be restored again). The
        snapshot's config comes back too; detectors are kept (they are stateless per frame)."""
        if not isinstance(snap, _Snapshot):
            raise TypeError("restore needs an object returned by Pipeline.snapshot()")
        s = copy.deepcopy(snap.state)
        with self._lock:
            self._pending = None
        self.tracker, self.segmenter, self.map, self.layers = s["tracker"], s["segmenter"], s["map"], s["layers"]
        self.frames, self.deleted, self._config = s["frames"], s["deleted"], s["config"]
        self._loaded = s.get("loaded")

    def load_map(self, path: str | Path, map_age: float | None = None,
                 world_from_map: Any = None) -> list[str]:
        """Start from a saved map (``semmap run --load-map``): its objects, with their ids, class
        state, evidence, points and persistence filters, go into the map at the first frame
        processed, whose time decides the clock shift (``_put_loaded``). Call before the first
        frame. Returns the lines to tell the user (version 1, a config mismatch); bad files raise
        ``MapFileError`` naming the file and the entry.

        Time: the map's end (its last frame's time, "end_time") lies ``map_age`` seconds before
        the first frame; by default the two recordings share one clock when the new one starts at
        or after the map's end (the gap is the clocks' difference) and otherwise the new
        recording starts where the map ends (gap 0). The gap counts in every filter's survival
        prior. Space: the recordings share one world frame, or ``world_from_map`` (4x4) maps the
        saved map's frame into this run's.

        A saved map made with another ``segmentation.voxel_size`` is a warning, not an error: its
        filters and class state do not depend on the voxel size, and its evidence is carried onto
        the new grid (``ObjectMap.load_saved``) and refined by the next detections; refusing would
        make every saved map unusable after retuning one parameter."""
        import numpy as np

        from .geometry import is_rigid
        from .map_io import MapFileError, map_end_time, objects_from_map, read_map, saved_states

        if self.frames:
            raise RuntimeError("load_map must come before the first frame")
        doc = read_map(path)
        objects, deleted = objects_from_map(doc)
        states = saved_states(doc, path)
        if map_age is not None and not (math.isfinite(float(map_age)) and float(map_age) >= 0):
            raise MapFileError(f"{path}: --map-age must be a number of seconds >= 0, got {map_age}")
        T = None if world_from_map is None else np.asarray(world_from_map, dtype=float)
        if T is not None and not is_rigid(T):
            raise ValueError(f"world_from_map must be a 4x4 rigid transform, got {world_from_map!r}")
        leaf = self._config.segmentation.voxel_size
        saved_cfg = doc.get("config") if isinstance(doc.get("config"), dict) else {}
        seg = saved_cfg.get("segmentation") if isinstance(saved_cfg.get("segmentation"), dict) else {}
        saved_leaf = seg.get("voxel_size", leaf)
        if isinstance(saved_leaf, bool) or not isinstance(saved_leaf, (int, float)) or not saved_leaf > 0:
            raise MapFileError(f"{path}: config.segmentation.voxel_size must be a number > 0, got {saved_leaf!r}")
        lines = []
        without = sum(o.id not in states for o in objects)
        if without:
            lines.append(f"{path}: version-{doc.get('version', 1)} map: {without} of {len(objects)} objects have no "
                         f"saved persistence filter or evidence; they start with a fresh filter, seeded as confirmed")
        if float(saved_leaf) != float(leaf) and any(len(s["evidence_keys"]) for s in states.values()):
            lines.append(f"{path}: saved with segmentation.voxel_size {saved_leaf} m, this run uses {leaf} m: "
                         f"the objects' voxel evidence is rebuilt at {leaf} m")
        # only the prior is made into a filter (make_filter); P_M and P_F are read from the live config
        saved_p = saved_cfg.get("persistence")
        now_p = self._config.persistence.model_dump(mode="json")
        made = ("static_rate", "dynamic_rate", "prior", "log_uniform_span")
        if states and isinstance(saved_p, dict) and any(saved_p.get(k, now_p[k]) != now_p[k] for k in made):
            lines.append(f"{path}: saved with other persistence settings: loaded objects keep their filters' "
                         f"survival prior; new objects get this run's")
        ids = [o.id for o in objects] + [d.object.id for d in deleted]
        next_id = max([int(doc.get("next_id") or 0)] + [i + 1 for i in ids])
        self._loaded = _LoadedMap(str(path), objects, states, next_id, map_end_time(doc),
                                  float(saved_leaf), doc.get("floor"), None if map_age is None else float(map_age), T)
        for line in lines:
            log.info(line)  # the caller tells the user (semmap run / eval print them): not twice
        return lines

    def _put_loaded(self, t0: float) -> None:
        """The loaded map into the map, its times shifted onto this recording's clock (first frame
        at ``t0``; the rule in ``load_map``)."""
        m, self._loaded = self._loaded, None
        end = m.end_time if m.end_time is not None else t0
        if m.map_age is not None:
            shift = (t0 - m.map_age) - end
        else:
            shift = 0.0 if t0 >= end else t0 - end
        self.loaded_gap = t0 - (end + shift)
        self.map.load_saved(m.objects, m.states, next_id=m.next_id, time_shift=shift, world_from_map=m.world_from_map,
                            voxel_size=m.voxel_size, floor=m.floor, end_time=m.end_time)
        log.info("%s: %d objects loaded; the map ends %.3f s before this run's first frame", m.path,
                 len(m.objects), self.loaded_gap)

    def export_map(self, path: str | Path, extra: dict | None = None) -> None:
        """Write the current map and every deleted object (atomically, see map_io.write_map)."""
        from .map_io import write_map

        info = {"map_skipped_frames": len(self.map.skipped)}
        if extra:
            info.update(extra)
        write_map(path, self.map.objects(), self.deleted, self.frames, self._config, info,
                  state=self.map.saved_state())

    def close(self) -> None:
        if self.detectors is not None:
            self.detectors.close()
        if self.layers is not None and hasattr(self.layers, "close"):
            self.layers.close()
