"""A generic folder of colour + depth images described by a TOML manifest.

The manifest is a file named ``*.manifest.toml`` / ``manifest.toml`` (or a folder holding
``manifest.toml``). Keys (README "Recordings" has a full example):

    folder = "images1"                  # optional: where the images are (default: beside the manifest)
    color = "images%08d.jpg"            # printf pattern of the frame number, or a glob (in `folder`)
    depth = "images%08d.mat"            # .png (16-bit), .npy or .mat
    depth_variable = "depth_array"      # .mat only: the variable holding the depth array
    depth_scale = 1000.0                # depth units per metre (1.0 for float metres in .npy)
    depth_invalid = 65535               # optional: a raw value meaning "no reading" (0 always is)
    frame_rate = 1.0                    # optional, Hz (default 30)
    first = 1                           # optional first/last frame numbers (default: all found)
    static_camera = true                # identity poses; or
    poses = "poses.txt"                 # one line per frame: "frame tx ty tz qx qy qz qw" (camera-to-world)
    [color_intrinsics]                  # fx, fy, cx, cy of the colour camera
    [depth_intrinsics]                  # optional: depth is NOT registered to colour ...
    [depth_to_color]                    # ... and is reprojected: rotation (3x3), translation (m),
                                        #     p_color = R p_depth + t

Without ``poses`` or ``static_camera`` the recording has no poses and ``open_source`` runs
odometry. Paths (``folder``, ``poses``) are relative to the manifest file's folder unless
absolute; the ``color`` / ``depth`` patterns are relative to ``folder``. Required keys missing,
or any key's value of the wrong type, are errors naming the manifest and the key.
"""
from __future__ import annotations

import glob as _glob
import logging
import re
import sys
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from ..frame import Frame, Intrinsics
from ._io import (IndexedSource, check_pose, check_sizes, depth_to_metres, pose_from_tq,
                  read_color_file, read_depth_file, reproject_depth)
from .base import Source, register

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MANIFEST_NAME = "manifest.toml"
log = logging.getLogger("semmap.sources")


def manifest_path(uri: str) -> Path | None:
    if "://" in uri:
        return None
    p = Path(uri)
    if p.is_file() and (p.name == MANIFEST_NAME or p.name.endswith(".manifest.toml")):
        return p
    if p.is_dir() and (p / MANIFEST_NAME).is_file():
        return p / MANIFEST_NAME
    return None


def matches(uri: str) -> bool:
    return manifest_path(uri) is not None


# Every top-level key and the type its value must have (TOML already parsed it): a value of
# another type is an error naming the key, never coerced (bool("false") is True).
_KEY_TYPES: dict[str, tuple[str, tuple[type, ...]]] = {
    "folder": ("a path string", (str,)), "color": ("a file pattern string", (str,)),
    "depth": ("a file pattern string", (str,)), "poses": ("a path string", (str,)),
    "depth_variable": ("a variable name string", (str,)),
    "depth_scale": ("a positive number", (int, float)), "frame_rate": ("a positive number", (int, float)),
    "depth_invalid": ("a number", (int, float)), "first": ("an integer frame number", (int,)),
    "last": ("an integer frame number", (int,)), "static_camera": ("true or false", (bool,)),
    "color_intrinsics": ("a table with fx, fy, cx, cy", (dict,)),
    "depth_intrinsics": ("a table with fx, fy, cx, cy", (dict,)),
    "depth_to_color": ("a table with rotation and translation", (dict,)),
}
_POSITIVE = ("depth_scale", "frame_rate")
PATH_RULE = ("manifest paths are relative to the manifest file's folder unless absolute; "
             "the color and depth patterns to `folder`")


def _check_types(m: dict, path: Path) -> None:
    for key, value in m.items():
        if key not in _KEY_TYPES:
            log.warning("%s: unknown key %r ignored (known: %s)", path, key, ", ".join(_KEY_TYPES))
            continue
        what, kinds = _KEY_TYPES[key]
        # bool is an int in Python: only static_camera may be true/false.
        ok = isinstance(value, kinds) and (bool not in kinds) == (not isinstance(value, bool))
        if ok and kinds == (int, float):
            ok = bool(np.isfinite(value)) and (key not in _POSITIVE or value > 0)
        if not ok:
            raise RecordingError(path, f"{key} must be {what}, got {value!r}")


def _intrinsics_of(m: dict, key: str, path: Path) -> tuple[float, float, float, float]:
    sec = m.get(key)
    if not isinstance(sec, dict):
        raise RecordingError(path, f"missing key [{key}] (a table with fx, fy, cx, cy)")
    vals = []
    for k in ("fx", "fy", "cx", "cy"):
        if k not in sec:
            raise RecordingError(path, f"missing key {key}.{k}")
        v = sec[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise RecordingError(path, f"{key}.{k} must be a number, got {v!r}")
        vals.append(float(v))
    if vals[0] <= 0 or vals[1] <= 0:
        raise RecordingError(path, f"{key}: focal lengths must be positive")
    return tuple(vals)  # type: ignore[return-value]


class ManifestSource(IndexedSource, Source):
    def __init__(self, uri: str, frames: int | None = None, **_: object):
        super().__init__()
        self.uri = uri
        mp = manifest_path(uri)
        if mp is None:
            raise RecordingError(uri, f"no {MANIFEST_NAME} found")
        self.manifest = mp
        try:
            m = tomllib.loads(mp.read_text(encoding="utf-8"))
        except Exception as exc:
            raise RecordingError(mp, f"manifest does not parse: {exc}") from None
        self._m = m
        for key in ("color", "depth"):
            if key not in m:
                raise RecordingError(mp, f"missing key {key!r} (file pattern)")
        _check_types(m, mp)
        self.folder = self._path(m.get("folder", "."))
        if not self.folder.is_dir():
            raise RecordingError(mp, f"folder {self.folder} does not exist ({PATH_RULE})")
        self.depth_kind = Path(m["depth"]).suffix.lower().lstrip(".")
        if self.depth_kind not in ("png", "npy", "mat"):
            raise RecordingError(mp, f"depth files must be .png, .npy or .mat, got {m['depth']!r}")
        if self.depth_kind == "mat" and "depth_variable" not in m:
            raise RecordingError(mp, "missing key 'depth_variable' (the .mat variable holding depth)")
        if "depth_scale" not in m:
            raise RecordingError(mp, "missing key 'depth_scale' (depth units per metre, e.g. 1000 for mm)")
        self.depth_scale = float(m["depth_scale"])
        self.frame_rate = float(m.get("frame_rate", 30.0))
        self._Kc = _intrinsics_of(m, "color_intrinsics", mp)
        self.registered = "depth_intrinsics" not in m and "depth_to_color" not in m
        if not self.registered:
            self._Kd = _intrinsics_of(m, "depth_intrinsics", mp)
            self.color_from_depth = self._extrinsics(m, mp)
        self._numbers, self._pairs = self._find_frames(m, mp)
        if frames is not None:
            self._numbers, self._pairs = self._numbers[:frames], self._pairs[:frames]
        if not self._pairs:
            raise RecordingError(mp, f"no colour files match {m['color']!r} in {self.folder} ({PATH_RULE})")
        self.static = m.get("static_camera", False)
        self._poses: dict[int, np.ndarray] | None = None
        self.poses_file: Path | None = None
        if "poses" in m:
            self.poses_file = self._path(m["poses"])
            self._poses = self._read_poses(self.poses_file)
            self.pose_source = "file"
        elif self.static:
            self.pose_source = "static"
        else:
            self.pose_source = "none"
        self.has_poses = self.pose_source != "none"
        self._open_first()

    def _path(self, value: str) -> Path:
        """A path key's file: relative to the manifest file's folder unless absolute."""
        p = Path(value).expanduser()
        return p if p.is_absolute() else (self.manifest.parent / p).resolve()

    @staticmethod
    def _extrinsics(m: dict, mp: Path) -> np.ndarray:
        sec = m.get("depth_to_color")
        if not isinstance(sec, dict):
            raise RecordingError(mp, "missing key [depth_to_color] (rotation, translation) for unregistered depth")
        for k in ("rotation", "translation"):
            if k not in sec:
                raise RecordingError(mp, f"missing key depth_to_color.{k}")
        try:
            R = np.array(sec["rotation"], dtype=float).reshape(3, 3)
            t = np.array(sec["translation"], dtype=float).reshape(3)
        except (ValueError, TypeError):
            raise RecordingError(mp, "depth_to_color: rotation must be 3x3 and translation 3 numbers") from None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        check_pose(T, mp, None, where="depth_to_color: ")
        return T

    def _find_frames(self, m: dict, mp: Path) -> tuple[list[int], list[tuple[Path, Path]]]:
        cpat, dpat = m["color"], m["depth"]
        if "%" in cpat:
            for key, pat in (("color", cpat), ("depth", dpat)):
                try:  # both must hold one integer field: "%d" / "%06d"
                    pat % 0
                except (TypeError, ValueError) as exc:
                    raise RecordingError(mp, f"{key} {pat!r}: with a printf colour pattern, {key} must be a "
                                             f"printf pattern with one %d field too ({exc})") from None
            # printf pattern: find the numbers present by globbing with the field replaced.
            # (matched on the file name: the pattern may hold folders, "frames/c%04d.jpg")
            rx = re.compile("^" + re.sub(r"%0?\d*d", r"(\\d+)", re.escape(Path(cpat).name)) + "$")
            globbed = _glob.glob(str(self.folder / re.sub(r"%0?\d*d", "*", cpat)))
            nums = sorted(int(mm.group(1)) for g in globbed if (mm := rx.match(Path(g).name)))
            first, last = m.get("first"), m.get("last")
            found = nums
            nums = [n for n in nums if (first is None or n >= first) and (last is None or n <= last)]
            if found and not nums:
                raise RecordingError(mp, f"first = {first} / last = {last} select none of the frames found, "
                                         f"which are numbered {found[0]} to {found[-1]}")
            pairs = [(self.folder / (cpat % n), self.folder / (dpat % n)) for n in nums]
            return nums, pairs
        colors = sorted(_glob.glob(str(self.folder / cpat)))
        depths = sorted(_glob.glob(str(self.folder / dpat)))
        if len(colors) != len(depths):
            raise RecordingError(mp, f"{len(colors)} colour files match {cpat!r} but {len(depths)} depth files "
                                     f"match {dpat!r}: use printf patterns to pair them by number")
        return list(range(len(colors))), [(Path(c), Path(d)) for c, d in zip(colors, depths)]

    def _read_poses(self, path: Path) -> dict[int, np.ndarray]:
        if not path.is_file():
            hint = ""
            if (self.folder / self._m["poses"]).is_file() and self.folder != self.manifest.parent:
                hint = f"; it is in the frames folder: poses = \"{self.folder / self._m['poses']}\""
            raise RecordingError(path, f"pose file not found (manifest {self.manifest}: {PATH_RULE}{hint})")
        poses: dict[int, np.ndarray] = {}
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.split()
            try:
                if len(parts) != 8:
                    raise ValueError(f"expected 8 fields (frame tx ty tz qx qy qz qw), got {len(parts)}")
                k = int(parts[0])
                v = [float(x) for x in parts[1:]]
                if not np.all(np.isfinite(v)):
                    raise ValueError("holds NaN or inf")
                T = pose_from_tq(v)
            except ValueError as exc:
                raise RecordingError(path, f"line {n}: {exc}") from None
            check_pose(T, path, k, where=f"line {n}: ")
            poses[k] = T
        return poses

    def __len__(self) -> int:
        return len(self._pairs)

    def _read_depth_raw(self, path: Path, n: int) -> np.ndarray:
        if self.depth_kind == "png":
            return read_depth_file(path, n)[0]
        if not path.is_file():
            raise RecordingError(path, "file not found", n)
        try:
            if self.depth_kind == "npy":
                arr = np.load(path, allow_pickle=False)
            else:
                import scipy.io

                var = self._m["depth_variable"]
                mat = scipy.io.loadmat(path, variable_names=[var])
                if var not in mat:
                    raise RecordingError(path, f"no variable {var!r} in the .mat file", n)
                arr = mat[var]
        except RecordingError:
            raise
        except Exception as exc:  # truncated / not an npy or mat file
            raise RecordingError(path, f"cannot read depth: {exc}", n) from None
        arr = np.asarray(arr)
        if arr.ndim != 2 or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
            raise RecordingError(path, f"depth must be a 2-D numeric array, got {arr.dtype} {arr.shape}", n)
        return arr

    def read(self, i: int) -> Frame:
        n = self._numbers[i]
        cpath, dpath = self._pairs[i]
        rgb, jpeg = read_color_file(cpath, n)
        h, w = rgb.shape[:2]
        self._check_size(w, h, cpath, n)
        raw = self._read_depth_raw(dpath, n)
        if "depth_invalid" in self._m:
            raw = np.where(raw == self._m["depth_invalid"], 0, raw)
        depth = depth_to_metres(raw, self.depth_scale)
        color_intr = Intrinsics(w, h, *self._Kc)
        if not self.registered:
            dh, dw = depth.shape
            depth = reproject_depth(depth, Intrinsics(dw, dh, *self._Kd), color_intr, self.color_from_depth)
        check_sizes(rgb, depth, dpath, n)
        if self._poses is not None:
            if n not in self._poses:
                raise RecordingError(self.poses_file, f"no pose for frame {n}", n)
            pose = self._poses[n].copy()
        else:
            pose = np.eye(4) if self.static else None
        return Frame(index=n, timestamp=i / self.frame_rate, rgb=rgb, depth=depth, intrinsics=color_intr,
                     world_from_camera=pose, rgb_jpeg=jpeg)

    def info(self) -> dict:
        out = super().info()
        out.update(format="manifest", manifest=str(self.manifest), folder=str(self.folder),
                   depth_units_per_metre=self.depth_scale, depth_registered=self.registered,
                   streams=[f"color ({self._m['color']})", f"depth ({self._m['depth']}"
                            + (", reprojected into colour)" if not self.registered else ")")]
                   + (["poses (file)"] if self._poses is not None else []))
        out.update(self._sampled_depth_info())
        return out


register("manifest", matches, ManifestSource, "folder described by manifest.toml (see README)", priority=2)
