"""Small generated recordings (7-Scenes, TUM, manifest) for the bad-input tests: a few frames of
a box in front of a wall, so a run maps something and a broken file is the only fault."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

W, H = 64, 48
K = (60.0, 60.0, 32.0, 24.0)


def image_pair(i: int, w: int = W, h: int = H) -> tuple[np.ndarray, np.ndarray]:
    """BGR colour and uint16 mm depth of frame i: a wall at 2 m with a nearer box that moves."""
    rgb = np.full((h, w, 3), 90, np.uint8)
    depth = np.full((h, w), 2000, np.uint16)
    x0 = 10 + (i % 5)
    rgb[15:35, x0:x0 + 20] = (40, 160, 220)
    depth[15:35, x0:x0 + 20] = 1200
    return rgb, depth


def jpeg(bgr: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", bgr)[1].tobytes()


def png(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


def pose_text(t: float = 0.0) -> str:
    T = np.eye(4)
    T[0, 3] = t
    return "\n".join(" ".join(f"{v:.8f}" for v in row) for row in T) + "\n"


def sevenscenes(root: Path, n: int = 6, first: int = 0, intrinsics: bool = True, poses: bool = True) -> Path:
    """A 7-Scenes sequence folder (``frames/`` + camera-intrinsics.txt) numbered first..first+n-1."""
    frames = root / "frames"
    frames.mkdir(parents=True, exist_ok=True)
    if intrinsics:
        fx, fy, cx, cy = K
        (root / "camera-intrinsics.txt").write_text(f"{fx} 0 {cx}\n0 {fy} {cy}\n0 0 1\n")
    for k in range(n):
        i = first + k
        bgr, depth = image_pair(i)
        (frames / f"frame-{i:06d}.color.jpg").write_bytes(jpeg(bgr))
        (frames / f"frame-{i:06d}.depth.png").write_bytes(png(depth))
        if poses:
            (frames / f"frame-{i:06d}.pose.txt").write_text(pose_text(0.01 * i))
    return root


def seven_file(root: Path, i: int, ext: str) -> Path:
    return root / "frames" / f"frame-{i:06d}.{ext}"


def tum(root: Path, n: int = 6, groundtruth: bool = True) -> Path:
    """A TUM RGB-D folder: rgb/, depth/ (5000 units per metre), rgb.txt, depth.txt, groundtruth.txt."""
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    rgb_lines, depth_lines, gt = ["# rgb"], ["# depth"], ["# groundtruth"]
    for i in range(n):
        t = 100.0 + i / 30
        bgr, depth_mm = image_pair(i)
        (root / "rgb" / f"{t:.6f}.png").write_bytes(png(bgr))
        (root / "depth" / f"{t:.6f}.png").write_bytes(png((depth_mm.astype(np.uint32) * 5).astype(np.uint16)))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
    for k in range(3 * n + 6):  # 100 Hz, covering every colour time
        t = 100.0 - 0.02 + k * 0.01
        gt.append(f"{t:.6f} {0.001 * k:.6f} 0 0 0 0 0 1")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if groundtruth:
        (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


def tum_file(root: Path, i: int, kind: str) -> Path:
    return root / kind / f"{100.0 + i / 30:.6f}.png"


MANIFEST_KEYS = {
    "color": '"c%04d.jpg"', "depth": '"d%04d.png"', "depth_scale": "1000.0", "frame_rate": "30.0",
}


def manifest(root: Path, n: int = 6, *, folder: str | None = "frames", poses: str | None = "poses.txt",
             extra: str = "", keys: dict | None = None) -> Path:
    """A manifest.toml in ``root`` describing frames in ``root/folder``; the pose file (frame tx ty
    tz qx qy qz qw) beside the manifest. ``keys`` replaces TOML values (already TOML text)."""
    d = root / folder if folder else root
    d.mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(n):
        bgr, depth = image_pair(i)
        (d / f"c{i:04d}.jpg").write_bytes(jpeg(bgr))
        (d / f"d{i:04d}.png").write_bytes(png(depth))
        lines.append(f"{i} {0.01 * i:.6f} 0 0 0 0 0 1")
    values = dict(MANIFEST_KEYS)
    if folder:
        values["folder"] = f'"{folder}"'
    if poses:
        (root / poses).write_text("\n".join(lines) + "\n")
        values["poses"] = f'"{poses}"'
    values.update(keys or {})
    text = "".join(f"{k} = {v}\n" for k, v in values.items() if v is not None) + extra
    fx, fy, cx, cy = K
    text += f"[color_intrinsics]\nfx = {fx}\nfy = {fy}\ncx = {cx}\ncy = {cy}\n"
    p = root / "manifest.toml"
    p.write_text(text)
    return p
