"""TUM RGB-D benchmark folders: ``rgb.txt``, ``depth.txt`` (``timestamp filename`` lines),
optional ``groundtruth.txt`` (``timestamp tx ty tz qx qy qz qw``, camera-to-world).

- Depth PNGs are 16-bit with 5000 units per metre and already registered to colour.
- Colour and depth are associated as TUM's ``associate.py`` does: every pair closer than
  20 ms is a candidate, pairs are taken greedily by smallest time difference, each image used once.
- The ground-truth pose of a frame is interpolated at the *colour* timestamp (linear translation,
  slerp rotation) between the two bracketing ground-truth samples. A frame outside the ground
  truth's time span (TUM's mocap often starts late) is skipped, counted and reported.
- Intrinsics are the published colour intrinsics of fr1/fr2/fr3, chosen from the folder name
  (``freiburg1``/``fr1`` ...); option ``intrinsics`` overrides ("fr1", "fr2", "fr3", "ros" or a
  ``(fx, fy, cx, cy)`` tuple). A folder with no fr name gets ROS's default 525/525/319.5/239.5,
  which TUM's own page recommends when the camera is unknown.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from ..frame import Frame, Intrinsics
from ._io import (IndexedSource, check_pose, check_sizes, depth_to_metres, pose_from_tq,
                  read_color_file, read_depth_file, slerp_pose)
from .base import Source, register

PUBLISHED_INTRINSICS = {
    "fr1": (517.3, 516.5, 318.6, 255.3),
    "fr2": (520.9, 521.0, 325.1, 249.7),
    "fr3": (535.4, 539.2, 320.1, 247.6),
    "ros": (525.0, 525.0, 319.5, 239.5),
}
DEPTH_UNITS_PER_M = 5000.0
MAX_ASSOCIATION_S = 0.02
# A pose is interpolated only between ground-truth samples at most this far apart; TUM's mocap
# runs at 100 Hz, so a larger gap means tracking was lost there.
MAX_GT_GAP_S = 0.1


def matches(uri: str) -> bool:
    p = Path(uri)
    return "://" not in uri and p.is_dir() and (p / "rgb.txt").is_file() and (p / "depth.txt").is_file()


def camera_from_name(name: str) -> str:
    m = re.search(r"(?:freiburg|fr)([123])", name.lower())
    return f"fr{m.group(1)}" if m else "ros"


def read_list(path: Path, columns: int) -> list[tuple[float, list[str]]]:
    """Lines ``timestamp v1 ... v_{columns-1}``; '#' comments; timestamps strictly increasing."""
    if not path.is_file():
        raise RecordingError(path, "file not found")
    out: list[tuple[float, list[str]]] = []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < columns:
            raise RecordingError(path, f"line {n}: expected {columns} fields, got {len(parts)}: {line!r}")
        try:
            t = float(parts[0])
        except ValueError:
            raise RecordingError(path, f"line {n}: timestamp {parts[0]!r} is not a number") from None
        if not np.isfinite(t):
            raise RecordingError(path, f"line {n}: timestamp is not finite")
        if out and t <= out[-1][0]:
            raise RecordingError(path, f"line {n}: timestamps out of order ({t:.6f} after {out[-1][0]:.6f})")
        out.append((t, parts[1:columns]))
    return out


def associate(a: np.ndarray, b: np.ndarray, max_diff: float = MAX_ASSOCIATION_S) -> list[tuple[int, int]]:
    """TUM associate.py: greedy by smallest |ta - tb| < max_diff, each index used once; sorted by a."""
    cands = []
    for i, t in enumerate(a):
        lo, hi = np.searchsorted(b, [t - max_diff, t + max_diff])
        for j in range(lo, hi):
            d = abs(t - b[j])
            if d < max_diff:
                cands.append((d, i, j))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


class TumSource(IndexedSource, Source):
    def __init__(self, uri: str, intrinsics: str | tuple | None = None, depth_scale: float = DEPTH_UNITS_PER_M,
                 frames: int | None = None, **_: object):
        super().__init__()
        self.uri = uri
        self.root = Path(uri)
        self.depth_scale = float(depth_scale)
        rgb = read_list(self.root / "rgb.txt", 2)
        dep = read_list(self.root / "depth.txt", 2)
        for name, rows in (("rgb.txt", rgb), ("depth.txt", dep)):
            if not rows:
                raise RecordingError(self.root / name, "lists no images (lines 'timestamp filename')")
        ta = np.array([t for t, _ in rgb])
        tb = np.array([t for t, _ in dep])
        pairs = associate(ta, tb)
        if not pairs:
            raise RecordingError(self.root / "rgb.txt", "no colour image has a depth image within 20 ms")
        if frames is not None:
            pairs = pairs[:frames]
        self._items = [(ta[i], self.root / rgb[i][1][0], tb[j], self.root / dep[j][1][0]) for i, j in pairs]
        self.unmatched_color = len(rgb) - len(pairs)
        # Nominal rate from the colour timestamps (TUM: 30 Hz).
        self.frame_rate = float(1.0 / np.median(np.diff(ta))) if len(ta) > 1 else 30.0
        self._gt_t, self._gt_T = self._read_groundtruth(self.root / "groundtruth.txt")
        self.has_poses = self._gt_t is not None
        self.pose_source = "groundtruth" if self.has_poses else "none"
        if intrinsics is None:
            self.camera = camera_from_name(self.root.resolve().name)
            K = PUBLISHED_INTRINSICS[self.camera]
        elif isinstance(intrinsics, str):
            if intrinsics not in PUBLISHED_INTRINSICS:
                raise RecordingError(uri, f"unknown TUM camera {intrinsics!r}; one of {sorted(PUBLISHED_INTRINSICS)}")
            self.camera, K = intrinsics, PUBLISHED_INTRINSICS[intrinsics]
        else:
            self.camera, K = "given", tuple(float(v) for v in intrinsics)
        self._K = K
        self._open_first()

    @staticmethod
    def _read_groundtruth(path: Path):
        if not path.is_file():
            return None, None
        rows = read_list(path, 8)
        ts, Ts = [], []
        for n, (t, vals) in enumerate(rows):
            try:
                v = [float(x) for x in vals]
            except ValueError as exc:
                raise RecordingError(path, f"pose at t={t:.6f} does not parse: {exc}") from None
            if not np.all(np.isfinite(v)):
                raise RecordingError(path, f"pose at t={t:.6f} holds NaN or inf")
            try:
                T = pose_from_tq(v)
            except ValueError as exc:
                raise RecordingError(path, f"pose at t={t:.6f}: {exc}") from None
            check_pose(T, path, None, where=f"t={t:.6f}: ")
            ts.append(t)
            Ts.append(T)
        if not ts:
            raise RecordingError(path, "no poses in the file")
        return np.array(ts), Ts

    def __len__(self) -> int:
        return len(self._items)

    def pose_at(self, t: float) -> np.ndarray | None:
        gt_t = self._gt_t
        k = int(np.searchsorted(gt_t, t))
        if k < len(gt_t) and abs(gt_t[k] - t) < 1e-9:
            return self._gt_T[k].copy()
        if k == 0 or k == len(gt_t) or gt_t[k] - gt_t[k - 1] > MAX_GT_GAP_S:
            return None
        return slerp_pose(t, gt_t[k - 1], self._gt_T[k - 1], gt_t[k], self._gt_T[k])

    def read(self, i: int) -> Frame:
        tc, cpath, _, dpath = self._items[i]
        rgb, jpeg = read_color_file(cpath, i)
        h, w = rgb.shape[:2]
        self._check_size(w, h, cpath, i)  # first, so a wrong-size colour file is the one named
        raw, png = read_depth_file(dpath, i)
        check_sizes(rgb, raw, dpath, i)
        pose = None
        if self.has_poses:
            pose = self.pose_at(tc)
            if pose is None:
                raise RecordingError(self.root / "groundtruth.txt",
                                     f"no ground-truth pose at colour time {tc:.6f} (covered: "
                                     f"{self._gt_t[0]:.3f}-{self._gt_t[-1]:.3f})", i)
        return Frame(index=i, timestamp=float(tc), rgb=rgb, depth=depth_to_metres(raw, self.depth_scale),
                     intrinsics=Intrinsics(w, h, *self._K), world_from_camera=pose,
                     rgb_jpeg=jpeg, depth_png=png, depth_png_units=self.depth_scale)

    def info(self) -> dict:
        out = super().info()
        if len(self._items) > 1:
            out["duration_s"] = float(self._items[-1][0] - self._items[0][0] + 1.0 / self.frame_rate)
        out.update(format="TUM RGB-D", camera=self.camera, depth_units_per_metre=self.depth_scale,
                   unmatched_color_images=self.unmatched_color,
                   streams=["rgb.txt (colour)", "depth.txt (depth, registered)"]
                   + (["groundtruth.txt (poses)"] if self.has_poses else []))
        out.update(self._sampled_depth_info())
        return out


register("tum", matches, TumSource, "TUM RGB-D folder with rgb.txt, depth.txt[, groundtruth.txt]", priority=1)
