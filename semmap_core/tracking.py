"""SORT (Bewley et al. 2016): a constant-velocity Kalman filter per track on the box state
[u, v, s, r, u', v', s'] (centre, area, aspect ratio; r has no velocity), IoU association by
optimal assignment, and track birth/death by ``min_hits`` / ``max_age``.

The numbers follow the reference implementation so that ``update_arrays`` reproduces its output on
MOT15 (boxes to 0.01 px, ids up to a permutation): P0 = diag(10, 10, 10, 10, 1e4, 1e4, 1e4),
Q = diag(1, 1, 1, 1, 0.01, 0.01, 1e-4), R = diag(1, 1, 10, 10), Joseph-form covariance update,
the area velocity zeroed when it would make the area non-positive, tracks whose predicted box is
not finite dropped, the "unique overlap" shortcut before the assignment solver, and the output
rule (updated this frame and hit_streak >= min_hits, or still within the first min_hits frames).

Unlike the reference all tracks live in stacked numpy arrays, predicted, compared and updated by
compiled loops (``kernels.sort``: a frame is some 30 tiny matrix operations per track, whose
numpy call overhead was most of the time), which makes this several times faster (see
``semmap bench core_stages``).

``Sort.update(list[Detection])`` is the pipeline's entry point (paper 3.3): every detection is
returned (class, score, source, dynamic flag, class scores and its own box kept) with the id of its
confirmed track, or ``NO_TRACK`` while its track is unconfirmed or when its box cannot be tracked.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from .kernels import sort as ksort
from .errors import RecordingError
from .frame import NO_TRACK, Detection

_Q_DIAG = np.array([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.0001])
_R_DIAG = np.array([1.0, 1.0, 10.0, 10.0])
_P0 = np.diag([10.0, 10.0, 10.0, 10.0, 10000.0, 10000.0, 10000.0])
_ID, _TSU, _STREAK = range(3)  # columns of Sort._m


class Sort:
    """Multi-object tracker. ``cfg`` is a ``TrackingConfig`` (max_age, min_hits, iou_threshold)."""

    def __init__(self, cfg) -> None:
        self.max_age = int(cfg.max_age)
        self.min_hits = int(cfg.min_hits)
        self.iou_threshold = float(cfg.iou_threshold)
        self.reset()

    def reset(self) -> None:
        self.frame_count = 0
        self._next_id = 1  # ids start at 1 (MOT convention, as the reference outputs)
        self._x = np.zeros((0, 7))
        self._P = np.zeros((0, 7, 7))
        # per-track counters in one array (one fancy-index / concatenate instead of three):
        # columns _ID, _TSU (frames since the last update), _STREAK (consecutive updates)
        self._m = np.zeros((0, 3), dtype=np.int64)

    @property
    def num_tracks(self) -> int:
        return len(self._m)

    # ---- one frame ------------------------------------------------------------------------------
    def _step(self, dets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one frame with (N, >=4) xyxy detections.

        Returns ``(track_of_det (N,) index into the post-update track arrays, confirmed (N,) bool)``.
        """
        self.frame_count += 1
        n_det = len(dets)
        if len(self._m):
            self._predict()
        n_trk = len(self._m)

        matches = np.zeros((0, 2), dtype=np.int64)
        if n_det and n_trk:
            # zero-area boxes give 0 / 0 (the reference would crash there): IoU 0
            iou = ksort.sort_iou(np.ascontiguousarray(dets[:, :4]), self._pred)
            matches, unique = ksort.unique_matches(iou, self.iou_threshold)
            rejected = matches[:0, 0]
            if not unique:
                rows, cols = linear_sum_assignment(-iou)
                matches = np.stack([rows, cols], axis=1)
                good = iou[rows, cols] >= self.iou_threshold
                # the reference appends detections of rejected pairs after the never-matched ones
                rejected = matches[~good, 0]
                matches = matches[good]
        else:
            rejected = np.zeros(0, dtype=np.int64)

        track_of_det = np.full(n_det, -1, dtype=np.int64)
        if len(matches):
            self._kalman_update(matches[:, 1], dets[matches[:, 0]])
            track_of_det[matches[:, 0]] = matches[:, 1]
        matched_mask = np.zeros(n_det, dtype=bool)
        matched_mask[matches[:, 0]] = True
        matched_mask[rejected] = True
        new = np.concatenate([np.nonzero(~matched_mask)[0], rejected])
        if len(new):
            track_of_det[new] = self._birth(dets[new])

        updated = self._m[:, _TSU] < 1
        confirmed_trk = updated & ((self._m[:, _STREAK] >= self.min_hits) | (self.frame_count <= self.min_hits))
        confirmed = confirmed_trk[track_of_det] if n_det else np.zeros(0, dtype=bool)
        self._confirmed_trk = confirmed_trk
        return track_of_det, confirmed

    def _cull(self) -> None:
        """Drop tracks unseen for more than max_age frames."""
        keep = np.nonzero(self._m[:, _TSU] <= self.max_age)[0]
        if len(keep) != len(self._m):
            self._take(keep)

    def _take(self, idx: np.ndarray) -> None:
        self._x = self._x[idx]
        self._P = self._P[idx]
        self._m = self._m[idx]

    def _predict(self) -> None:
        pred = ksort.sort_predict(self._x, self._P, _Q_DIAG, self._m, _TSU, _STREAK)
        ok = np.isfinite(pred).all(axis=1)
        if not ok.all():
            keep = np.nonzero(ok)[0]
            self._take(keep)
            pred = pred[keep]
        self._pred = pred

    def _kalman_update(self, trk: np.ndarray, boxes: np.ndarray) -> None:
        """Update tracks ``trk`` with their matched xyxy ``boxes``."""
        ksort.sort_update(self._x, self._P, _R_DIAG, np.ascontiguousarray(trk, dtype=np.int64),
                            np.ascontiguousarray(boxes[:, :4], dtype=np.float64))
        self._m[trk, _TSU] = 0
        self._m[trk, _STREAK] += 1

    def _birth(self, boxes: np.ndarray) -> np.ndarray:
        n = len(boxes)
        first = len(self._m)
        self._x = np.concatenate([self._x, ksort.states_of_boxes(np.ascontiguousarray(boxes, dtype=np.float64))])
        self._P = np.concatenate([self._P, np.broadcast_to(_P0, (n, 7, 7))])
        m = np.zeros((n, 3), dtype=np.int64)
        m[:, _ID] = np.arange(self._next_id, self._next_id + n)
        self._next_id += n
        self._m = np.concatenate([self._m, m])
        return np.arange(first, first + n)

    # ---- public entry points --------------------------------------------------------------------
    def update_arrays(self, dets: np.ndarray | None = None) -> np.ndarray:
        """Reference semantics: (N, 5) [x1, y1, x2, y2, score] -> (M, 5) [x1, y1, x2, y2, id] of the
        confirmed tracks updated this frame, boxes = filter state after the update, rows in the
        reference's order (last created track first). Call it for every frame, empty ones too."""
        dets = np.zeros((0, 5)) if dets is None else np.asarray(dets, dtype=float)
        if dets.size == 0:
            dets = np.zeros((0, 5))
        elif dets.ndim != 2 or dets.shape[1] < 4:
            raise ValueError(f"SORT detections must be (N, 5) x1, y1, x2, y2, score; got shape {dets.shape}")
        self._step(dets)
        out_idx = np.nonzero(self._confirmed_trk)[0][::-1]
        out = np.empty((len(out_idx), 5))
        if len(out_idx):
            out[:, :4] = ksort.boxes_of_states(self._x[out_idx])
            out[:, 4] = self._m[out_idx, _ID]
        self._cull()
        return out

    def update(self, dets: list[Detection]) -> list[Detection]:
        """Track one frame's detections (call it for every frame, also with an empty list).

        Returns a copy of every input detection, in input order, with ``track_id`` set to its
        confirmed track's id or ``NO_TRACK``. A box that is not finite or has no area is not given
        to the filter (it would poison it) and comes back with ``NO_TRACK``.
        """
        boxes = np.array([d.box for d in dets], dtype=float).reshape(-1, 4)
        ok = np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        ok_idx = np.nonzero(ok)[0]
        track_of_det, confirmed = self._step(boxes[ok_idx])
        ids = np.full(len(dets), NO_TRACK, dtype=np.int64)
        if len(ok_idx):
            ids[ok_idx] = np.where(confirmed, self._m[track_of_det, _ID], NO_TRACK)
        self._cull()
        return [dataclasses.replace(d, box=np.array(d.box, dtype=float), track_id=int(i))
                for d, i in zip(dets, ids)]


def read_mot_detections(path: str | Path) -> list[np.ndarray]:
    """A MOT-challenge ``det.txt`` (``frame,id,x,y,w,h,score,...``, frames from 1) as one (N, 5)
    xyxy+score array per frame 1..last, frames without detections included (SORT must see them)."""
    try:
        d = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise RecordingError(path, f"not a MOT detection file: {exc}") from None
    if d.size == 0:
        return []
    if d.shape[1] < 7 or not np.isfinite(d[:, :7]).all() or d[:, 0].min() < 1:
        raise RecordingError(path, "MOT rows must be frame,id,x,y,w,h,score,... with frames from 1")
    frame = d[:, 0].astype(int)
    order = np.argsort(frame, kind="stable")
    d, frame = d[order], frame[order]
    bounds = np.searchsorted(frame, np.arange(1, frame.max() + 2))
    out = []
    for i in range(frame.max()):
        x = d[bounds[i]:bounds[i + 1], 2:7].copy()
        x[:, 2:4] += x[:, 0:2]
        out.append(x)
    return out


__all__ = ["Sort", "read_mot_detections"]
