"""Semantic grid map (logistics paper, section "Probabilistic grid mapping with semantic
information", eqs. 22-26).

Map-frame points of mapped objects, and of the labelled range-scan cones of the warehouse
detector, fall into the 2D cells of a sparse grid (end-point model: a point updates only the
cell it ends in, no ray casting). Each cell keeps a class distribution, eq. 23:
p(m_j) = eta * sum_k p(o_k) over the points ending in it, starting from a uniform distribution
(here a uniform pseudo-observation of weight ``prior_weight``).

Inference, eqs. 24-26, with the Shannon entropy H of each cell normalised by log K (K = number
of registry classes) so that the thresholds lie in [0, 1]. The printed case table of eq. 25
assigns the arg-max to H > lambda_high and "unknown" to H < lambda_low, which contradicts its own
text (low entropy = "high confidence ... directly adopted"; "unknown" for unconfident cells) and
the meaning of entropy. We follow the text:

- H < entropy_low: confident, the cell keeps its arg-max;
- entropy_low <= H <= entropy_high: the label is the arg-max of the distribution summed over the
  cell and its adjacent cells on the same surface (eq. 26), i.e. occupied neighbours within
  ``neighbourhood`` cells whose top and bottom heights both differ by < ``height_tolerance``;
- H > entropy_high: "unknown".

The entropy stored with each label is the cell's own H (the uncertainty of its evidence).
Cell (i, j) covers [i*res, (i+1)*res) x [j*res, (j+1)*res) of the two horizontal map axes.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import classes
from ..config import GridConfig
from ..errors import SemmapError
from ..io_utils import atomic_write_text

_AXES = {"z": (0, 1, 2, 1.0), "-z": (0, 1, 2, -1.0), "y": (0, 2, 1, 1.0), "-y": (0, 2, 1, -1.0)}
_UNKNOWN_RGB = (90, 90, 90)


def label_colors() -> np.ndarray:
    """(NUM_CLASSES, 3) uint8 colour of each label; "unknown" is grey."""
    lut = np.array([classes.class_color(c) for c in range(classes.NUM_CLASSES)], np.uint8)
    lut[classes.UNKNOWN] = _UNKNOWN_RGB
    return lut


def normalised_entropy(p: np.ndarray) -> np.ndarray:
    """Shannon entropy (eq. 24) of each row of p divided by log K."""
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.sum(np.where(p > 0, p * np.log(p), 0.0), axis=-1)
    return h / np.log(p.shape[-1])


class SemanticGrid:
    def __init__(self, cfg: GridConfig):
        self.cfg = cfg
        self.resolution = float(cfg.resolution)
        self._ax = _AXES[cfg.up_axis]
        self._row: dict[tuple[int, int], int] = {}
        self._ij = np.zeros((0, 2), np.int64)
        self._counts = np.zeros((0, classes.NUM_CLASSES), np.float32)
        self._zmin = np.zeros(0, np.float32)
        self._zmax = np.zeros(0, np.float32)
        self._n = 0
        self.points_added = 0

    def __len__(self) -> int:
        return self._n

    # ---- update ------------------------------------------------------------------------------
    def _grow(self, need: int) -> None:
        cap = len(self._zmin)
        if need <= cap:
            return
        new = max(need, 2 * cap, 1024)
        self._ij = np.resize(self._ij, (new, 2))
        counts = np.zeros((new, classes.NUM_CLASSES), np.float32)
        counts[:cap] = self._counts
        self._counts = counts
        self._zmin = np.resize(self._zmin, new)
        self._zmax = np.resize(self._zmax, new)

    def centers(self, ij: np.ndarray) -> np.ndarray:
        """Map-frame centres (N, 3) of cells, at height 0."""
        a, b, _, _ = self._ax
        out = np.zeros((len(ij), 3), np.float32)
        out[:, a] = (ij[:, 0] + 0.5) * self.resolution
        out[:, b] = (ij[:, 1] + 0.5) * self.resolution
        return out

    def cells_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices (N, 2) (eq. 22 with the grid anchored at the map origin) and heights (N,)."""
        a, b, up, sign = self._ax
        ij = np.floor(points[:, [a, b]] / self.resolution).astype(np.int64)
        return ij, sign * points[:, up]

    def add_points(self, points: np.ndarray, distribution: np.ndarray, weight: float = 1.0) -> None:
        """Every map-frame point adds ``weight * distribution`` to the cell it ends in."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        points = points[np.all(np.isfinite(points), axis=1)]
        if len(points) == 0:
            return
        dist = np.asarray(distribution, dtype=np.float32)
        ij, h = self.cells_of(points)
        key = ij[:, 0] * (1 << 32) + ij[:, 1]  # one int64 per cell: 1-D unique is much faster
        _, first, inv, cnt = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
        uniq = ij[first]
        inv = inv.ravel()
        hmin = np.full(len(uniq), np.inf, np.float32)
        hmax = np.full(len(uniq), -np.inf, np.float32)
        np.minimum.at(hmin, inv, h)
        np.maximum.at(hmax, inv, h)
        rows = np.empty(len(uniq), np.int64)
        for k, cell in enumerate(map(tuple, uniq.tolist())):
            r = self._row.get(cell)
            if r is None:
                r = self._n
                self._grow(r + 1)
                self._row[cell] = r
                self._ij[r] = cell
                self._zmin[r], self._zmax[r] = np.inf, -np.inf
                self._n += 1
            rows[k] = r
        self._counts[rows] += (weight * cnt)[:, None].astype(np.float32) * dist[None, :]
        self._zmin[rows] = np.minimum(self._zmin[rows], hmin)
        self._zmax[rows] = np.maximum(self._zmax[rows], hmax)
        self.points_added += len(points)

    # ---- inference ---------------------------------------------------------------------------
    def distributions(self) -> np.ndarray:
        """p(m_j) of every cell (eq. 23 with the uniform start)."""
        c = self._counts[:self._n].astype(np.float64)
        c += self.cfg.prior_weight / classes.NUM_CLASSES
        return c / c.sum(axis=1, keepdims=True)

    def infer(self, use_inference: bool = True) -> dict[str, np.ndarray]:
        """Labels and entropies of every cell: ``ij`` (N, 2), ``label`` (N,), ``entropy`` (N,),
        ``case`` (N,) 0 = confident, 1 = same-surface neighbourhood, 2 = unknown.
        ``use_inference=False`` gives the plain arg-max of each cell (the "before" map)."""
        n = self._n
        p = self.distributions()
        H = normalised_entropy(p) if n else np.zeros(0)
        label = np.argmax(p, axis=1) if n else np.zeros(0, np.int64)
        case = np.zeros(n, np.int8)
        if not use_inference or n == 0:
            return {"ij": self._ij[:n].copy(), "label": label, "entropy": H, "case": case}
        lo, hi = self.cfg.entropy_low, self.cfg.entropy_high
        unsure = np.flatnonzero((H >= lo) & (H <= hi))
        if len(unsure):
            label[unsure] = np.argmax(self._surface_sum(p, unsure), axis=1)
            case[unsure] = 1
        unknown = H > hi
        label[unknown] = classes.UNKNOWN
        case[unknown] = 2
        return {"ij": self._ij[:n].copy(), "label": label, "entropy": H, "case": case}

    def _surface_sum(self, p: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Eq. 26: sum of p over each cell in ``rows`` and its same-surface neighbours."""
        ij = self._ij[:self._n]
        lo = ij.min(axis=0)
        r = self.cfg.neighbourhood
        shape = ij.max(axis=0) - lo + 1 + 2 * r
        dense = np.full(tuple(shape), -1, np.int64)  # cell -> row, over the bounding box
        dense[ij[:, 0] - lo[0] + r, ij[:, 1] - lo[1] + r] = np.arange(self._n)
        ci, cj = ij[rows, 0] - lo[0] + r, ij[rows, 1] - lo[1] + r
        zmin, zmax, tol = self._zmin[:self._n], self._zmax[:self._n], self.cfg.height_tolerance
        acc = p[rows].copy()
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                if di == 0 and dj == 0:
                    continue
                nb = dense[ci + di, cj + dj]
                ok = nb >= 0
                ok[ok] &= (np.abs(zmax[nb[ok]] - zmax[rows[ok]]) < tol) & (np.abs(zmin[nb[ok]] - zmin[rows[ok]]) < tol)
                acc[ok] += p[nb[ok]]
        return acc / acc.sum(axis=1, keepdims=True)

    def labels(self, use_inference: bool = True) -> dict[tuple[int, int], int]:
        out = self.infer(use_inference)
        return {(int(i), int(j)): int(c) for (i, j), c in zip(out["ij"], out["label"])}

    # ---- images and export -------------------------------------------------------------------
    def image(self, inferred: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """RGB image (rows = second axis, flipped so that it points up; columns = first axis) of
        the labels, black where empty, and the cell index (i, j) of the image's bottom-left pixel."""
        inf = inferred if inferred is not None else self.infer()
        if len(inf["label"]) == 0:
            return np.zeros((1, 1, 3), np.uint8), np.zeros(2, np.int64)
        ij = inf["ij"]
        lo, hi = ij.min(axis=0), ij.max(axis=0)
        img = np.zeros((hi[1] - lo[1] + 1, hi[0] - lo[0] + 1, 3), np.uint8)
        img[hi[1] - ij[:, 1], ij[:, 0] - lo[0]] = label_colors()[inf["label"]]
        return img, lo

    def export(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``<path>.png`` (label colours) and ``<path>.json`` (legend, geometry, and every
        cell's label and entropy). Returns both paths."""
        import cv2

        base = Path(path)
        if base.suffix.lower() in (".png", ".json"):
            base = base.with_suffix("")
        png, js = base.with_suffix(".png"), base.with_suffix(".json")
        inf = self.infer()
        img, lo = self.image(inf)
        base.parent.mkdir(parents=True, exist_ok=True)
        tmp = png.with_name(png.name + ".tmp.png")
        if not cv2.imwrite(str(tmp), img[:, :, ::-1]):
            raise SemmapError(f"{png}: cannot write the grid image")
        tmp.replace(png)
        present = sorted({int(c) for c in inf["label"]})
        lut = label_colors()
        legend = {classes.class_name(c): [int(x) for x in lut[c]] for c in present}
        doc = {
            "resolution": self.resolution, "up_axis": self.cfg.up_axis,
            "image": png.name,
            "image_origin_cell": [int(lo[0]), int(lo[1])],
            "image_note": "pixel (col, row) = cell (lo_i + col, hi_j - row); cell (i, j) covers "
                          "[i*res, (i+1)*res) x [j*res, (j+1)*res) of the map's horizontal axes",
            "thresholds": {"entropy_low": self.cfg.entropy_low, "entropy_high": self.cfg.entropy_high,
                           "entropy": "Shannon entropy / log(K), K = %d classes" % classes.NUM_CLASSES},
            "legend": legend,
            "cells": [[int(i), int(j), classes.class_name(int(c)), round(float(h), 4)]
                      for (i, j), c, h in zip(inf["ij"], inf["label"], inf["entropy"])],
        }
        atomic_write_text(js, json.dumps(doc))
        return png, js


def label_accuracy(predicted: dict[tuple[int, int], int], truth: dict[tuple[int, int], int]) -> dict[str, float]:
    """Accuracy over the cells both the map and the truth occupy (the paper's measure: its
    ground truth labels the map's non-empty cells), plus how much of each the other covers."""
    common = predicted.keys() & truth.keys()
    match = sum(predicted[k] == truth[k] for k in common)
    return {"accuracy": match / len(common) if common else float("nan"), "cells": len(common),
            "matching": int(match), "map_cells": len(predicted),
            "outside_truth": (len(predicted) - len(common)) / len(predicted) if predicted else 0.0}
