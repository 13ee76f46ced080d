"""File helpers the recording readers share: images, depth, pose text, depth reprojection.

Every function raises ``RecordingError`` naming the file (and frame) instead of returning
garbage, so a reader can either refuse the recording or ``skip()`` the frame.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import RecordingError
from ..frame import Intrinsics
from ..geometry import backproject, is_rigid, project, quaternion_to_matrix, transform_points


def _read_bytes(path: Path, frame: int | None) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(path, "file not found", frame) from None
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}", frame) from None


def _check_complete(path: Path, data: bytes, frame: int | None) -> None:
    """OpenCV decodes a truncated JPEG with only a warning (grey bottom rows), so check the
    end-of-image marker ourselves. PNG decoding fails outright on truncation, but the IEND
    check makes the message say what is wrong."""
    if data[:3] == b"\xff\xd8\xff" and b"\xff\xd9" not in data[-16:]:
        raise RecordingError(path, "truncated JPEG (no end-of-image marker)", frame)
    if data[:8] == b"\x89PNG\r\n\x1a\n" and b"IEND" not in data[-16:]:
        raise RecordingError(path, "truncated PNG (no IEND chunk)", frame)


def _decode(path: Path, frame: int | None, what: str) -> tuple[np.ndarray, bytes]:
    """Read, check for truncation and decode an image file as stored (no colour conversion);
    returns the image and the file's bytes."""
    data = _read_bytes(path, frame)
    if not data:  # OpenCV asserts (a cv2.error) on an empty buffer instead of returning None
        raise RecordingError(path, f"empty file (0 bytes), not a {what}", frame)
    _check_complete(path, data, frame)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(path, f"not a readable {what} (corrupt or unknown format)", frame)
    return img, data


def read_color_file(path: str | Path, frame: int | None = None) -> tuple[np.ndarray, bytes | None]:
    """RGB uint8 HxWx3 of a colour image file (JPEG, PNG, PPM, ...), and the file's bytes when
    it is a colour JPEG (``Frame.rgb_jpeg``)."""
    path = Path(path)
    img, data = _decode(path, frame, "image")
    if img.dtype != np.uint8:
        raise RecordingError(path, f"colour image must be 8-bit, got {img.dtype}", frame)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), None
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB), None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), (data if data[:3] == b"\xff\xd8\xff" else None)


def read_depth_file(path: str | Path, frame: int | None = None) -> tuple[np.ndarray, bytes | None]:
    """Raw single-channel depth of a 16-bit PNG/PGM (units decided by the reader's scale), and
    the file's bytes when it is a PNG (``Frame.depth_png``)."""
    path = Path(path)
    img, data = _decode(path, frame, "depth image")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise RecordingError(path, f"depth image must be single-channel 16-bit, got "
                                   f"{img.dtype} with shape {img.shape}", frame)
    return img, (data if data[:8] == b"\x89PNG\r\n\x1a\n" else None)


def depth_to_metres(raw: np.ndarray, units_per_metre: float) -> np.ndarray:
    """float32 metres with 0 = invalid (sensor zeros, NaN, inf and negatives all become 0)."""
    d = raw.astype(np.float32) / np.float32(units_per_metre)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def check_sizes(rgb: np.ndarray, depth: np.ndarray, path: str | Path, frame: int) -> None:
    if rgb.shape[:2] != depth.shape[:2]:
        raise RecordingError(path, f"colour is {rgb.shape[1]}x{rgb.shape[0]} but depth is "
                                   f"{depth.shape[1]}x{depth.shape[0]}", frame)


def read_pose_matrix(path: str | Path, frame: int | None = None) -> np.ndarray:
    """A 4x4 world_from_camera matrix written as 4 lines of 4 numbers (7-Scenes)."""
    path = Path(path)
    text = _read_bytes(path, frame).decode("utf-8", errors="replace")
    try:
        rows = [[float(v) for v in line.split()] for line in text.splitlines() if line.strip()]
        T = np.array(rows, dtype=float)
    except ValueError as exc:
        raise RecordingError(path, f"pose does not parse: {exc}", frame) from None
    if T.shape != (4, 4):
        raise RecordingError(path, f"pose must be 4 lines of 4 numbers, got shape {T.shape}", frame)
    check_pose(T, path, frame)
    return T


def check_pose(T: np.ndarray, path: str | Path, frame: int | None, where: str = "") -> None:
    if not np.all(np.isfinite(T)):
        raise RecordingError(path, f"{where}pose holds NaN or inf", frame)
    # 7-Scenes rotations are orthonormal only to ~1e-5 (printed with 8 digits); 1e-3 still
    # rejects anything that is not a rotation.
    if not is_rigid(T, tol=1e-3):
        raise RecordingError(path, f"{where}pose is not a rigid transform", frame)


def pose_from_tq(values: list[float]) -> np.ndarray:
    """4x4 from tx ty tz qx qy qz qw (TUM / ROS order)."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(*values[3:7])
    T[:3, 3] = values[:3]
    return T


def slerp_pose(t: float, t0: float, T0: np.ndarray, t1: float, T1: np.ndarray) -> np.ndarray:
    """Pose at t between (t0, T0) and (t1, T1): linear in translation, slerp in rotation."""
    if t1 <= t0:
        return T0.copy()
    from scipy.spatial.transform import Rotation, Slerp

    a = (t - t0) / (t1 - t0)
    rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    T = np.eye(4)
    T[:3, :3] = Slerp([0.0, 1.0], rots)([a]).as_matrix()[0]
    T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
    return T


def reproject_depth(depth: np.ndarray, depth_intr: Intrinsics, color_intr: Intrinsics,
                    color_from_depth: np.ndarray) -> np.ndarray:
    """Depth (metres, depth camera) resampled into the colour camera (metres, colour size).

    Each valid depth pixel is back-projected, moved into the colour frame and splatted to its
    nearest colour pixel; where several land on one pixel the nearest surface wins (z-buffer).
    Forward splatting leaves no depth where the colour camera sees what the depth camera did not
    (occlusion shadows) — those pixels stay 0 (invalid) rather than being filled by guesses.
    """
    pts, _ = backproject(depth, depth_intr)
    uv, z = project(transform_points(color_from_depth, pts.astype(np.float64)), color_intr)
    ok = z > 1e-6
    u = np.rint(uv[ok, 0]).astype(np.int64)
    v = np.rint(uv[ok, 1]).astype(np.int64)
    z = z[ok]
    w, h = color_intr.width, color_intr.height
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, v[inside] * w + u[inside], z[inside])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(h, w).astype(np.float32)


def sample_indices(n: int, k: int = 10) -> list[int]:
    """Up to k indices spread evenly over [0, n) (for info's depth range)."""
    if n <= 0:
        return []
    return sorted(set(np.linspace(0, n - 1, min(n, k)).round().astype(int).tolist()))


def depth_stats(depths: list[np.ndarray]) -> dict:
    valid = [d[d > 0] for d in depths]
    allv = np.concatenate(valid) if valid else np.empty(0)
    total = sum(d.size for d in depths)
    return {
        "depth_min_m": float(allv.min()) if allv.size else None,
        "depth_max_m": float(allv.max()) if allv.size else None,
        "depth_invalid_fraction": float(1 - allv.size / total) if total else None,
        "depth_sampled_frames": len(depths),
    }


def _reason(exc: RecordingError) -> str:
    """The message without its "path (frame N): " prefix (the skip record holds those)."""
    text = str(exc)
    prefix = exc.path if exc.frame is None else f"{exc.path} (frame {exc.frame})"
    return text[len(prefix) + 2:] if text.startswith(prefix + ": ") else text


class IndexedSource:
    """Mixin for file-based readers with random access: ``read(i)`` loads frame i (raising
    ``RecordingError`` for a bad frame); iteration skips bad frames through ``Source.skip``."""

    def read(self, i: int):  # pragma: no cover - implemented by readers
        raise NotImplementedError

    def frame_span(self) -> tuple[int, int] | None:
        """Readers with numbered files (7-Scenes, manifest) keep the numbers in ``_numbers``."""
        numbers = getattr(self, "_numbers", None)
        if numbers is None:
            return super().frame_span()  # type: ignore[misc]
        return (numbers[0], numbers[-1]) if numbers else None

    def __iter__(self):
        for i in range(len(self)):
            try:
                frame = self.read(i)
            except RecordingError as exc:
                self.skip(i if exc.frame is None else exc.frame, exc.path, _reason(exc))
                continue
            yield frame

    def _open_first(self, probe: int = 3) -> None:
        """Set ``intrinsics`` (and the recording's size) from the first readable frame among the
        first ``probe``; if none reads, the recording is refused with the first frame's error
        (a bad frame 0 alone is just skipped later)."""
        self._size: tuple[int, int] | None = None
        first_err = None
        for i in range(min(probe, len(self))):
            try:
                frame = self.read(i)
            except RecordingError as exc:
                first_err = first_err or exc
                continue
            self.intrinsics = frame.intrinsics
            self._size = (frame.intrinsics.width, frame.intrinsics.height)
            return
        if first_err is None:
            raise RecordingError(self.uri, "recording has no frames")
        raise first_err

    def _check_size(self, w: int, h: int, path, frame: int) -> None:
        """Every frame must have the first frame's size."""
        if self._size is not None and (w, h) != self._size:
            raise RecordingError(path, f"frame is {w}x{h} but the recording is {self._size[0]}x{self._size[1]}",
                                 frame)

    def _sampled_depth_info(self) -> dict:
        depths = []
        for i in sample_indices(len(self)):
            try:
                depths.append(self.read(i).depth)
            except RecordingError as exc:  # reported by info like a skip during a run
                self.skip(i if exc.frame is None else exc.frame, exc.path, _reason(exc))
        return depth_stats(depths)
