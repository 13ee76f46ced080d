"""Map layers beside the object map: the dense obstacle layer (TSDF) and the semantic grid map.

``MapLayers(cfg).update(result)`` runs at the end of each frame (the pipeline stores the dict it
returns in ``result.layers``). What the dict holds (every key optional):

- ``"obstacles"`` (on frames where ``layers.obstacles.log_every`` divides the frame count):
  ``points`` (N, 3) float32 map frame, ``colors`` (N, 3) uint8, ``frames`` integrated,
  ``masked_pixels`` (dynamic pixels left out so far).
- ``"grid"`` (every ``layers.grid.log_every`` frames): ``image`` (H, W, 3) uint8 label colours
  (rows along the second horizontal axis, up = +), ``origin`` (2,) metres of the image's
  bottom-left cell corner, ``resolution`` m, ``up_axis``, ``cell_centers`` (N, 3) map frame
  (at height 0) with ``cell_colors`` (N, 3) uint8, ``labels`` (N,) class ids, ``entropy`` (N,),
  ``legend`` {class name: rgb}, ``cells``, ``unknown`` (counts).
- ``"stats"`` every frame: counts (cells, points added, frames integrated, skipped).
- ``"timings_ms"`` every frame: ``obstacles``, ``grid`` (per-frame update), ``grid.infer``.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import classes
from ..config import PipelineConfig
from ..frame import NO_TRACK, Detection
from ..geometry import transform_points
from .obstacles import ObstacleLayer, dynamic_mask
from .semantic_grid import SemanticGrid, label_accuracy, label_colors

__all__ = ["MapLayers", "ObstacleLayer", "SemanticGrid", "label_accuracy", "dynamic_mask"]


def _one_hot(cid: int) -> np.ndarray:
    p = np.zeros(classes.NUM_CLASSES, np.float32)
    p[cid if 0 <= cid < classes.NUM_CLASSES else classes.UNKNOWN] = 1.0
    return p


def _distribution(det: Detection) -> np.ndarray:
    cs = det.class_scores
    if cs is not None and len(cs) == classes.NUM_CLASSES and np.sum(cs) > 0:
        return (np.asarray(cs, np.float32) / np.float32(np.sum(cs))).astype(np.float32)
    return _one_hot(det.class_id)


class MapLayers:
    def __init__(self, cfg: PipelineConfig):
        self.cfg = cfg
        lc = cfg.layers
        self.obstacles: ObstacleLayer | None = ObstacleLayer(lc.obstacles) if lc.obstacles.enabled else None
        self.grid: SemanticGrid | None = SemanticGrid(lc.grid) if lc.grid.enabled else None
        self.frames = 0
        self.skipped_no_pose = 0

    def set_config(self, cfg: PipelineConfig) -> None:
        """Apply a new config; a layer whose rebuild fields changed (or that was switched on or
        off) starts afresh, the others keep their state."""
        old, new = self.cfg.layers, cfg.layers
        if new.obstacles.enabled != old.obstacles.enabled or any(
                getattr(new.obstacles, f) != getattr(old.obstacles, f) for f in ("voxel_size", "block_count")):
            self.obstacles = ObstacleLayer(new.obstacles) if new.obstacles.enabled else None
        elif self.obstacles is not None:
            self.obstacles.cfg = new.obstacles
        if new.grid.enabled != old.grid.enabled or any(
                getattr(new.grid, f) != getattr(old.grid, f) for f in ("resolution", "up_axis")):
            self.grid = SemanticGrid(new.grid) if new.grid.enabled else None
        elif self.grid is not None:
            self.grid.cfg = new.grid
        self.cfg = cfg

    # ---- per frame ---------------------------------------------------------------------------
    def update(self, result: Any) -> dict:
        self.frames += 1
        frame = result.frame
        out: dict[str, Any] = {}
        ms: dict[str, float] = {}
        lc = self.cfg.layers
        if self.obstacles is not None:
            t0 = time.perf_counter()
            mask = dynamic_mask(frame, result.tracked, result.segments) if lc.obstacles.exclude_dynamic else None
            self.obstacles.integrate(frame, mask)
            if lc.obstacles.log_every and self.frames % lc.obstacles.log_every == 0:
                pts, col = self.obstacles.points()
                out["obstacles"] = {"points": pts, "colors": col, "frames": self.obstacles.frames,
                                    "masked_pixels": self.obstacles.masked_pixels}
            ms["obstacles"] = (time.perf_counter() - t0) * 1e3
        if self.grid is not None:
            t0 = time.perf_counter()
            self._update_grid(result)
            ms["grid"] = (time.perf_counter() - t0) * 1e3
            if lc.grid.log_every and self.frames % lc.grid.log_every == 0:
                t0 = time.perf_counter()
                out["grid"] = self.grid_view()
                ms["grid.infer"] = (time.perf_counter() - t0) * 1e3
        out["stats"] = {"frames": self.frames, "skipped_no_pose": self.skipped_no_pose,
                        "grid_cells": len(self.grid) if self.grid is not None else 0,
                        "grid_points": self.grid.points_added if self.grid is not None else 0,
                        "tsdf_frames": self.obstacles.frames if self.obstacles is not None else 0}
        out["timings_ms"] = ms
        return out

    def _update_grid(self, result: Any) -> None:
        frame, gc = result.frame, self.cfg.layers.grid
        T = frame.world_from_camera
        if T is None:
            self.skipped_no_pose += 1
            return
        src = gc.sources
        if src == "auto":
            src = "range_scan" if "warehouse" in result.detections else "segments"
        if src in ("range_scan", "both"):
            self._add_range_scan(result, T)
        if src == "range_scan":
            return
        by_track = {o.track_id: o for o in result.objects if o.track_id != NO_TRACK}
        for seg in result.segments:
            det = seg.detection
            if (det.dynamic and not gc.include_dynamic) or len(seg.points) == 0:
                continue
            obj = by_track.get(det.track_id) if det.track_id != NO_TRACK else None
            if obj is not None and (obj.dynamic and not gc.include_dynamic):
                continue
            if obj is not None and gc.label_source == "object":
                dist = (np.asarray(obj.class_probs, np.float32) if obj.class_probs is not None
                        else _one_hot(obj.class_id))
            else:
                dist = _distribution(det)
            self._add(transform_points(T, seg.points), dist)

    def _add_range_scan(self, result: Any, T: np.ndarray) -> None:
        """The labelled range-scan cones of the warehouse detector (paper: "range scan
        annotation"), with the class of an appearance detector's box (``appearance_sources``)
        where one covers the segment's ROI; the others only if ``unconfirmed_weight`` > 0."""
        from ..detectors.warehouse import WarehouseDetection, fuse_appearance

        geo = [d for d in result.detections.get("warehouse", []) if isinstance(d, WarehouseDetection)]
        if not geo:
            return
        wc, gc = self.cfg.detectors.warehouse, self.cfg.layers.grid
        cnn = [d for name in wc.appearance_sources for d in result.detections.get(name, [])]
        fused = fuse_appearance(geo, cnn, wc.appearance_iou) if cnn else list(geo)
        dynamic = set(self.cfg.fusion.dynamic_classes)
        for g, d in zip(geo, fused):
            if len(d.contour) == 0 or d.class_id == classes.UNKNOWN:
                continue
            if not gc.include_dynamic and d.class_name in dynamic:
                continue
            pts = transform_points(T, d.contour)
            if d is not g:  # an appearance box lent or confirmed the class: the cone's label (paper)
                self._add(pts, _one_hot(d.class_id))
            elif gc.unconfirmed_weight > 0:  # geometry only: its retrieval distribution, down-weighted
                self._add(pts, _distribution(d), gc.unconfirmed_weight)

    def _add(self, pts: np.ndarray, dist: np.ndarray, weight: float = 1.0) -> None:
        gc = self.cfg.layers.grid
        _, h = self.grid.cells_of(pts)
        self.grid.add_points(pts[h >= gc.min_height], dist, weight)

    # ---- views and export --------------------------------------------------------------------
    def grid_view(self) -> dict[str, Any]:
        g = self.grid
        assert g is not None
        inf = g.infer()
        img, lo = g.image(inf)
        res = g.resolution
        lut = label_colors()
        present = sorted({int(c) for c in inf["label"]})
        return {"image": img, "origin": lo.astype(float) * res, "resolution": res, "up_axis": g.cfg.up_axis,
                "cell_centers": g.centers(inf["ij"]), "cell_colors": lut[inf["label"]], "labels": inf["label"],
                "entropy": inf["entropy"].astype(np.float32),
                "legend": {classes.class_name(c): tuple(int(x) for x in lut[c]) for c in present},
                "cells": len(inf["label"]), "unknown": int(np.sum(inf["label"] == classes.UNKNOWN))}

    def export_mesh(self, path: str | Path) -> Path:
        from ..errors import SemmapError

        if self.obstacles is None:
            raise SemmapError(f"{path}: the obstacle layer is off (layers.obstacles.enabled = false)")
        return self.obstacles.export(path)

    def export_grid(self, path: str | Path) -> tuple[Path, Path]:
        from ..errors import SemmapError

        if self.grid is None:
            raise SemmapError(f"{path}: the semantic grid is off (layers.grid.enabled = false)")
        return self.grid.export(path)
