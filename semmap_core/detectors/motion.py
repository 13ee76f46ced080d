"""Moving-object detector for a moving camera, after Yi et al., CVPRW 2013 ("fastMCD").

Per frame: grayscale, 5x5 median blur, KLT tracking of a regular point grid from the previous
frame, a robust homography current -> previous (camera-motion compensation), then a dual-mode
single-Gaussian background model on 4x4-pixel blocks:

* two Gaussians per block (mean, variance, age): the *apparent* model 0 and a *candidate* 1;
* before the update, the models are warped into the current view: each block centre is mapped
  by the homography into the previous model grid and mixed from the (up to) four nearest blocks
  with bilinear weights; the variance also takes the spread of the mixed means; a variance
  floor; blocks that come from the image border (or outside it) are reset; ages decay where
  the variance is huge;
* the older of the two models becomes the apparent one (age-based swap), the block mean is
  matched against apparent, then candidate (squared distance < 2 sigma^2), otherwise the
  candidate is re-initialised from the observation;
* foreground where (I - mu_0)^2 > 4 sigma_0^2 for blocks whose apparent model is older than 1.

The foreground mask then goes through connected components; boxes larger than ``min_area``
(paper: 1000 px) become "moving object" detections.

``BlockModel`` reproduces the reference C++ (``prob_model.hpp`` of the fastMCD code) given the
homographies: on ``shared/oracles/fastmcd_probmodel.npz`` every mask pixel agrees and the model
state agrees to float rounding. Places where this module differs from the reference, and why:

1. Grayscale: the reference applies ``CV_RGB2GRAY`` to OpenCV's BGR frames (red and blue weights
   swapped); we convert the RGB frame correctly. Only the input image differs, not the model.
2. Tracked points: the reference tracks ``(W/32)*(H/24)`` points of which only
   ``(W/32-1)*(H/24-1)`` are grid points (the rest are stale entries of its buffer); we track
   exactly the grid points, at the same positions (cell centres of a 32x24 grid).
3. Homography fit: OpenCV's USAC (``USAC_FAST``, a LO-RANSAC) by default instead of plain
   RANSAC, same 1 px threshold: on 7-Scenes frames 60-99 it leaves 49 % of the tracks within
   1 px against RANSAC's 45 %, in 0.6 ms instead of 8.7 ms of CPU per frame pair;
   ``homography_method = "ransac"`` restores the reference. Like the reference, fewer
   than 10 tracked points give the identity and a failed fit keeps the previous homography.
4. Vectorised over blocks (numpy + OpenCV, float32 state like the reference). C++ promotes
   ``pow(float, int)`` to double; a float32 square is the same correctly rounded value, so only
   exact ties could differ. Block max/min replace the reference's per-pixel loop for the
   observed variance (the largest squared deviation in a block is at its darkest or brightest
   pixel): same value. Blocks whose warped position has no in-grid neighbour keep their
   previous warped mean, as in the reference (which does not overwrite them).
5. The reference leaves the right/bottom ``W mod 4`` / ``H mod 4`` pixels outside every block;
   so do we (they are never foreground).
6. Exposure compensation (``exposure_compensation``, on by default; not in the reference): the
   warped model means are rescaled by the image's global brightness gain, see
   ``_compensate_exposure``, and the previous image is brightness-matched before KLT (which
   assumes constant brightness). Without it the auto-exposure of the IST lab camera turns whole
   walls into foreground whenever a dark-clothed person enters.
7. The detector re-initialises when the image size changes or the frame index goes backwards
   (a replay); the reference has no such notion.
8. Boxes: the reference stops at the mask. We open the mask (``open_px`` = 2: removes the thin
   lines of misaligned edges and the speckle that otherwise chains separate movers into one
   box), optionally close it (``close_px``, off by default: closing merged nearby people), then
   take the boxes of 8-connected blobs (outer contours). "Enclosing more than 1000 pixels"
   (paper, section 5) is read as the box area w*h > min_area. The score is the fraction of
   foreground pixels in the box (the reference has no confidence; fusion weights boxes by score).
9. Static-world check (``static_check``, not in the reference): a homography compensates the
   camera's rotation only, so near geometry seen from a translating camera moves in the image
   (parallax) and is flagged. With depth and poses the flagged pixels can be tested directly:
   each one's 3D point is projected into a frame ``static_check_gap`` seconds earlier; a static
   surface lands on the depth that frame measured, a mover does not. A box whose flagged pixels
   mostly land on their own surface (fraction >= ``static_check``) is static geometry and dropped
   (see ``StaticWorldCheck``).
10. Working resolution (``working_width``, 640 px by default; not in the reference): an image
   wider than it is shrunk (INTER_AREA) before everything above, depth by nearest neighbour with
   the pinhole scaled alike for the static-world check, and the boxes are scaled back to the
   camera's pixels. The model's cost grows with pixels, and its pixel parameters (blocks, grid,
   KLT window, opening, ``min_area``) are the reference's for 640x480 images: at 1280x720 the
   unscaled detector took about 5x the time and flagged far more static texture (docs/decisions.md).
"""
from __future__ import annotations

import logging
from dataclasses import replace

import cv2
import numpy as np

from .. import classes
from ..kernels import motion as km
from ..config import MotionConfig, PipelineConfig, rebuild_paths
from ..frame import Detection, Frame, Intrinsics
from .base import Detector

log = logging.getLogger("semmap.motion")


class BlockModel:
    """The dual-mode single-Gaussian model on ``block``x``block`` pixel blocks (reference core)."""

    def __init__(self, cfg: MotionConfig, shape: tuple[int, int]):
        self.cfg = cfg
        self.block = int(cfg.block_size)
        h, w = shape
        self.mh, self.mw = h // self.block, w // self.block
        if self.mh < 3 or self.mw < 3:
            raise ValueError(f"image {w}x{h} is too small for {self.block}px blocks")
        z = np.zeros((2, self.mh, self.mw), np.float32)
        self.mean, self.var, self.age = z.copy(), z.copy(), z.copy()
        self.mean_t, self.var_t, self.age_t = z.copy(), z.copy(), z.copy()
        b = self.block
        jj, ii = np.mgrid[0:self.mh, 0:self.mw].astype(np.float32)
        self._X = (b * ii + b / 2.0).astype(np.float32)  # block centres, current view
        self._Y = (b * jj + b / 2.0).astype(np.float32)

    # ---- the reference's two steps ------------------------------------------------------------
    def init(self, gray: np.ndarray) -> None:
        self.motion_compensate(np.eye(3))
        self.update(gray)

    def motion_compensate(self, H: np.ndarray) -> None:
        """Warp the model into the current view; ``H`` maps current pixels to previous ones.

        Each block centre is mapped by H (in double, each step stored as float, as the
        reference) into the previous model; its mean, variance and age are the bilinear mean of
        the 4 block centres around it (a neighbour counts only inside the grid; the variance also
        takes the spread of the means, ``var_interpolate``). A block with no in-grid neighbour
        keeps its previous warped state, as in the reference. Then: variance floor
        (``min_var``); blocks warped from the border are reset (``init_var``, age 0); the age of
        a block whose warped variance exploded (a bad warp) decays (``age_decay``,
        ``var_noise``), capped at ``max_age``. Compiled (``kernels.motion.warp_block_model``): as
        numpy temporaries over the ~19,000 blocks of a 640x480 image it was a quarter of the
        detector's time."""
        c = self.cfg
        f = np.float32
        self.mean_t, self.var_t, self.age_t = km.warp_block_model(
            np.asarray(H, dtype=np.float64).reshape(9), self._X, self._Y, f(self.block), self.mean, self.var,
            self.age, self.mean_t, self.var_t, self.age_t, f(c.var_interpolate), f(c.min_var), f(c.init_var),
            f(c.age_decay), f(c.var_noise), f(c.max_age))

    def block_means(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(float32 image cropped to whole blocks, per-block mean). INTER_AREA with an integer
        factor is the exact bxb average."""
        b = self.block
        gf = gray[:self.mh * b, :self.mw * b].astype(np.float32)
        return gf, cv2.resize(gf, (self.mw, self.mh), interpolation=cv2.INTER_AREA)

    def update(self, gray: np.ndarray, means: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Update with the current image; returns the foreground mask (uint8 0/255, image size).
        ``means``: ``block_means(gray)`` when the caller already has it."""
        c, b, mh, mw = self.cfg, self.block, self.mh, self.mw
        H, W = gray.shape
        g8 = gray[:mh * b, :mw * b]
        gf, cur = means if means is not None else self.block_means(gray)
        # Block max / min: a bxb dilation / erosion anchored at the block's top-left pixel.
        kernel = np.ones((b, b), np.uint8)
        bmax = cv2.dilate(g8, kernel, anchor=(0, 0))[::b, ::b].astype(np.float32)
        bmin = cv2.erode(g8, kernel, anchor=(0, 0))[::b, ::b].astype(np.float32)
        mean_t, var_t, age_t = self.mean_t, self.var_t, self.age_t
        # Age-based swap: the older model (ties: the candidate, as in the reference's `>=`) becomes
        # the apparent one; the other restarts from the observation.
        swap = age_t[1] >= age_t[0]
        for arr, restart in ((mean_t, cur), (var_t, np.float32(c.init_var)), (age_t, np.float32(0.0))):
            old1 = arr[1].copy()
            arr[0] = np.where(swap, old1, arr[0])
            arr[1] = np.where(swap, restart, arr[1])
        thr = np.float32(c.match_threshold)
        m0 = (cur - mean_t[0]) ** 2 < thr * var_t[0]
        m1 = ~m0 & ((cur - mean_t[1]) ** 2 < thr * var_t[1])
        # no match: the candidate restarts (age 0) and takes the observation
        age_t[1] = np.where(~m0 & ~m1, np.float32(0.0), age_t[1])
        match1 = ~m0
        one = np.float32(1.0)
        # Mean: the matched model learns with rate 1/(age+1); the other keeps its warped state.
        a = np.where(match1, age_t[1], age_t[0])
        mt = np.where(match1, mean_t[1], mean_t[0])
        vt = np.where(match1, var_t[1], var_t[0])
        alpha = a / (a + one)
        learned = np.where(a < 1, cur, alpha * mt + (one - alpha) * cur)
        new_mean = mean_t.copy()
        new_mean[1] = np.where(match1, learned, mean_t[1])
        new_mean[0] = np.where(match1, mean_t[0], learned)
        # Variance: the largest squared deviation of a block pixel from the matched mean
        # (= from the block's darkest or brightest pixel).
        obs_var = np.maximum((bmax - learned) ** 2, (learned - bmin) ** 2)
        v = np.where(a == 0, np.maximum(obs_var, np.float32(c.init_var)),
                     np.maximum(alpha * vt + (one - alpha) * obs_var, np.float32(c.min_var)))
        age_new = np.minimum(a + one, np.float32(c.max_age))
        new_var, new_age = var_t.copy(), age_t.copy()
        new_var[1] = np.where(match1, v, var_t[1])
        new_var[0] = np.where(match1, var_t[0], v)
        new_age[1] = np.where(match1, age_new, age_t[1])
        new_age[0] = np.where(match1, age_t[0], age_new)
        self.mean, self.var, self.age = new_mean, new_var, new_age
        # Foreground: squared distance to the updated apparent mean against 4x the warped
        # apparent variance, only where the apparent model is older than one frame.
        thr_fg = np.where(age_t[0] > 1, np.float32(c.fg_threshold) * var_t[0], np.float32(np.inf))
        up = (mw * b, mh * b)
        mean_full = cv2.resize(new_mean[0], up, interpolation=cv2.INTER_NEAREST)
        thr_full = cv2.resize(thr_fg.astype(np.float32), up, interpolation=cv2.INTER_NEAREST)
        d = cv2.subtract(gf, mean_full)
        fg = cv2.compare(cv2.multiply(d, d), thr_full, cv2.CMP_GT)
        if fg.shape == (H, W):
            return fg
        mask = np.zeros((H, W), np.uint8)
        mask[:mh * b, :mw * b] = fg
        return mask

    def state(self) -> np.ndarray:
        """(2 models, (mean, var, age), mh, mw) float32, the layout of the oracle file."""
        return np.stack([np.stack([self.mean[m], self.var[m], self.age[m]]) for m in (0, 1)])


class GridKLT:
    """Tracks a regular point grid from the previous frame and fits a robust homography."""

    def __init__(self, cfg: MotionConfig, shape: tuple[int, int]):
        self.cfg = cfg
        h, w = shape
        gw, gh = int(cfg.grid_step_x), int(cfg.grid_step_y)
        xs = np.arange(w // gw - 1) * gw + gw // 2
        ys = np.arange(h // gh - 1) * gh + gh // 2
        gx, gy = np.meshgrid(xs, ys)
        self.grid = np.stack([gx.ravel(), gy.ravel()], 1).astype(np.float32).reshape(-1, 1, 2)
        self.H = np.eye(3)
        self.tracked = 0

    def homography(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        """Homography mapping current-frame pixels to previous-frame pixels."""
        c = self.cfg
        if len(self.grid) < c.min_points:  # image smaller than a few grid cells
            self.tracked = 0
            self.H = np.eye(3)
            return self.H
        win = int(c.klt_window)
        nxt, status, _err = cv2.calcOpticalFlowPyrLK(
            prev, cur, self.grid, None, winSize=(win, win), maxLevel=int(c.klt_levels),
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03))
        ok = status.ravel() == 1 if status is not None else np.zeros(len(self.grid), bool)
        self.tracked = int(ok.sum())
        if self.tracked < c.min_points:
            self.H = np.eye(3)  # too few tracks: assume no motion (as the reference)
            return self.H
        method = cv2.USAC_FAST if c.homography_method == "usac" else cv2.RANSAC
        H, _inl = cv2.findHomography(nxt[ok], self.grid[ok], method, float(c.ransac_threshold))
        if H is not None and np.all(np.isfinite(H)):
            self.H = H
        # else keep the previous homography, as the reference does when the fit fails
        return self.H


class StaticWorldCheck:
    """Drops motion boxes whose flagged pixels are static geometry (module docstring, item 9).

    Keeps the depth and pose of the last ``static_check_gap`` seconds of frames; a frame without a
    finite pose (or none old enough) leaves every box in place."""

    MAX_SAMPLES = 1500  # flagged pixels tested per box (evenly thinned): enough for a fraction

    def __init__(self) -> None:
        self._past: list[tuple[float, np.ndarray, np.ndarray]] = []  # (time, depth, camera_from_world)

    def reset(self) -> None:
        self._past = []

    def _reference(self, t: float, gap: float):
        best = None
        for rec in self._past:
            if t - rec[0] >= gap:
                best = rec  # the newest frame at least ``gap`` old
        return best

    def push(self, frame: Frame, gap: float) -> None:
        T = frame.world_from_camera
        if T is None or not np.all(np.isfinite(T)):
            return
        self._past.append((float(frame.timestamp), frame.depth, np.linalg.inv(np.asarray(T, float))))
        # keep one frame older than the gap, drop the rest beyond it
        while len(self._past) > 2 and float(frame.timestamp) - self._past[1][0] >= gap:
            self._past.pop(0)

    def static_fraction(self, frame: Frame, mask: np.ndarray, box: np.ndarray, gap: float, tol: float) -> float | None:
        """Fraction of the box's flagged pixels with valid depth whose 3D point lands on the
        surface the reference frame measured (within ``tol`` x depth, at least 5 cm), or None."""
        T = frame.world_from_camera
        ref = self._reference(float(frame.timestamp), gap)
        if ref is None or T is None or not np.all(np.isfinite(T)):
            return None
        _, ref_depth, ref_from_world = ref
        x0, y0, x1, y1 = (int(v) for v in box)
        vs, us = np.nonzero(mask[y0:y1, x0:x1])
        z = frame.depth[vs + y0, us + x0]
        ok = z > 0
        if ok.sum() < 20:
            return None
        us, vs, z = us[ok] + x0, vs[ok] + y0, z[ok].astype(np.float64)
        if len(z) > self.MAX_SAMPLES:
            k = np.linspace(0, len(z) - 1, self.MAX_SAMPLES).astype(np.int64)
            us, vs, z = us[k], vs[k], z[k]
        K = frame.intrinsics
        pc = np.column_stack([(us - K.cx) / K.fx * z, (vs - K.cy) / K.fy * z, z])
        M = ref_from_world @ np.asarray(T, float)  # reference camera from current camera
        q = pc @ M[:3, :3].T + M[:3, 3]
        front = q[:, 2] > 0.1
        u = np.floor(q[:, 0] / np.where(front, q[:, 2], 1.0) * K.fx + K.cx)
        v = np.floor(q[:, 1] / np.where(front, q[:, 2], 1.0) * K.fy + K.cy)
        h, w = ref_depth.shape
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        if inside.sum() < 20:
            return None
        d = ref_depth[v[inside].astype(np.int64), u[inside].astype(np.int64)].astype(np.float64)
        zq = q[inside, 2]
        valid = d > 0
        if valid.sum() < 20:
            return None
        same = np.abs(d[valid] - zq[valid]) <= np.maximum(tol * zq[valid], 0.05)
        return float(same.mean())


class MotionDetector(Detector):
    name = "motion"

    def __init__(self, cfg: MotionConfig):
        self.cfg = cfg
        self._prev: np.ndarray | None = None
        self._last_index: int | None = None
        self.model: BlockModel | None = None
        self.klt: GridKLT | None = None
        self.last_mask: np.ndarray | None = None  # for debugging views, at the working resolution
        self.gain = 1.0  # last exposure gain applied
        self.static = StaticWorldCheck()
        self.dropped_static = 0  # boxes dropped by the static-world check so far

    def reset(self) -> None:
        self._prev = None
        self._last_index = None
        self.model = None
        self.static.reset()

    def _gray(self, rgb: np.ndarray) -> np.ndarray:
        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        k = int(self.cfg.median_ksize)
        return cv2.medianBlur(g, k) if k > 1 else g

    def foreground(self, frame: Frame) -> np.ndarray:
        """The foreground mask of this frame (all zeros on the first frame of a sequence)."""
        gray = self._gray(frame.rgb)
        restart = (self.model is None or self._prev is None or self._prev.shape != gray.shape
                   or (self._last_index is not None and frame.index <= self._last_index))
        self._last_index = frame.index
        if restart:
            log.debug("motion model (re)initialised at frame %d", frame.index)
            self.static.reset()
            self.model = BlockModel(self.cfg, gray.shape)
            self.klt = GridKLT(self.cfg, gray.shape)
            self.model.init(gray)
            self._prev = gray
            self.last_mask = np.zeros(gray.shape, np.uint8)
            return self.last_mask
        prev = self._prev
        if self.cfg.exposure_compensation:
            # KLT assumes constant brightness: match the previous image's overall brightness first,
            # or an exposure step biases the flow and so the homography.
            ratio = cv2.mean(gray)[0] / max(cv2.mean(prev)[0], 1e-6)
            if abs(ratio - 1.0) >= self.cfg.exposure_deadband:
                prev = cv2.convertScaleAbs(prev, alpha=ratio)
        H = self.klt.homography(prev, gray)
        self.model.motion_compensate(H)
        means = self.model.block_means(gray)
        if self.cfg.exposure_compensation:
            self._compensate_exposure(means[1])
        mask = self.model.update(gray, means)
        self._prev = gray
        self.last_mask = mask
        return mask

    def _compensate_exposure(self, cur: np.ndarray) -> None:
        """Rescale the warped background means by the image's global brightness gain.

        Not in the reference: auto-exposure cameras (the IST lab recording, most webcams) change
        the overall brightness when a dark figure enters, and the block model then flags whole
        walls. The gain is the median, over blocks with an established model, of block mean /
        model mean, so moving objects (a minority of blocks) do not bias it. It corrects the
        model, not the image: the model keeps learning native images, which pulls any error in
        the gain back, and gains within ``exposure_deadband`` of 1 are ignored so noise cannot
        accumulate into a drift.
        """
        m = self.model  # cur: the current image's block means
        older = m.age_t[1] >= m.age_t[0]
        mu = np.where(older, m.mean_t[1], m.mean_t[0])
        age = np.maximum(m.age_t[0], m.age_t[1])
        ok = (age > 1) & (cur > 16) & (cur < 240) & (mu > 16) & (mu < 240)
        self.gain = 1.0
        if ok.sum() < 0.2 * ok.size:
            return
        gain = float(np.median(cur[ok] / mu[ok]))
        if not np.isfinite(gain) or abs(gain - 1.0) < self.cfg.exposure_deadband:
            return
        self.gain = gain
        m.mean_t *= np.float32(gain)

    def working_frame(self, frame: Frame) -> tuple[Frame, float, float]:
        """(the frame at the working resolution, x scale, y scale working / camera pixels); the
        frame itself when it is not wider than ``working_width``."""
        h, w = frame.rgb.shape[:2]
        ww = int(self.cfg.working_width)
        if ww <= 0 or w <= ww:
            return frame, 1.0, 1.0
        wh = max(1, int(round(h * ww / w)))
        sx, sy = ww / w, wh / h
        k = frame.intrinsics
        # Pixel centres: working pixel u' covers camera pixels around (u' + 0.5) / s - 0.5.
        intr = Intrinsics(ww, wh, k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5)
        rgb = cv2.resize(frame.rgb, (ww, wh), interpolation=cv2.INTER_AREA)
        depth = cv2.resize(frame.depth, (ww, wh), interpolation=cv2.INTER_NEAREST)  # no depth mixed across edges
        return replace(frame, rgb=rgb, depth=depth, intrinsics=intr, rgb_jpeg=None, depth_png=None, truth=None), sx, sy

    def detect(self, frame: Frame) -> list[Detection]:
        full = frame
        frame, sx, sy = self.working_frame(full)
        mask = self.foreground(frame)
        boxes = boxes_from_mask(mask, self.cfg)
        cfg = self.cfg
        if cfg.static_check > 0 and boxes:
            kept = []
            for b in boxes:
                f = self.static.static_fraction(frame, mask, b.box, cfg.static_check_gap, cfg.static_check_tolerance)
                if f is not None and f >= cfg.static_check:
                    self.dropped_static += 1
                    continue
                kept.append(b)
            boxes = kept
        if cfg.static_check > 0:
            self.static.push(frame, cfg.static_check_gap)
        if frame is not full:
            h, w = full.rgb.shape[:2]
            scale = np.array([sx, sy, sx, sy])
            for b in boxes:
                b.box = np.minimum(b.box / scale, [w, h, w, h])
        return boxes

    def set_config(self, cfg: MotionConfig | PipelineConfig) -> None:
        """Thresholds apply from the next frame; a changed ``rebuild`` field (block size, grid,
        working width) restarts the model."""
        if isinstance(cfg, PipelineConfig):
            cfg = cfg.detectors.motion
        rebuild = bool(rebuild_paths(self.cfg, cfg))
        self.cfg = cfg
        if self.model is not None:
            self.model.cfg = cfg
            self.klt.cfg = cfg
        if rebuild:
            self.reset()


def boxes_from_mask(mask: np.ndarray, cfg: MotionConfig) -> list[Detection]:
    """8-connected foreground blobs -> "moving object" boxes larger than min_area."""
    if not cv2.countNonZero(mask):
        return []
    work = mask
    # Opening first removes thin lines and speckles (edges a homography cannot align, sensor
    # noise) that would otherwise chain separate movers into one box; closing then joins the
    # fragments of one mover.
    for radius, op in ((int(cfg.open_px), cv2.MORPH_OPEN), (int(cfg.close_px), cv2.MORPH_CLOSE)):
        if radius > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * radius + 1, 2 * radius + 1))
            work = cv2.morphologyEx(work, op, kernel)
    # Outer contours give the 8-connected components' boxes ten times faster than a labelling
    # (a blob inside another's hole gets no box of its own: it lies inside that box anyway).
    contours, _ = cv2.findContours(work, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for cnt in contours:
        x, y, w, h = cv2.boundingRect(cnt)
        if w * h <= cfg.min_area:
            continue
        fill = cv2.countNonZero(mask[y:y + h, x:x + w]) / float(w * h)
        out.append(Detection(box=np.array([x, y, x + w, y + h], dtype=np.float64), score=fill,
                             class_id=classes.MOVING_OBJECT, source="motion", dynamic=True))
    out.sort(key=lambda d: (d.box[1], d.box[0]))  # stable, image order
    return out


def create(config: PipelineConfig) -> MotionDetector:
    return MotionDetector(config.detectors.motion)
