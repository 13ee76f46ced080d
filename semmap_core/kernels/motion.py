"""The motion detector's compiled loop: the block model's warp by the frame-to-frame homography
(``warp_block_model``).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .common import _JIT


@nb.njit(**_JIT)
def _block_index(f):
    # a block index from a float32 floor; a non-finite or absurd one (a degenerate homography)
    # becomes far off the grid, as numpy's int cast of such values does
    return np.int64(f) if np.isfinite(f) and abs(f) < 2.0 ** 62 else -(np.int64(1) << 62)


@nb.njit(**_JIT)
def warp_block_model(h, X, Y, b, mean, var, age, prev_mean, prev_var, prev_age,
                     var_interpolate, min_var, init_var, age_decay, var_noise, max_age):
    """The motion detector's block model warped into the current view (``motion.BlockModel.
    motion_compensate``, where the steps are explained), one block at a time with the array
    code's precision: the homography in float64, each step stored as float32. Returns the new
    warped ``(mean, var, age)``, each (2, mh, mw) float32."""
    mh, mw = X.shape
    one = np.float32(1.0)
    half = np.float32(0.5)
    mean_t = np.empty((2, mh, mw), dtype=np.float32)
    var_t = np.empty((2, mh, mw), dtype=np.float32)
    age_t = np.empty((2, mh, mw), dtype=np.float32)
    wk = np.empty(4, dtype=np.float32)
    ik = np.empty(4, dtype=np.int64)
    jk = np.empty(4, dtype=np.int64)
    for j in range(mh):
        for i in range(mw):
            x = np.float64(X[j, i])
            y = np.float64(Y[j, i])
            nw = np.float32(h[6] * x + h[7] * y + h[8])
            ni = np.float32((h[0] * x + h[1] * y + h[2]) / np.float64(nw)) / b
            nj = np.float32((h[3] * x + h[4] * y + h[5]) / np.float64(nw)) / b
            fi = np.floor(ni)
            fj = np.floor(nj)
            di = ni - (fi + half)
            dj = nj - (fj + half)
            idx_i = _block_index(fi)
            idx_j = _block_index(fj)
            adi = abs(di)
            adj = abs(dj)
            si = 1 if di > 0 else -1
            sj = 1 if dj > 0 else -1
            ik[0], jk[0], wk[0] = idx_i + si, idx_j, adi * (one - adj)
            ik[1], jk[1], wk[1] = idx_i, idx_j + sj, adj * (one - adi)
            ik[2], jk[2], wk[2] = idx_i + si, idx_j + sj, adi * adj
            ik[3], jk[3], wk[3] = idx_i, idx_j, (one - adi) * (one - adj)
            sum_w = np.float32(0.0)
            for k in range(4):
                if not (0 <= ik[k] < mw and 0 <= jk[k] < mh):
                    wk[k] = np.float32(0.0)
                    ik[k] = 0
                    jk[k] = 0
                sum_w += wk[k]
            border = idx_i < 1 or idx_i >= mw - 1 or idx_j < 1 or idx_j >= mh - 1
            for m in range(2):
                if sum_w > 0:
                    mu = np.float32(0.0)
                    ag = np.float32(0.0)
                    for k in range(4):
                        mu += wk[k] * mean[m, jk[k], ik[k]]
                        ag += wk[k] * age[m, jk[k], ik[k]]
                    mu = mu / sum_w
                    ag = ag / sum_w
                    va = np.float32(0.0)
                    for k in range(4):
                        d = mu - mean[m, jk[k], ik[k]]
                        va += wk[k] * (var[m, jk[k], ik[k]] + var_interpolate * (d * d))
                    va = va / sum_w
                else:  # no in-grid neighbour: the previous warped state stays
                    mu = prev_mean[m, j, i]
                    ag = prev_age[m, j, i]
                    va = prev_var[m, j, i]
                va = max(va, min_var)
                if va > var_noise:  # exp(0) = 1 exactly: most blocks skip the call
                    ag = ag * np.exp(-age_decay * (va - var_noise))
                ag = min(ag, max_age)
                mean_t[m, j, i] = mu
                var_t[m, j, i] = init_var if border else va
                age_t[m, j, i] = np.float32(0.0) if border else ag
    return mean_t, var_t, age_t
