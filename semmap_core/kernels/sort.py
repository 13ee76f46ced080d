"""SORT's compiled per-track filter steps (``sort_predict``, ``sort_iou``, ``unique_matches``,
``sort_update``, ``boxes_of_states``, ``states_of_boxes``).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .common import _JIT


@nb.njit(**_JIT)
def _box_of_state(x, out, i):
    # xyxy of state row i (w = sqrt(s * r), h = s / w); NaN where s * r < 0, as the reference
    w = np.sqrt(x[i, 2] * x[i, 3])
    h = x[i, 2] / w
    out[i, 0] = x[i, 0] - w / 2.0
    out[i, 1] = x[i, 1] - h / 2.0
    out[i, 2] = x[i, 0] + w / 2.0
    out[i, 3] = x[i, 1] + h / 2.0


@nb.njit(**_JIT)
def _z_of_box(boxes, j):
    # measurement [u, v, s, r] of xyxy row j, in the reference's operation order (h = 0: inf / nan)
    w = boxes[j, 2] - boxes[j, 0]
    h = boxes[j, 3] - boxes[j, 1]
    return boxes[j, 0] + w / 2.0, boxes[j, 1] + h / 2.0, w * h, w / h


@nb.njit(**_JIT)
def states_of_boxes(boxes):
    """New tracks' states (N, 7) of xyxy ``boxes`` (N, >= 4): the measurement, zero velocity."""
    x = np.zeros((boxes.shape[0], 7))
    for j in range(boxes.shape[0]):
        x[j, 0], x[j, 1], x[j, 2], x[j, 3] = _z_of_box(boxes, j)
    return x


@nb.njit(**_JIT)
def boxes_of_states(x):
    """xyxy boxes (N, 4) of states (N, 7)."""
    out = np.empty((x.shape[0], 4))
    for i in range(x.shape[0]):
        _box_of_state(x, out, i)
    return out


@nb.njit(**_JIT)
def sort_predict(x, P, q, m, tsu, streak):
    """Predict every track in place: states ``x`` (N, 7), covariances ``P`` (N, 7, 7) (+ diagonal
    ``q``), counters ``m`` (N, 3) (frames since update in column ``tsu``: +1, the streak in
    ``streak`` reset when that was > 0). An area velocity that would make the area non-positive is
    zeroed first. Returns the predicted xyxy boxes (N, 4)."""
    n = x.shape[0]
    pred = np.empty((n, 4))
    fp = np.empty((7, 7))
    for i in range(n):
        if x[i, 6] + x[i, 2] <= 0:
            x[i, 6] = 0.0
        for r in range(3):
            x[i, r] = x[i, r] + x[i, r + 4]
        for r in range(7):  # F P
            for c in range(7):
                fp[r, c] = P[i, r, c] + P[i, r + 4, c] if r < 3 else P[i, r, c]
        for r in range(7):  # (F P) F^T + Q
            for c in range(7):
                P[i, r, c] = fp[r, c] + fp[r, c + 4] if c < 3 else fp[r, c]
            P[i, r, r] += q[r]
        if m[i, tsu] > 0:
            m[i, streak] = 0
        m[i, tsu] += 1
        _box_of_state(x, pred, i)
    return pred


@nb.njit(**_JIT)
def sort_iou(dets, trks):
    """IoU (D, T) of xyxy boxes without +1, in the reference's operation order; 0 where it is not
    finite (zero-area boxes: 0 / 0)."""
    out = np.empty((dets.shape[0], trks.shape[0]))
    for d in range(dets.shape[0]):
        area_d = (dets[d, 2] - dets[d, 0]) * (dets[d, 3] - dets[d, 1])
        for t in range(trks.shape[0]):
            wh = (max(0.0, min(dets[d, 2], trks[t, 2]) - max(dets[d, 0], trks[t, 0]))
                  * max(0.0, min(dets[d, 3], trks[t, 3]) - max(dets[d, 1], trks[t, 1])))
            area_t = (trks[t, 2] - trks[t, 0]) * (trks[t, 3] - trks[t, 1])
            v = wh / (area_d + area_t - wh)
            out[d, t] = v if np.isfinite(v) else 0.0
    return out


@nb.njit(**_JIT)
def _inv4(p, r_diag, s, out):
    """(P[:4, :4] + diag(r_diag))^-1 by Gauss-Jordan with partial pivoting (``s`` (4, 8) scratch)."""
    for r in range(4):
        for c in range(4):
            s[r, c] = p[r, c] + (r_diag[r] if r == c else 0.0)
            s[r, c + 4] = 1.0 if r == c else 0.0
    for c in range(4):
        piv = c
        for r in range(c + 1, 4):
            if abs(s[r, c]) > abs(s[piv, c]):
                piv = r
        if piv != c:
            for k in range(8):
                s[c, k], s[piv, k] = s[piv, k], s[c, k]
        d = s[c, c]
        for k in range(8):
            s[c, k] /= d
        for r in range(4):
            if r != c:
                f = s[r, c]
                for k in range(8):
                    s[r, k] -= f * s[c, k]
    for r in range(4):
        for c in range(4):
            out[r, c] = s[r, c + 4]
    return out


@nb.njit(**_JIT)
def unique_matches(iou, threshold):
    """The reference's shortcut before the assignment solver: when every detection and every
    track has at most one IoU above ``threshold`` and some pair has one, those pairs are the
    matches ((K, 2) detection, track rows, detection order); otherwise an empty (0, 2) array and
    False (solve the assignment)."""
    nd, nt = iou.shape
    per_track = np.zeros(nt, dtype=np.int64)
    out = np.empty((min(nd, nt), 2), dtype=np.int64)
    k = 0
    for d in range(nd):
        row = 0
        for t in range(nt):
            if iou[d, t] > threshold:
                row += 1
                per_track[t] += 1
                if row > 1 or per_track[t] > 1:
                    return out[:0], False
                out[k, 0], out[k, 1] = d, t
                k += 1
    return out[:k].copy(), k > 0


@nb.njit(**_JIT)
def sort_update(x, P, r_diag, trk, boxes):
    """Kalman update in place of tracks ``trk`` with xyxy ``boxes`` (one row each), measurement
    noise diagonal ``r_diag``: K = P H^T S^-1, x += K (z - H x), Joseph form
    P = (I - K H) P (I - K H)^T + K R K^T."""
    k_gain = np.empty((7, 4))
    s = np.empty((4, 8))
    s_inv = np.empty((4, 4))
    a = np.empty((7, 7))
    ap = np.empty((7, 7))
    for j in range(len(trk)):
        i = trk[j]
        z = _z_of_box(boxes, j)
        s_inv = _inv4(P[i], r_diag, s, s_inv)
        for r in range(7):
            for c in range(4):
                acc = 0.0
                for t in range(4):
                    acc += P[i, r, t] * s_inv[t, c]
                k_gain[r, c] = acc
        y = (z[0] - x[i, 0], z[1] - x[i, 1], z[2] - x[i, 2], z[3] - x[i, 3])
        for r in range(7):
            acc = 0.0
            for t in range(4):
                acc += k_gain[r, t] * y[t]
            x[i, r] += acc
        for r in range(7):  # A = I - K H
            for c in range(7):
                a[r, c] = (1.0 if r == c else 0.0) - (k_gain[r, c] if c < 4 else 0.0)
        for r in range(7):  # A P
            for c in range(7):
                acc = 0.0
                for t in range(7):
                    acc += a[r, t] * P[i, t, c]
                ap[r, c] = acc
        for r in range(7):  # A P A^T + K R K^T
            for c in range(7):
                acc = 0.0
                for t in range(7):
                    acc += ap[r, t] * a[c, t]
                for t in range(4):
                    acc += k_gain[r, t] * r_diag[t] * k_gain[c, t]
                P[i, r, c] = acc
