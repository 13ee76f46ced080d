"""Intel RealSense: recordings (ROS1 ``.bag``, ROS2 ``.db3``) and a live camera (``realsense://[serial]``).

pyrealsense2 is an optional extra and is imported only when a RealSense source is opened.

Playback does not use ``rs.pipeline``: its syncer drops the first frameset of a recording and
hands out the pose that arrived *before* each image (one frame stale). Instead every sensor of
the playback device gets a callback that copies the frame into a bounded queue; with real-time
playback off, librealsense waits for the callback, so the queue throttles reading and nothing is
dropped (playback is paused while the sensors start, or the first sensor's start plays frames
the others miss). Frames are then paired by device timestamp: colour is the reference, the nearest depth
within half a frame period joins it, and the pose stream is interpolated at the colour timestamp.

Depth is aligned to colour with the depth->colour extrinsics of the stream profiles (our own
numpy reprojection, ``_io.reproject_depth``; ``align_depth``: at the colour camera's pixel density
or the depth camera's, whichever is lower, so HD colour with smaller depth gets no holes); when the recording stores no extrinsics and both
streams have the same intrinsics (software-device recordings such as the shared bag), depth is
taken as already registered. Lens distortion coefficients are ignored (D4xx depth has none and
the colour coefficients are usually zero); a warning says so when they are not.

The pose stream (T265) gives world_from_pose_sensor; ``pose_from_color`` (4x4, option
``pose_extrinsic``) maps the colour camera into the pose sensor's frame: world_from_camera =
world_from_pose_sensor @ pose_from_color. Identity by default (right for the shared bag); a real
T265 + D4xx rig needs its mount's extrinsic (T265 axes are x right, y up, z backwards).
"""
from __future__ import annotations

import atexit
import itertools
import logging
import queue
import threading
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np

from ..errors import RecordingError
from ..frame import Frame, Intrinsics
from ._io import depth_stats, pose_from_tq, reproject_depth, slerp_pose
from .base import Source, register

log = logging.getLogger("semmap.sources.realsense")
SCHEME = "realsense://"

# Playbacks still running (a generator abandoned mid-recording). librealsense calls back into
# Python from its own threads, which crashes the interpreter if it happens during shutdown, so
# they are stopped at exit at the latest.
_ACTIVE: dict[int, tuple[threading.Event, list]] = {}
_END_QUIET_S = 0.5  # quiet time after the end of playback before the last frame is assumed in


def _stop_playback(key: int) -> None:
    entry = _ACTIVE.pop(key, None)
    if entry is None:
        return
    stop, sensors = entry
    stop.set()
    for s in sensors:
        try:
            s.stop()
            s.close()
        except RuntimeError:
            pass


@atexit.register
def _stop_all() -> None:
    for key in list(_ACTIVE):
        _stop_playback(key)


def _rs(uri: str):
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise RecordingError(uri, "reading RealSense recordings needs pyrealsense2: "
                                  "pip install 'semmap[realsense]' (and the system library libusb-1.0-0)") from None
    return rs


def matches(uri: str) -> bool:
    return uri.startswith(SCHEME) or (Path(uri).suffix.lower() in (".bag", ".db3") and Path(uri).is_file())


def intrinsics_of(profile) -> tuple[Intrinsics, list[float]]:
    i = profile.as_video_stream_profile().get_intrinsics()
    return Intrinsics(i.width, i.height, float(i.fx), float(i.fy), float(i.ppx), float(i.ppy)), list(i.coeffs)


def color_to_rgb(data: np.ndarray, fmt: str) -> np.ndarray:
    """RGB uint8 of a colour frame's pixels in librealsense format ``fmt`` (e.g. 'rgb8')."""
    if fmt == "rgb8":
        return np.ascontiguousarray(data)
    if fmt == "bgr8":
        return cv2.cvtColor(data, cv2.COLOR_BGR2RGB)
    if fmt == "rgba8":
        return cv2.cvtColor(data, cv2.COLOR_RGBA2RGB)
    if fmt == "bgra8":
        return cv2.cvtColor(data, cv2.COLOR_BGRA2RGB)
    if fmt == "yuyv":
        return cv2.cvtColor(data.reshape(data.shape[0], -1, 2), cv2.COLOR_YUV2RGB_YUYV)
    raise ValueError(f"unsupported colour format {fmt}")


def align_depth(depth: np.ndarray, depth_intr: Intrinsics, color_intr: Intrinsics,
                color_from_depth: np.ndarray) -> np.ndarray:
    """Depth (metres, depth camera) in the colour camera, colour-sized. ``reproject_depth`` splats
    a depth pixel onto one colour pixel, so a colour camera with more pixels per degree (1280x720
    colour, 848x480 depth) gets holes; the splat is then done at a colour pinhole scaled down to
    the depth camera's density and enlarged by nearest neighbour (one surface per pixel)."""
    s = min(1.0, depth_intr.fx / color_intr.fx, depth_intr.fy / color_intr.fy)
    if s >= 1.0:
        return reproject_depth(depth, depth_intr, color_intr, color_from_depth)
    w, h = max(1, int(np.floor(color_intr.width * s))), max(1, int(np.floor(color_intr.height * s)))
    sx, sy = w / color_intr.width, h / color_intr.height
    # pixel centres: small pixel u' covers colour pixels around (u' + 0.5) / s - 0.5
    small = Intrinsics(w, h, color_intr.fx * sx, color_intr.fy * sy, (color_intr.cx + 0.5) * sx - 0.5,
                       (color_intr.cy + 0.5) * sy - 0.5)
    out = reproject_depth(depth, depth_intr, small, color_from_depth)
    return cv2.resize(out, (color_intr.width, color_intr.height), interpolation=cv2.INTER_NEAREST)


class _Streams:
    """Intrinsics, extrinsics and depth units of one device, and the frame -> Frame conversion."""

    def __init__(self, uri: str, depth_profile, color_profile, depth_units: float):
        self.uri = uri
        self.depth_intr, dcoef = intrinsics_of(depth_profile)
        self.color_intr, ccoef = intrinsics_of(color_profile)
        # depth_units is stored as float32 (0.001 arrives as 0.0010000000475); dividing by the
        # whole number of units per metre it stands for gives the depth the sensor meant.
        per_m = 1.0 / float(depth_units)
        self.units_per_metre = float(round(per_m)) if abs(per_m - round(per_m)) < 1e-3 * per_m else per_m
        self.depth_units = 1.0 / self.units_per_metre
        self.color_format = str(color_profile.format()).split(".")[-1]
        self.fps = float(color_profile.fps()) or 30.0
        try:
            e = depth_profile.get_extrinsics_to(color_profile)
            T = np.eye(4)
            T[:3, :3] = np.array(e.rotation, dtype=float).reshape(3, 3).T  # librealsense stores column-major
            T[:3, 3] = e.translation
            self.color_from_depth: np.ndarray | None = T
        except RuntimeError:
            self.color_from_depth = None
        same_camera = self.depth_intr == self.color_intr
        identity = self.color_from_depth is None or np.allclose(self.color_from_depth, np.eye(4), atol=1e-9)
        if self.color_from_depth is None and not same_camera:
            log.warning("%s: no depth->colour extrinsics stored; assuming the cameras coincide", uri)
        self.registered = identity and same_camera
        if not self.registered and self.color_from_depth is None:
            self.color_from_depth = np.eye(4)
        if any(abs(c) > 1e-9 for c in dcoef + ccoef):
            log.warning("%s: lens distortion coefficients are ignored when aligning depth to colour", uri)

    def convert(self, index: int, timestamp: float, color: np.ndarray, depth_raw: np.ndarray,
                pose: np.ndarray | None) -> Frame:
        rgb = color_to_rgb(color, self.color_format)
        depth = depth_raw.astype(np.float32) / np.float32(self.units_per_metre)
        if not self.registered:
            depth = align_depth(depth, self.depth_intr, self.color_intr, self.color_from_depth)
        return Frame(index=index, timestamp=timestamp, rgb=rgb, depth=depth, intrinsics=self.color_intr,
                     world_from_camera=pose)


def frame_data(f) -> tuple[str, float, np.ndarray | tuple]:
    """(stream name, device timestamp in s, copied data) of one rs.frame: pixels for video,
    (tx, ty, tz, qx, qy, qz, qw) for pose frames. Copies, so the frame can go back to its pool."""
    stream = str(f.get_profile().stream_type()).split(".")[-1]
    t = f.get_timestamp() / 1000.0
    if f.is_pose_frame():
        p = f.as_pose_frame().get_pose_data()
        return stream, t, (p.translation.x, p.translation.y, p.translation.z,
                           p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w)
    return stream, t, np.asanyarray(f.get_data()).copy()


def _depth_units(sensor, rs, default: float = 0.001) -> float:
    try:
        if sensor.supports(rs.option.depth_units):
            return float(sensor.get_option(rs.option.depth_units))
    except RuntimeError:
        pass
    return default


class RealSenseRecording(Source):
    """A ``.bag`` / ``.db3`` played back with no camera attached."""

    def __init__(self, uri: str, pose_extrinsic: np.ndarray | None = None, frames: int | None = None,
                 **_: object):
        super().__init__()
        rs = _rs(uri)
        self.uri = uri
        self._max_frames = frames
        self.pose_from_color = np.eye(4) if pose_extrinsic is None else np.asarray(pose_extrinsic, float)
        try:
            dev = rs.context().load_device(str(uri))
        except RuntimeError as exc:
            raise RecordingError(uri, f"not a RealSense recording ({exc})") from None
        self._describe(dev, rs)
        self._len: int | None = None
        self._playbacks: set[int] = set()

    def close(self) -> None:
        for key in list(self._playbacks):
            _stop_playback(key)
        self._playbacks.clear()

    def _describe(self, dev, rs) -> None:
        self.device_name = dev.get_info(rs.camera_info.name) if dev.supports(rs.camera_info.name) else ""
        depth_p = color_p = None
        units = 0.001
        self.streams: list[str] = []
        for s in dev.query_sensors():
            for p in s.get_stream_profiles():
                kind = str(p.stream_type()).split(".")[-1]
                self.streams.append(f"{kind} {p.format()} @ {p.fps()} fps".replace("format.", ""))
                if kind == "depth" and depth_p is None:
                    depth_p, units = p, _depth_units(s, rs)
                elif kind == "color" and color_p is None:
                    color_p = p
        if depth_p is None or color_p is None:
            raise RecordingError(self.uri, "not a RealSense recording with colour and depth streams; found: "
                                           + (", ".join(self.streams) or "no streams"))
        self.s = _Streams(self.uri, depth_p, color_p, units)
        self.intrinsics = self.s.color_intr
        self.frame_rate = self.s.fps
        self.has_poses = any(x.startswith("pose") for x in self.streams)
        self.pose_source = "pose stream" if self.has_poses else "none"

    # ---- playback ---------------------------------------------------------------------------
    def _items(self, metadata_only: bool = False):
        """Yield (stream, t, data) in file order through a bounded queue (see module doc)."""
        rs = _rs(self.uri)
        dev = rs.context().load_device(str(self.uri))
        pb = dev.as_playback()
        pb.set_real_time(False)
        q: queue.Queue = queue.Queue(maxsize=8)
        stop = threading.Event()

        def on_frame(f) -> None:
            try:
                item = frame_data(f) if not metadata_only else (
                    str(f.get_profile().stream_type()).split(".")[-1], f.get_timestamp() / 1000.0, None)
            except Exception as exc:  # a frame librealsense cannot hand over
                item = ("error", 0.0, str(exc))
            while not stop.is_set():
                try:
                    q.put(item, timeout=0.1)
                    return
                except queue.Full:
                    continue

        # End of playback: the device goes playing -> stopped, but its sensor threads may still
        # be handing over the last frames (seconds later on a loaded machine). So the end is a
        # "stopped" seen after "playing", followed by a quiet spell with nothing in the queue.
        played = threading.Event()
        stopped = threading.Event()

        def on_status(status) -> None:
            if status == rs.playback_status.playing:
                played.set()
            elif status == rs.playback_status.stopped and played.is_set():
                stopped.set()

        pb.set_status_changed_callback(on_status)
        started: list = []
        key = id(started)
        _ACTIVE[key] = (stop, started)
        self._playbacks.add(key)
        try:
            sensors = dev.query_sensors()
            for s in sensors:
                s.open(s.get_stream_profiles())
            # Starting the first sensor starts playback: hold it until every sensor listens.
            pb.pause()
            for s in sensors:
                s.start(on_frame)
                started.append(s)
            pb.resume()
            last_item = time.monotonic()
            while True:
                try:
                    item = q.get(timeout=0.05)
                except queue.Empty:
                    quiet = time.monotonic() - last_item
                    if (stopped.is_set() or (played.is_set() and pb.current_status() == rs.playback_status.stopped)) \
                            and quiet > _END_QUIET_S:
                        break
                    if quiet > 10.0:
                        log.warning("%s: playback stalled for 10 s; stopping", self.uri)
                        break
                    continue
                last_item = time.monotonic()
                yield item
        finally:
            self._playbacks.discard(key)
            _stop_playback(key)

    def __len__(self) -> int:
        """Colour frames in the recording (counted once by a metadata-only pass: the container
        does not store a frame count, and its duration is not reliable)."""
        if self._len is None:
            ts = [t for k, t, _ in self._items(metadata_only=True) if k == "color"]
            if self._max_frames is not None:
                ts = ts[:self._max_frames]
            self._len = len(ts)
            self._span = (ts[0], ts[-1]) if ts else (None, None)
        return self._len

    def __iter__(self):
        half = 0.5 / self.frame_rate
        # Bounded: a stream that stops (colour gone, depth still coming) must not fill memory.
        colors: deque = deque(maxlen=64)
        depths: deque = deque(maxlen=64)
        poses: deque = deque(maxlen=1024)  # T265 poses come at 200 Hz
        last_t = {"color": -np.inf, "depth": -np.inf, "pose": -np.inf}
        emitted = [0]
        prev_t = [-np.inf]
        count = [0]

        def ready(t: float, final: bool) -> bool:
            # A depth (pose) sample at or after t has arrived, so no later one can be nearer.
            return final or (last_t["depth"] >= t and (not self.has_poses or last_t["pose"] >= t))

        def emit(final: bool):
            while colors and ready(colors[0][0], final):
                t, color = colors.popleft()
                n = count[0]
                count[0] += 1
                if t <= prev_t[0]:
                    self.skip(n, self.uri, f"colour timestamp {t:.6f} s is not after the previous {prev_t[0]:.6f} s")
                    continue
                prev_t[0] = t
                if not depths:
                    self.skip(n, self.uri, f"no depth frame near colour time {t:.6f} s")
                    continue
                j = int(np.argmin([abs(dt - t) for dt, _ in depths]))
                dt, draw = depths[j]
                if abs(dt - t) > half:
                    self.skip(n, self.uri, f"nearest depth frame is {abs(dt - t) * 1e3:.1f} ms from colour")
                    continue
                if draw.shape[::-1] != (self.s.depth_intr.width, self.s.depth_intr.height) \
                        or color.shape[1::-1] != (self.s.color_intr.width, self.s.color_intr.height):
                    self.skip(n, self.uri, "frame size differs from its stream profile")
                    continue
                pose = None
                if self.has_poses:
                    try:
                        pose = self._pose_at(poses, t)
                    except ValueError as exc:  # a zero or NaN quaternion in the stream
                        self.skip(n, self.uri, f"pose-stream sample at colour time {t:.6f} s is no pose: {exc}")
                        continue
                    if pose is None:
                        self.skip(n, self.uri, f"no pose-stream sample around colour time {t:.6f} s")
                        continue
                    if not np.all(np.isfinite(pose)):
                        self.skip(n, self.uri, f"pose-stream sample at colour time {t:.6f} s holds NaN or inf")
                        continue
                    pose = pose @ self.pose_from_color
                # Keep one depth before t for the next colour frame; older ones are not needed.
                while len(depths) > 1 and depths[1][0] <= t:
                    depths.popleft()
                while len(poses) > 2 and poses[1][0] <= t:
                    poses.popleft()
                yield self.s.convert(n, t, color, draw, pose)
                emitted[0] += 1
                if self._max_frames is not None and emitted[0] >= self._max_frames:
                    return

        for kind, t, data in self._items():
            if kind == "error":
                self.skip(count[0], self.uri, f"librealsense could not hand over a frame: {data}")
                continue
            if kind == "color":
                colors.append((t, data))
            elif kind == "depth":
                depths.append((t, data))
            elif kind == "pose":
                poses.append((t, data))
            else:
                continue
            last_t[kind] = max(last_t[kind], t)
            yield from emit(final=False)
            if self._max_frames is not None and emitted[0] >= self._max_frames:
                return
        yield from emit(final=True)

    @staticmethod
    def _pose_at(poses: deque, t: float) -> np.ndarray | None:
        ts = [p[0] for p in poses]
        if not ts:
            return None
        k = int(np.searchsorted(ts, t))
        for j in (k - 1, k):  # a sample at t (up to timestamp rounding) is used as it is
            if 0 <= j < len(ts) and abs(ts[j] - t) < 1e-6:
                return pose_from_tq(list(poses[j][1]))
        if 0 < k < len(ts):
            return slerp_pose(t, ts[k - 1], pose_from_tq(list(poses[k - 1][1])), ts[k],
                              pose_from_tq(list(poses[k][1])))
        return None

    def info(self) -> dict:
        out = super().info()  # len() runs the metadata pass that also finds the time span
        first, last = self._span
        depths = [f.depth for f in itertools.islice(iter(self), 10)]
        out.update(format=f"RealSense {Path(self.uri).suffix.lstrip('.')}", device=self.device_name,
                   streams=self.streams, depth_units_m=self.s.depth_units,
                   depth_registered=self.s.registered, first_timestamp_s=first, last_timestamp_s=last)
        if first is not None and len(self) > 1:
            out["duration_s"] = last - first + 1.0 / self.frame_rate
        out.update(depth_stats(depths))
        return out


class RealSenseCamera(Source):
    """A live camera (``realsense://`` = the first one, ``realsense://SERIAL`` = that one)."""

    is_live = True

    def __init__(self, uri: str, width: int = 640, height: int = 480, fps: int = 30, **_: object):
        super().__init__()
        rs = _rs(uri)
        self.uri = uri
        serial = uri[len(SCHEME):].strip("/")
        devices = {d.get_info(rs.camera_info.serial_number): d for d in rs.context().query_devices()}
        if not devices:
            raise RecordingError(uri, "no RealSense camera is connected")
        if serial and serial not in devices:
            raise RecordingError(uri, f"no camera with serial {serial}; connected: {', '.join(devices)}")
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        self._pipe = rs.pipeline()
        try:
            prof = self._pipe.start(cfg)
        except RuntimeError as exc:
            raise RecordingError(uri, f"cannot start the camera: {exc}") from None
        dev = prof.get_device()
        depth_sensor = dev.first_depth_sensor()
        self.s = _Streams(uri, prof.get_stream(rs.stream.depth), prof.get_stream(rs.stream.color),
                          _depth_units(depth_sensor, rs))
        self.intrinsics = self.s.color_intr
        self.frame_rate = self.s.fps
        self.has_poses = False
        self.pose_source = "none"
        self.streams = [f"depth z16 {width}x{height}@{fps}", f"color rgb8 {width}x{height}@{fps}"]

    def __len__(self) -> int:
        return 0

    def __iter__(self):
        i = 0
        while True:
            try:
                fs = self._pipe.wait_for_frames(5000)
            except RuntimeError as exc:
                raise RecordingError(self.uri, f"camera stopped delivering frames: {exc}") from None
            frame = frameset_to_frame(self.s, fs, i)
            if frame is None:
                self.skip(i, self.uri, "frameset without colour or depth")
            else:
                yield frame
            i += 1

    def info(self) -> dict:
        out = super().info()
        out.update(format="RealSense camera", streams=self.streams, depth_units_m=self.s.depth_units)
        return out

    def close(self) -> None:
        try:
            self._pipe.stop()
        except RuntimeError:
            pass


def frameset_to_frame(streams: _Streams, fs, index: int) -> Frame | None:
    """Frame of a live frameset (colour + depth), or None when one of them is missing."""
    depth = fs.get_depth_frame()
    color = fs.get_color_frame()
    if not depth or not color:
        return None
    _, t, c = frame_data(color)
    _, _, d = frame_data(depth)
    return streams.convert(index, t, c, d, None)


def _open(uri: str, **options) -> Source:
    if uri.startswith(SCHEME):
        return RealSenseCamera(uri, **options)
    return RealSenseRecording(uri, **options)


register("realsense", matches, _open, "RealSense .bag/.db3 recording or realsense://[serial] camera", priority=3)
