"""ROS message types and decoding: colour and depth images to arrays, transforms and poses to 4x4 matrices."""
from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from .._io import _check_complete, pose_from_tq

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16uc1", "mono16", "32fc1")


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
