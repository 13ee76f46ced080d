"""Generic robot logs read with the pure-Python ``rosbags`` library (no ROS install): a ROS1
``.bag``, a ROS2 folder (``metadata.yaml`` + ``.db3`` / ``.mcap``), a bare ``.db3`` / ``.mcap``, or a
manifest (``manifest.toml`` / ``*.manifest.toml``) whose ``bag`` key names one of those.

Streams:
- colour: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or ``sensor_msgs/CompressedImage``
  (jpeg, png); an unmodified colour JPEG is passed on as ``Frame.rgb_jpeg``;
- depth: ``sensor_msgs/Image`` (16UC1 / mono16 in mm, 32FC1 in metres) or ``compressedDepth``
  (the ROS ``compressed_depth_image_transport`` PNG: 16UC1 mm, or 32FC1 quantised inverse depth);
  depth must be registered to colour (same size: an ``aligned_depth_to_color`` topic);
- intrinsics: ``sensor_msgs/CameraInfo`` (K; distortion is ignored, with a warning when not zero);
- poses: ``/tf`` + ``/tf_static``, the chain from a fixed frame (``pose_frame``; default ``map``,
  else ``odom``, else the root of the camera's tree) to the colour image's ``header.frame_id``,
  interpolated at the colour stamp; or ``nav_msgs/Odometry`` / ``geometry_msgs/PoseStamped``
  (``pose_topic``), composed with the static chain from its child frame to the camera when /tf has one.

Colour and depth are paired by ``header.stamp`` as TUM's associate does (greedy by smallest
difference within ``sync_tolerance`` s). Frames are numbered 0.. in colour-stamp order; time is
seconds since the first frame's colour stamp. Topics are chosen automatically when there is one
obvious choice (``info()["picked"]`` says which and why) and with the options ``color_topic``,
``depth_topic``, ``info_topic``, ``pose_frame``, ``pose_topic`` otherwise; an ambiguous choice is an
error listing the candidates.

A RealSense-SDK recording (topics under ``/device_N/``) is left to the RealSense reader. A part of
the log the library cannot read (a broken chunk) is stepped over; the frames in it are counted skips.
"""
from __future__ import annotations

import logging
import struct
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import RecordingError
from ..frame import Frame, Intrinsics
from ._io import _check_complete, check_pose, depth_stats, pose_from_tq, slerp_pose
from .base import Source, register
from .tum import associate

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger("semmap.sources.rosbag")

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16uc1", "mono16", "32fc1")
SYNC_TOLERANCE_S = 0.02  # TUM's associate.py default
POSE_TOLERANCE_S = 0.05  # nearest pose sample used when the stamp lies just outside the samples
MAX_POSE_GAP_S = 0.5  # poses are interpolated only between samples at most this far apart
LOG_SUFFIXES = (".bag", ".db3", ".mcap")
MANIFEST_KEYS = {"bag": str, "color_topic": str, "depth_topic": str, "info_topic": str, "pose_frame": str,
                 "pose_topic": str, "sync_tolerance": (int, float), "first_frame": int}


# ---- which files are robot logs ------------------------------------------------------------------
def _log_path(uri: str) -> Path | None:
    if "://" in uri:
        return None
    p = Path(uri)
    if p.is_dir() and (p / "metadata.yaml").is_file():
        return p
    if p.is_file() and p.suffix.lower() in LOG_SUFFIXES:
        return p
    return None


def _manifest_bag(uri: str, warn: bool = False) -> tuple[Path, dict] | None:
    """(log path, options) of a manifest whose ``bag`` key names a robot log, else None; ``warn``:
    log its unknown keys (when the reader opens it, not each time ``matches`` asks)."""
    if "://" in uri:
        return None
    p = Path(uri)
    if p.is_dir():
        p = p / "manifest.toml"
    if not (p.is_file() and (p.name == "manifest.toml" or p.name.endswith(".manifest.toml"))):
        return None
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # the manifest reader reports a broken manifest
    if "bag" not in doc:
        return None
    opts = {}
    for key, value in doc.items():
        if key not in MANIFEST_KEYS:
            if warn:
                log.warning("%s: unknown key %r ignored (a bag manifest takes %s)", p, key, ", ".join(MANIFEST_KEYS))
            continue
        want = MANIFEST_KEYS[key]
        if not isinstance(value, want) or isinstance(value, bool):
            raise RecordingError(p, f"key {key!r} must be a {'string' if want is str else 'number'}, got {value!r}")
        opts[key] = value
    bag = Path(opts.pop("bag"))
    return (bag if bag.is_absolute() else p.parent / bag), opts


_KIND_CACHE: dict[tuple[str, float], bool] = {}


def is_realsense_log(path: Path) -> bool:
    """True when librealsense wrote the log (its topics are ``/device_N/...``). Read with the
    low-level readers, which parse only the index. A log they cannot open is not claimed as
    RealSense here: this reader reports it."""
    key = (str(path), path.stat().st_mtime)
    if key not in _KIND_CACHE:
        try:
            if path.suffix.lower() == ".bag":
                from rosbags.rosbag1 import Reader
            else:
                from rosbags.rosbag2 import Reader
            with Reader(path) as r:
                topics = [c.topic for c in r.connections]
            _KIND_CACHE[key] = any(t.startswith("/device_") for t in topics)
        except Exception:  # noqa: BLE001 - any failure: not recognisably RealSense
            _KIND_CACHE[key] = False
    return _KIND_CACHE[key]


def matches(uri: str) -> bool:
    if _manifest_bag(uri) is not None:
        return True
    p = _log_path(uri)
    if p is None:
        return False
    try:
        import rosbags  # noqa: F401
    except ImportError:
        return p.suffix.lower() in (".mcap", "") or p.is_dir()  # .bag/.db3 may still be RealSense's
    return not (p.is_file() and p.suffix.lower() in (".bag", ".db3") and is_realsense_log(p))


# ---- message helpers -----------------------------------------------------------------------------
def _stamp(msg) -> float:
    s = msg.header.stamp
    return float(s.sec) + float(s.nanosec) * 1e-9


def _field(msg, name: str):
    """CameraInfo's K/D are ``K``/``D`` in ROS1 and ``k``/``d`` in ROS2."""
    return getattr(msg, name.lower(), None) if hasattr(msg, name.lower()) else getattr(msg, name.upper())


def _encoding(kind: str, msg) -> str:
    return msg.encoding.lower() if kind == IMAGE else msg.format.lower()


def classify(kind: str, msg) -> str:
    """'color', 'depth', 'mono' or 'unknown' for an Image / CompressedImage message."""
    enc = _encoding(kind, msg)
    if kind == IMAGE:
        if enc in DEPTH_ENCODINGS:
            return "depth"
        if enc == "mono8":
            return "mono"
        return "color" if enc in COLOR_ENCODINGS else "unknown"
    if "compresseddepth" in enc:
        return "depth"
    if "mono8" in enc or "8uc1" in enc:
        return "mono"
    if any(k in enc for k in ("jpeg", "jpg", "png")) or not enc:
        return "color"
    return "unknown"


def _raw_pixels(msg, channels: int, dtype) -> np.ndarray:
    h, w = int(msg.height), int(msg.width)
    itemsize = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    step = int(msg.step) or w * channels * itemsize
    if h == 0 or w == 0 or data.size < step * (h - 1) + w * channels * itemsize:
        raise ValueError(f"image data holds {data.size} bytes, {w}x{h} needs {step * h}")
    rows = np.lib.stride_tricks.as_strided(data, (h, w * channels * itemsize), (step, 1))
    order = ">" if int(getattr(msg, "is_bigendian", 0)) else "<"
    arr = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order) if itemsize > 1 else dtype)
    arr = arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)
    return arr.astype(dtype, copy=False)


def decode_color(kind: str, msg) -> tuple[np.ndarray, bytes | None]:
    """RGB uint8 of a colour message, and the JPEG's bytes when the message is an unmodified colour JPEG."""
    enc = _encoding(kind, msg)
    if kind == IMAGE:
        if enc == "rgb8":
            return _raw_pixels(msg, 3, np.uint8), None
        if enc == "bgr8":
            return cv2.cvtColor(_raw_pixels(msg, 3, np.uint8), cv2.COLOR_BGR2RGB), None
        if enc == "rgba8":
            return cv2.cvtColor(_raw_pixels(msg, 4, np.uint8), cv2.COLOR_RGBA2RGB), None
        if enc == "bgra8":
            return cv2.cvtColor(_raw_pixels(msg, 4, np.uint8), cv2.COLOR_BGRA2RGB), None
        if enc == "mono8":
            return cv2.cvtColor(_raw_pixels(msg, 1, np.uint8), cv2.COLOR_GRAY2RGB), None
        raise ValueError(f"unsupported colour encoding {msg.encoding!r} (supported: {', '.join(COLOR_ENCODINGS)})")
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    if not data:
        raise ValueError("empty compressed image")
    _check_complete(Path("<message>"), data, None)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint8:
        raise ValueError(f"compressed image ({msg.format!r}) does not decode to an 8-bit image")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), None
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB), None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), (data if data[:3] == b"\xff\xd8\xff" else None)


def _mm_to_metres(raw: np.ndarray) -> np.ndarray:
    # 65535 mm is no range an RGB-D camera measures: Kinect-style drivers write it for "no reading".
    d = raw.astype(np.float32) / np.float32(1000.0)
    d[raw == np.iinfo(np.uint16).max] = 0.0
    return d


def decode_depth(kind: str, msg) -> np.ndarray:
    """float32 metres, 0 = invalid."""
    enc = _encoding(kind, msg)
    if kind == IMAGE:
        if enc in ("16uc1", "mono16"):
            d = _mm_to_metres(_raw_pixels(msg, 1, np.uint16))
        elif enc == "32fc1":
            d = _raw_pixels(msg, 1, np.float32).astype(np.float32)
        else:
            raise ValueError(f"unsupported depth encoding {msg.encoding!r} (supported: 16UC1, mono16 in mm, 32FC1 in m)")
    else:
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        if "rvl" in enc:
            raise ValueError(f"compressedDepth RVL ({msg.format!r}) is not supported; record the PNG variant")
        start = data.find(b"\x89PNG\r\n\x1a\n", 0, 64)  # after compressed_depth_image_transport's 12-byte header
        if start < 0:
            raise ValueError(f"compressedDepth ({msg.format!r}) holds no PNG")
        png = data[start:]
        _check_complete(Path("<message>"), png, None)
        raw = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2:
            raise ValueError("compressedDepth PNG does not decode to a single-channel image")
        if enc.startswith("32fc1"):
            if start < 12:
                raise ValueError("compressedDepth 32FC1 without its quantisation header")
            qa, qb = struct.unpack_from("<ff", data, start - 8)
            v = raw.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(v > 0, np.float32(qa) / (v - np.float32(qb)), 0.0).astype(np.float32)
        else:
            if raw.dtype != np.uint16:
                raise ValueError(f"compressedDepth 16UC1 PNG must be 16-bit, got {raw.dtype}")
            d = _mm_to_metres(raw)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def _transform_matrix(tr) -> np.ndarray:
    return pose_from_tq([tr.translation.x, tr.translation.y, tr.translation.z,
                         tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w])


def _pose_matrix(p) -> np.ndarray:
    return pose_from_tq([p.position.x, p.position.y, p.position.z,
                         p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])


class _Track:
    """Time-stamped 4x4 samples of one transform (a /tf edge or a pose topic)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.T: list[np.ndarray] = []
        self.static = False

    def add(self, t: float, T: np.ndarray) -> None:
        self.t.append(t)
        self.T.append(T)

    def finish(self) -> None:
        order = np.argsort(self.t, kind="stable")
        self.t = [self.t[i] for i in order]
        self.T = [self.T[i] for i in order]
        self._ta = np.array(self.t)

    def at(self, t: float) -> np.ndarray | None:
        if self.static:
            return self.T[-1]
        ts = self._ta
        k = int(np.searchsorted(ts, t))
        for j in (k - 1, k):  # a sample at t (up to stamp rounding) is used as it is
            if 0 <= j < len(ts) and abs(ts[j] - t) < 1e-6:
                return self.T[j]
        if 0 < k < len(ts) and ts[k] - ts[k - 1] <= MAX_POSE_GAP_S:
            return slerp_pose(t, ts[k - 1], self.T[k - 1], ts[k], self.T[k])
        near = [j for j in (k - 1, k) if 0 <= j < len(ts) and abs(ts[j] - t) <= POSE_TOLERANCE_S]
        return self.T[min(near, key=lambda j: abs(ts[j] - t))] if near else None


@dataclass
class _Topic:
    name: str
    msgtype: str
    count: int
    kind: str = ""  # color / mono / depth / unknown for image topics
    encoding: str = ""
    frame_id: str = ""
    size: tuple[int, int] | None = None
    connections: list = field(default_factory=list)


class Unreadable(RecordingError):
    """rosbags cannot open the file at all (``_open`` then tries the RealSense reader on a .bag/.db3)."""


class RosbagSource(Source):
    """A ROS1 / ROS2 robot log (see the module docstring)."""

    def __init__(self, uri: str, color_topic: str | None = None, depth_topic: str | None = None,
                 info_topic: str | None = None, pose_frame: str | None = None, pose_topic: str | None = None,
                 sync_tolerance: float = SYNC_TOLERANCE_S, first_frame: int = 0, frames: int | None = None,
                 **_: object):
        super().__init__()
        try:
            from rosbags.highlevel import AnyReader
        except ImportError:
            raise RecordingError(uri, "reading ROS logs needs the rosbags package: pip install rosbags") from None
        self.uri = uri
        found = _manifest_bag(uri, warn=True)
        if found is not None:
            self.manifest = str(Path(uri) / "manifest.toml" if Path(uri).is_dir() else uri)
            path, mopts = found
            color_topic = color_topic or mopts.get("color_topic")
            depth_topic = depth_topic or mopts.get("depth_topic")
            info_topic = info_topic or mopts.get("info_topic")
            pose_frame = pose_frame or mopts.get("pose_frame")
            pose_topic = pose_topic or mopts.get("pose_topic")
            sync_tolerance = float(mopts.get("sync_tolerance", sync_tolerance))
            first_frame = int(mopts.get("first_frame", first_frame))
            if _log_path(str(path)) is None:
                raise RecordingError(self.manifest, f"key 'bag': {path} is not a .bag, .db3, .mcap or rosbag2 folder")
        else:
            self.manifest = None
            path = Path(uri)
        self.path = path
        self.file = str(path)
        self.sync_tolerance = float(sync_tolerance)
        # The frame number of the log's first frame: a log cut from a longer recording keeps its
        # numbering (what --frames selects and skips name; the map does not depend on it).
        self.first_frame = int(first_frame)
        self.picked: dict[str, str] = {}
        self.warnings: list[str] = []
        self.broken: list[str] = []
        try:
            self._reader = AnyReader([path])
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises many types for unreadable files
            raise Unreadable(self.file, f"not a ROS bag rosbags can read ({type(exc).__name__}: {exc})") from None
        try:
            self._describe(color_topic, depth_topic, info_topic, pose_frame, pose_topic, frames)
        except BaseException:
            self.close()
            raise

    # ---- reading with recovery ---------------------------------------------------------------
    def _messages(self, connections, gaps: list | None = None, gap_key=None) -> Iterator[tuple[object, int, bytes]]:
        """(connection, log time ns, raw) in log-time order. A part the library cannot read (a
        broken chunk) is stepped over: reading restarts after it, one step at a time, and the
        problem is noted in ``broken``; ``gaps`` gets ``gap_key()`` at each such part."""
        start, last, done_at_last, tries = None, None, set(), 0  # tries: restarts since the last message
        end = self._reader.end_time
        while True:
            try:
                for conn, t, raw in self._reader.messages(connections=connections, start=start):
                    key = (conn.topic, t)
                    if last is not None and t == last and key in done_at_last:
                        continue  # a restart at the last time read hands its messages out again
                    if t != last:
                        last, done_at_last = t, set()
                    done_at_last.add(key)
                    tries = 0
                    yield conn, t, raw
                return
            except Exception as exc:  # noqa: BLE001 - corrupt data surfaces as several error types
                where = "the start" if last is None else f"log time {last * 1e-9:.6f} s"
                note = f"unreadable data after {where} ({type(exc).__name__}: {exc})"
                if gaps is not None and (not gaps or gaps[-1] != gap_key()):
                    gaps.append(gap_key())
                if not self.broken or self.broken[-1] != note:
                    self.broken.append(note)
                    log.warning("%s: %s; skipping ahead", self.file, note)
                # First again at the last time read (its other messages), then ahead in steps
                # doubling from 1 ms up to 50 ms, so at most ~50 ms past the broken part is lost.
                if tries == 0:
                    start = last if last is not None else self._reader.start_time + 1_000_000
                else:
                    start += min(2 ** (tries - 1), 50) * 1_000_000
                tries += 1
                if start >= end:
                    return

    def _first(self, topic: _Topic):
        for conn, _, raw in self._messages(topic.connections):
            try:
                return self._reader.deserialize(raw, conn.msgtype)
            except Exception:  # noqa: BLE001 - a bad first message: try the next one
                continue
        return None

    # ---- topics ----------------------------------------------------------------------------------
    def _describe(self, color_topic, depth_topic, info_topic, pose_frame, pose_topic, frames) -> None:
        r = self._reader
        self.is_ros2 = r.is2
        kind = "ROS1 bag" if not r.is2 else (
            "ROS2 bag folder" if self.path.is_dir() else f"ROS2 {self.path.suffix.lstrip('.')} file")
        self.format = kind
        self.topics: dict[str, _Topic] = {}
        for name, info in r.topics.items():
            self.topics[name] = _Topic(name, info.msgtype or "?", int(info.msgcount), connections=list(info.connections))
        for t in self.topics.values():
            if t.msgtype in (IMAGE, COMPRESSED) and t.count:
                msg = self._first(t)
                if msg is None:
                    t.kind = "unknown"
                    continue
                t.kind, t.frame_id = classify(t.msgtype, msg), msg.header.frame_id
                t.encoding = msg.encoding if t.msgtype == IMAGE else msg.format  # as recorded, for messages
                if t.msgtype == IMAGE:
                    t.size = (int(msg.width), int(msg.height))
        self.color = self._pick_image("color", color_topic)
        self.depth = self._pick_image("depth", depth_topic)
        self.info_topic = self._pick_info(info_topic)
        self._read_index(frames)
        self._read_poses(pose_frame, pose_topic)

    def _need(self, name: str, option: str) -> _Topic:
        if name not in self.topics:
            raise RecordingError(self.file, f"{option} {name}: no such topic; topics: " + ", ".join(self.topics))
        return self.topics[name]

    def _pick_image(self, role: str, given: str | None) -> _Topic:
        option = f"--{role}-topic"
        word = "colour" if role == "color" else role
        if given:
            t = self._need(given, option)
            if t.msgtype not in (IMAGE, COMPRESSED):
                raise RecordingError(self.file, f"{option} {given} is a {t.msgtype}, not an Image or CompressedImage")
            want = ("color", "mono") if role == "color" else ("depth",)
            if t.kind not in want:
                raise RecordingError(self.file, f"{option} {given}: encoding {t.encoding!r} is not a supported "
                                                f"{word} encoding (colour: {', '.join(COLOR_ENCODINGS)}, jpeg, png; "
                                                f"depth: 16UC1, mono16, 32FC1, compressedDepth)")
            self.picked[role] = f"{given} (given)"
            return t
        if role == "color":
            cands = [t for t in self.topics.values() if t.kind == "color"] or \
                    [t for t in self.topics.values() if t.kind == "mono"]
            why = "the only colour image topic"
        else:
            cands = [t for t in self.topics.values() if t.kind == "depth"]
            why = "the only depth image topic"
            if len(cands) > 1:  # the one registered to colour: same camera frame, else an "aligned" name
                same = [t for t in cands if t.frame_id == self.color.frame_id]
                aligned = [t for t in cands if "aligned" in t.name]
                if len(same) == 1:
                    cands, why = same, f"the only depth topic in the colour image's frame {self.color.frame_id}"
                elif len(aligned) == 1:
                    cands, why = aligned, "the only depth topic aligned to colour"
        if len(cands) > 1:  # raw and compressed of one stream: the raw one holds the exact pixels
            bases = {t.name.removesuffix("/compressed").removesuffix("/compressedDepth") for t in cands}
            if len(bases) == 1:
                cands = [t for t in cands if t.msgtype == IMAGE] or cands[:1]
                why = "raw and compressed of one stream: the raw one"
        if not cands:
            unknown = [f"{t.name} ({t.encoding})" for t in self.topics.values() if t.kind == "unknown"]
            raise RecordingError(self.file, f"no {word} image topic"
                                 + (f" with a supported encoding (unsupported: {', '.join(unknown)})" if unknown else "")
                                 + "; topics: " + ", ".join(f"{t.name} ({t.msgtype})" for t in self.topics.values()))
        if len(cands) > 1:
            raise RecordingError(self.file, f"several {word} image topics, choose one with {option}: "
                                 + ", ".join(f"{t.name} ({t.encoding})" for t in cands))
        self.picked[role] = f"{cands[0].name} ({why})"
        return cands[0]

    def _pick_info(self, given: str | None) -> _Topic:
        if given:
            t = self._need(given, "--info-topic")
            if t.msgtype != CAMERA_INFO:
                raise RecordingError(self.file, f"--info-topic {given} is a {t.msgtype}, not a CameraInfo")
            self.picked["info"] = f"{given} (given)"
            return t
        cands = [t for t in self.topics.values() if t.msgtype == CAMERA_INFO and t.count]
        if not cands:
            raise RecordingError(self.file, f"no sensor_msgs/CameraInfo topic: the colour topic {self.color.name} "
                                            "needs one for its intrinsics (record the camera_info topic)")
        why = "the only CameraInfo topic"
        if len(cands) > 1:
            ns = self.color.name.rsplit("/image", 1)[0]
            near = [t for t in cands if t.name.startswith(ns + "/")]
            if len(near) == 1:
                cands, why = near, f"the CameraInfo beside the colour topic ({ns}/)"
        if len(cands) > 1:
            raise RecordingError(self.file, "several CameraInfo topics, choose one with --info-topic: "
                                 + ", ".join(t.name for t in cands))
        self.picked["info"] = f"{cands[0].name} ({why})"
        return cands[0]

    # ---- index: stamps, pairs, intrinsics ---------------------------------------------------------
    def _read_index(self, frames: int | None) -> None:
        r = self._reader
        # per topic: (header stamp, log time) in log order; a message that does not decode has no stamp
        seen: dict[str, list[tuple[float, int]]] = {self.color.name: [], self.depth.name: []}
        gaps: list[int] = []  # colour messages read before each unreadable part of the log
        info = None
        for conn, t_log, raw in self._messages(self._frame_connections(), gaps=gaps, gap_key=lambda: len(seen[self.color.name])):
            if conn.topic == self.info_topic.name:
                if info is None:
                    try:
                        info = r.deserialize(raw, conn.msgtype)
                    except Exception:  # noqa: BLE001
                        pass
                if conn.topic not in seen:
                    continue
            try:
                seen[conn.topic].append((_stamp(r.deserialize(raw, conn.msgtype)), t_log))
            except Exception:  # noqa: BLE001 - an undecodable message has no stamp: it is left out
                seen[conn.topic].append((np.nan, t_log))
        if info is None:
            raise RecordingError(self.file, f"{self.info_topic.name} holds no readable CameraInfo message")
        self._build_frames(seen[self.color.name], seen[self.depth.name], gaps, frames)
        K = np.asarray(_field(info, "K"), dtype=float).reshape(-1)
        D = np.asarray(_field(info, "D"), dtype=float).reshape(-1)
        if K.size != 9 or K[0] <= 0 or K[4] <= 0 or not np.all(np.isfinite(K)):
            raise RecordingError(self.file, f"{self.info_topic.name}: CameraInfo K is not a camera matrix: {K.tolist()}")
        if np.any(np.abs(D) > 1e-9):
            self.warnings.append(f"{self.info_topic.name}: lens distortion {D.tolist()} is ignored")
            log.warning("%s: %s", self.file, self.warnings[-1])
        self.intrinsics = Intrinsics(int(info.width), int(info.height), float(K[0]), float(K[4]), float(K[2]), float(K[5]))
        self.info_frame_id = info.header.frame_id
        w, h = self.intrinsics.width, self.intrinsics.height
        for t in (self.color, self.depth):
            if t.size is not None and t.size != (w, h):
                what = "depth" if t is self.depth else "colour"
                raise RecordingError(self.file, f"{what} topic {t.name} is {t.size[0]}x{t.size[1]} but "
                                                f"{self.info_topic.name} says {w}x{h}"
                                     + (": depth must be registered to colour (record an aligned_depth_to_color "
                                        "topic)" if t is self.depth else ""))
        if self.depth.frame_id and self.color.frame_id and self.depth.frame_id != self.color.frame_id:
            self.warnings.append(f"depth frame {self.depth.frame_id!r} differs from colour frame "
                                 f"{self.color.frame_id!r}: taken as registered to colour (same size)")
            log.warning("%s: %s", self.file, self.warnings[-1])

    def _frame_connections(self) -> list:
        """Colour, depth and CameraInfo: the index and the frames read the same set, so that a broken
        part of the log is stepped over the same way both times."""
        out = []
        for t in (self.color, self.depth, self.info_topic):
            out += [c for c in t.connections if c not in out]
        return out

    def _build_frames(self, colors: list, depths: list, gaps: list[int], frames: int | None) -> None:
        """Frames in colour order: (colour log time, depth log time, colour stamp), and a lost
        frame (None, None, nan) for each colour message an unreadable part of the log held."""
        c_t = np.array([s for s, _ in colors], dtype=float)
        d_t = np.array([s for s, _ in depths], dtype=float)
        ok_c = np.flatnonzero(np.isfinite(c_t))
        ok_d = np.flatnonzero(np.isfinite(d_t))
        order_c = ok_c[np.argsort(c_t[ok_c], kind="stable")]
        order_d = ok_d[np.argsort(d_t[ok_d], kind="stable")]
        pairs = dict((int(order_c[i]), int(order_d[j])) for i, j in associate(c_t[order_c], d_t[order_d],
                                                                              self.sync_tolerance))
        good = np.sort(c_t[ok_c])
        period = float(np.median(np.diff(good))) if len(good) > 1 else 1.0 / 30.0
        missing = max(0, self.color.count - len(colors))  # colour messages the index promised but never came
        lost_at: dict[int, int] = {}
        for g in gaps:  # each gap's share from the stamps on either side of it
            if 0 < g < len(colors) and np.isfinite(c_t[g]) and np.isfinite(c_t[g - 1]):
                m = min(missing, max(0, int(round((c_t[g] - c_t[g - 1]) / period)) - 1))
                lost_at[g] = lost_at.get(g, 0) + m
                missing -= m
        if missing and gaps:  # the rest went where no stamp tells: the last gap
            lost_at[gaps[-1]] = lost_at.get(gaps[-1], 0) + missing
        entries = []
        for i in sorted(set(range(len(colors))) | set(lost_at)):
            entries += [(None, None, np.nan)] * lost_at.get(i, 0)
            if i < len(colors) and i in pairs:
                entries.append((colors[i][1], depths[pairs[i]][1], float(c_t[i])))
        self.unpaired_color = len(colors) - len(pairs)
        self.lost_color = sum(lost_at.values())
        if frames is not None:
            entries = entries[:frames]
        self._entries = entries
        ts = np.array([e[2] for e in entries if np.isfinite(e[2])])
        if not len(ts):
            raise RecordingError(self.file, f"no colour message of {self.color.name} has a depth message of "
                                            f"{self.depth.name} within {self.sync_tolerance * 1e3:.0f} ms")
        self.t0 = float(ts[0])
        step = float(np.median(np.diff(ts))) if len(ts) > 1 else 0.0
        self.frame_rate = 1.0 / step if step > 0 else 30.0

    # ---- poses -----------------------------------------------------------------------------------
    def _read_poses(self, pose_frame: str | None, pose_topic: str | None) -> None:
        r = self._reader
        cam = self.color.frame_id
        if pose_frame and pose_frame in self.topics and pose_topic is None:
            pose_topic, pose_frame = pose_frame, None  # --pose-frame given a pose topic's name
        tf_topics = [t for t in self.topics.values() if t.msgtype == TF]
        edges: dict[tuple[str, str], _Track] = {}
        parent: dict[str, str] = {}
        for t in tf_topics:
            static = "static" in t.name
            for conn, _, raw in self._messages(t.connections):
                try:
                    msg = r.deserialize(raw, conn.msgtype)
                except Exception:  # noqa: BLE001
                    continue
                for ts in msg.transforms:
                    a, b = ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/")
                    tr = edges.setdefault((a, b), _Track())
                    tr.static = tr.static or static
                    tr.add(_stamp(ts), _transform_matrix(ts.transform))
                    parent.setdefault(b, a)
        for tr in edges.values():
            tr.finish()
        self._edges, self._parent = edges, parent
        self._pose_track: _Track | None = None
        self._chain: list[tuple[str, str]] = []
        self._tail: list[tuple[str, str]] = []  # static chain from the pose topic's frame to the camera
        cam = cam.lstrip("/")
        self.camera_frame = cam

        def chain_up(frame: str, stop: str | None = None) -> list[str]:
            out = [frame]
            while out[-1] in parent and out[-1] != stop and len(out) < 64:
                out.append(parent[out[-1]])
            return out

        pose_topics = [t for t in self.topics.values() if t.msgtype in (ODOMETRY, POSE_STAMPED) and t.count]
        up = chain_up(cam)
        # A chain of static transforms only (base_link -> camera) is the mount, not the motion: an
        # Odometry / PoseStamped topic then gives the motion, unless a fixed frame was asked for.
        moving = any(not edges[(up[k + 1], up[k])].static for k in range(len(up) - 1))
        use_tf = pose_topic is None and cam in parent and (moving or pose_frame or not pose_topics)
        if use_tf:
            up = chain_up(cam)
            if pose_frame:
                if pose_frame not in up:
                    raise RecordingError(self.file, f"--pose-frame {pose_frame}: /tf has no chain from it to the "
                                                    f"camera frame {cam}; frames above the camera: {', '.join(up[1:])}")
                fixed, why = pose_frame, "given"
            else:
                named = [f for f in ("map", "odom", "world") if f in up]
                fixed = named[0] if named else up[-1]
                why = f"{fixed!r} is above the camera in /tf" if named else "the root of the camera's /tf tree"
            path = up[: up.index(fixed) + 1]
            self._chain = [(path[k + 1], path[k]) for k in range(len(path) - 1)][::-1]
            self.pose_frame = fixed
            self.picked["poses"] = f"/tf chain {' -> '.join(path[::-1])} ({why})"
        elif pose_topic is not None or pose_topics:
            if pose_topic is None and len(pose_topics) > 1:
                raise RecordingError(self.file, "several pose topics and no /tf chain to the camera frame "
                                                f"{cam}; choose one with --pose-frame TOPIC: "
                                     + ", ".join(f"{t.name} ({t.msgtype})" for t in pose_topics))
            t = self._need(pose_topic, "--pose-frame") if pose_topic else pose_topics[0]
            if t.msgtype not in (ODOMETRY, POSE_STAMPED):
                raise RecordingError(self.file, f"pose topic {t.name} is a {t.msgtype}, not Odometry or PoseStamped")
            track, child = _Track(), ""
            self.pose_frame = None  # the messages' header frame; stays None when none of them reads
            for conn, _, raw in self._messages(t.connections):
                try:
                    msg = r.deserialize(raw, conn.msgtype)
                except Exception:  # noqa: BLE001
                    continue
                pose = msg.pose.pose if t.msgtype == ODOMETRY else msg.pose
                child = (msg.child_frame_id if t.msgtype == ODOMETRY else "") or child
                self.pose_frame = msg.header.frame_id
                track.add(_stamp(msg), _pose_matrix(pose))
            track.finish()
            child = child.lstrip("/")
            if child and child != cam:  # the pose is of the robot's base: reach the camera through /tf
                up = chain_up(cam)
                if child not in up:
                    raise RecordingError(self.file, f"{t.name} gives the pose of {child!r}, but /tf has no chain "
                                                    f"from it to the camera frame {cam!r}")
                path = up[: up.index(child) + 1]
                self._tail = [(path[k + 1], path[k]) for k in range(len(path) - 1)][::-1]
            self._pose_track = track
            self.picked["poses"] = f"{t.name} ({t.msgtype.rsplit('/', 1)[-1]}" + (
                f", then /tf {child} -> {cam})" if self._tail else ")")
        self.has_poses = bool(self._chain) or self._pose_track is not None
        self.pose_source = "tf" if self._chain else ("pose topic" if self.has_poses else "none")
        if not self.has_poses:
            self.pose_frame = None
            self.picked["poses"] = (f"none: no /tf chain to the camera frame {cam!r} and no Odometry/PoseStamped "
                                    "topic (semmap runs RGB-D odometry)")

    def _compose(self, links: list[tuple[str, str]], t: float) -> np.ndarray | None:
        T = np.eye(4)
        for a, b in links:
            E = self._edges[(a, b)].at(t)
            if E is None:
                return None
            T = T @ E
        return T

    def pose_at(self, t: float) -> np.ndarray | None:
        if self._pose_track is not None:
            base = self._pose_track.at(t)
            tail = self._compose(self._tail, t)
            return None if base is None or tail is None else base @ tail
        return self._compose(self._chain, t)

    # ---- frames ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._entries)

    def frame_span(self) -> tuple[int, int] | None:
        return (self.first_frame, self.first_frame + len(self._entries) - 1) if self._entries else None

    def __iter__(self) -> Iterator[Frame]:
        want = {}
        for k, (c, d, _) in enumerate(self._entries):
            if c is not None:
                want.setdefault((self.color.name, c), []).append(("c", k))
                want.setdefault((self.depth.name, d), []).append(("d", k))
        have: dict[int, dict] = {}
        nxt = 0  # next frame to hand out, in order

        def lost(k: int) -> None:
            self.skip(self.first_frame + k, self.file, "its colour message lies in an unreadable part of the log"
                      + (f" ({self.broken[0]})" if self.broken else ""))

        for conn, t_log, raw in self._messages(self._frame_connections()):
            for role, k in want.get((conn.topic, t_log), ()):
                have.setdefault(k, {})[role] = (conn.msgtype, raw)
            while nxt < len(self._entries):
                if self._entries[nxt][0] is None:
                    lost(nxt)
                elif len(have.get(nxt, ())) == 2:
                    parts = have.pop(nxt)
                    frame = self._frame(nxt, parts["c"], parts["d"])
                    if frame is not None:
                        yield frame
                else:
                    break
                nxt += 1
        for k in range(nxt, len(self._entries)):  # frames whose messages never came
            if self._entries[k][0] is None:
                lost(k)
            else:
                self.skip(self.first_frame + k, self.file, "its colour or depth message could not be read"
                          + (f" ({self.broken[-1]})" if self.broken else ""))

    def _frame(self, k: int, color: tuple, depth: tuple) -> Frame | None:
        r = self._reader
        t_c = self._entries[k][2]
        n = self.first_frame + k
        try:
            cmsg = r.deserialize(color[1], color[0])
            rgb, jpeg = decode_color(self.color.msgtype, cmsg)
        except Exception as exc:  # noqa: BLE001
            self.skip(n, self.file, f"colour message on {self.color.name} at {t_c:.6f} s: {exc}")
            return None
        try:
            dmsg = r.deserialize(depth[1], depth[0])
            d = decode_depth(self.depth.msgtype, dmsg)
        except Exception as exc:  # noqa: BLE001
            self.skip(n, self.file, f"depth message on {self.depth.name} near {t_c:.6f} s: {exc}")
            return None
        w, h = self.intrinsics.width, self.intrinsics.height
        if rgb.shape[1::-1] != (w, h):
            self.skip(n, self.file, f"colour on {self.color.name} is {rgb.shape[1]}x{rgb.shape[0]} but the "
                                    f"CameraInfo says {w}x{h}")
            return None
        if d.shape[::-1] != (w, h):
            self.skip(n, self.file, f"depth on {self.depth.name} is {d.shape[1]}x{d.shape[0]} but colour is "
                                    f"{w}x{h}: depth must be registered to colour")
            return None
        pose = None
        if self.has_poses:
            pose = self.pose_at(t_c)
            if pose is None:
                self.skip(n, self.file, f"no pose ({self.picked['poses']}) at colour stamp {t_c:.6f} s")
                return None
            try:
                check_pose(pose, self.file, n)
            except RecordingError as exc:
                self.skip(n, self.file, str(exc).split(": ", 1)[-1])
                return None
        return Frame(index=n, timestamp=t_c - self.t0, rgb=rgb, depth=d, intrinsics=self.intrinsics,
                     world_from_camera=pose, rgb_jpeg=jpeg)

    # ---- info ------------------------------------------------------------------------------------
    def info(self) -> dict:
        out = super().info()
        ts = [e[2] for e in self._entries if np.isfinite(e[2])]
        if len(ts) > 1:
            out["duration_s"] = float(ts[-1] - ts[0] + 1.0 / self.frame_rate)
        topics = []
        for t in self.topics.values():
            extra = f", {t.encoding}" if t.encoding else ""
            topics.append(f"{t.name}: {t.msgtype}, {t.count} messages{extra}")
        depths = []
        for f in self:
            depths.append(f.depth)
            if len(depths) >= 10:
                break
        out.update(format=self.format, file=self.file, topics=topics,
                   picked=[f"{k}: {v}" for k, v in self.picked.items()],
                   streams=[self.color.name, self.depth.name, self.info_topic.name],
                   pose_frame=self.pose_frame, camera_frame=self.camera_frame,
                   sync_tolerance_s=self.sync_tolerance, unpaired_color_messages=self.unpaired_color,
                   lost_color_messages=self.lost_color,
                   first_stamp=f"{self.t0:.6f} s (frame times count from it)", warnings=self.warnings + self.broken)
        if self.manifest:
            out["manifest"] = self.manifest
        out.update(depth_stats(depths))
        return out

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None and reader.stack is not None:
            reader.close()


def _open(uri: str, **options) -> Source:
    try:
        return RosbagSource(uri, **options)
    except Unreadable as exc:
        if Path(uri).suffix.lower() not in (".bag", ".db3"):
            raise
        # Not readable as a ROS bag: maybe librealsense can still play it; else say both.
        from ._io import _reason
        from .realsense import RealSenseRecording

        try:
            return RealSenseRecording(uri, **options)
        except RecordingError as rs_exc:
            raise RecordingError(exc.path, f"not a RealSense recording or a ROS bag rosbags can read (rosbags: "
                                           f"{_reason(exc).removeprefix('not a ROS bag rosbags can read ')}; "
                                           f"librealsense: {_reason(rs_exc)})") from None


register("rosbag", matches, _open,
         "ROS1 .bag, ROS2 folder/.db3/.mcap robot log (sensor_msgs Image/CompressedImage, CameraInfo, /tf)",
         priority=4)
