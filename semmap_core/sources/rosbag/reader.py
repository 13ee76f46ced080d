"""``RosbagSource``: opening a robot log, reading it past broken parts, and its frames in log order."""
from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ...errors import RecordingError
from ...frame import Frame
from .._io import check_pose, depth_stats
from ..base import Source
from .files import _log_path, _manifest_bag
from .index import IndexPass
from .messages import COMPRESSED, IMAGE, classify, decode_color, decode_depth
from .poses import PoseReader
from .topics import TopicPicker, _Topic

log = logging.getLogger("semmap.sources.rosbag")

SYNC_TOLERANCE_S = 0.02  # TUM's associate.py default


class Unreadable(RecordingError):
    """rosbags cannot open the file at all (``_open`` then tries the RealSense reader on a .bag/.db3)."""


class RosbagSource(TopicPicker, IndexPass, PoseReader, Source):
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
        depths = self._first_depths(10)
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

    def _first_depths(self, n: int) -> list[np.ndarray]:
        """The depth images of the first ``n`` readable frames, for ``info()``'s depth statistics;
        the frames read here are not counted as skips (info changes no state)."""
        skipped, broken = list(self.skipped), list(self.broken)
        frames = iter(self)
        try:
            return [f.depth for _, f in zip(range(n), frames)]
        finally:
            frames.close()
            self.skipped, self.broken = skipped, broken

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
        from .._io import _reason
        from ..realsense import RealSenseRecording

        try:
            return RealSenseRecording(uri, **options)
        except RecordingError as rs_exc:
            raise RecordingError(exc.path, f"not a RealSense recording or a ROS bag rosbags can read (rosbags: "
                                           f"{_reason(exc).removeprefix('not a ROS bag rosbags can read ')}; "
                                           f"librealsense: {_reason(rs_exc)})") from None
