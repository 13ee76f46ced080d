"""Streams one ``FrameResult`` per frame to Rerun: every stage of the pipeline, on the ``frame``
timeline and the recording's own ``time``.

The logger reads only the FrameResult (semmap_core.results), never the stages. It is given an
explicit ``rr.RecordingStream`` (no global Rerun state) and is used from one thread only (the
runner's logger thread): Rerun's current time is per thread.

Entity layout (the blueprint in ``blueprint.py`` and the tests rely on these paths):

- ``/``                                  ViewCoordinates RIGHT_HAND_Z_UP (static): the 3D view's
                                         frame ("level"), z up, floor at z = 0 when known
- ``world``                              Transform3D, level_from_world (``Upright``): the map frame
                                         turned so that its up direction is +z, the first camera
                                         above the origin looking along +x; logged once the up
                                         direction is known (from the start for a recording whose
                                         up axis is known: ``known_up``) and again when it moves
- ``world/camera``                       Transform3D, world_from_camera
- ``world/camera/image``                 Pinhole (RDF = OpenCV optical frame)
- ``world/camera/image/rgb``             colour, JPEG (the recording's own file when it is one:
                                         ``Frame.rgb_jpeg``; keeps .rrd files and memory small)
- ``world/camera/image/depth``           depth: the recording's own 16-bit PNG when it has one
                                         (``Frame.depth_png``), else uint16 mm: EncodedDepthImage PNG
                                         (``depth_encoding="png"``, default) or DepthImage (``"raw"``)
                                         colour and depth every ``image_every`` frames (ImageStride);
                                         everything else below every frame
- ``world/camera/image/detections/<d>``  Boxes2D, raw boxes of detector <d>
- ``world/camera/image/fused``           Boxes2D after fusion
- ``world/camera/image/tracked``         Boxes2D labelled with SORT track ids
- ``world/camera/segments/chosen``       Points3D, the chosen cluster of each detection
- ``world/camera/segments/rejected``     Points3D, the other clusters (dimmer, smaller)
- ``world/camera/segments/boxes``        Boxes3D around each chosen cluster (camera frame), no text
- ``world/camera/debug/segments``        the debug layer (hidden in the default blueprint): each
                                         segment's text (track, class, clusters, eq. 1 score)
- ``world/map/objects``                  Boxes3D, the object map (static: class colour, dynamic: red),
                                         labelled with the class only; per instance (Rerun's
                                         selection panel) ``object_id``, ``persistence``,
                                         ``updates``, ``points``, ``top_classes``, ``details``
- ``world/map/objects/<id>/...``         the object inspector's series (``INSPECT_SERIES``):
                                         persistence, points, size (x y z), class/<name> (top 3),
                                         event (1 = updated, 0 = missed), sent as columns with the
                                         timings; ``log`` TextLog of the pinned object (``inspect``)
- ``world/map/trajectories``             LineStrips3D of the dynamic objects in the map (no text)
- ``world/map/departed/<id>``            LineStrips3D of a deleted dynamic object's path (logged once)
- ``world/camera_path/<k>``              LineStrips3D of the camera, in pieces of CAMERA_PATH_PIECE
- ``world/layers/obstacles``, ``world/layers/semantic_grid``, ``layers/semantic_grid``
                                         optional map layers (TSDF points, grid cells, grid image)
- ``timings/<stage>``                    Scalars, ms per stage  } buffered and sent as columns every
- ``counts/<what>``                      Scalars, object and      } ``series_every`` frames (and at
                                         detection counts         } ``flush()``)
- ``log/warnings``, ``log/events``       TextLog

Objects are logged as one batch per frame, so an object the map deleted is gone from the next
frame's batch: that is how "cleared when deleted" shows (and the deletion is a text event).

Cost (measured on the 7-Scenes frames, 640x480, see ``semmap bench app``): logging runs on the
runner's sink thread beside detection and mapping, but on 2 cores every millisecond of CPU it
takes is taken from them, so each frame's logging is kept to a few ms: a recording's own JPEG
and PNG files logged as they are (7-Scenes: 3.3 ms a frame for the whole logger with Rerun's
threads, against 6.6-8.7 ms when it encoded them), otherwise colour JPEG-encoded once (~1 ms)
and depth as a 16-bit PNG (zlib RLE, level 1: ~7 ms on Kinect depth, ~8 ms on the simulator's
noisy depth, which no encoder shrinks much: 380 KB a frame against 590 KB LZ4-compressed raw),
so images are logged every ``image_every`` frames only (``semmap run --image-every``), the
~20 time series sent as columns in batches instead of ~20 ``log`` calls a frame, and the
camera pinhole and annotation context only when they change.
"""
from __future__ import annotations

import atexit
import colorsys
import cv2
import numpy as np
import rerun as rr

from semmap_core.classes import CLASS_NAMES, class_color
from semmap_core.frame import NO_TRACK, Detection, Intrinsics
from semmap_core.results import FrameResult, ObjectView
from semmap_core.semantics import top_classes

CAMERA = "world/camera"
IMAGE = "world/camera/image"
RGB = f"{IMAGE}/rgb"
DEPTH = f"{IMAGE}/depth"
DETECTIONS = f"{IMAGE}/detections"
FUSED = f"{IMAGE}/fused"
TRACKED = f"{IMAGE}/tracked"
SEGMENTS = f"{CAMERA}/segments"
CHOSEN = f"{SEGMENTS}/chosen"
REJECTED = f"{SEGMENTS}/rejected"
SEGMENT_BOXES = f"{SEGMENTS}/boxes"
DEBUG = f"{CAMERA}/debug"  # hidden in the default blueprint (blueprint.py): text for debugging
SEGMENT_TEXT = f"{DEBUG}/segments"
OBJECTS = "world/map/objects"
TRAJECTORIES = "world/map/trajectories"
DEPARTED = "world/map/departed"
CAMERA_PATH = "world/camera_path"
LAYER_OBSTACLES = "world/layers/obstacles"
LAYER_GRID = "world/layers/semantic_grid"
LAYER_GRID_IMAGE = "layers/semantic_grid"
TIMINGS = "timings"
COUNTS = "counts"
WARNINGS = "log/warnings"
EVENTS = "log/events"
# The object inspector's series under ``world/map/objects/<id>``.
INSPECT_SERIES = ("persistence", "points", "size", "class", "event")
# The 3D view's default eye, in the level frame (see ``Upright``): behind and above the first
# camera (at the origin, looking along +x), looking at where it looked.
EYE_POSITION = (-1.2, -1.6, 2.4)
EYE_TARGET = (1.8, 0.0, 0.4)

DYNAMIC_COLOR = (230, 30, 30)
UNCONFIRMED_COLOR = (150, 150, 150)
CAMERA_PATH_COLOR = (40, 120, 255)
CAMERA_PATH_PIECE = 100  # points per camera-path entity: bounded re-logging, linear total size
TRAJECTORY_MAX_POINTS = 300  # newest trajectory points logged per dynamic object per frame
MAX_CLUSTER_POINTS = 30000  # per frame, over all clusters (subsampled beyond)
# Time series batches (frames). ``send_columns`` bypasses Rerun's batcher: each call is one chunk
# per entity, and every chunk costs memory in the .rrd footer until the file closes, so a file
# gets 5 s batches at 30 Hz (about what the 2 s batcher makes of the other entities: measured
# 54 series chunks per 360 frames (18 series) against 216 with batches of 30 frames); a live viewer gets
# them ~1/6 s late, like the batcher's default 200 ms.
SERIES_EVERY_FILE = 150
SERIES_EVERY_LIVE = 5


class ImageStride:
    """Which frames get their colour and depth logged: the first one, then the first whose index
    is ``every`` or more past the last one logged; an index going backwards (a seek, a replay)
    logs at once. By index, not by count, so dropped frames and frame ranges keep the spacing."""

    def __init__(self, every: int = 1):
        if int(every) < 1:
            raise ValueError(f"image_every must be >= 1, not {every!r}")
        self.every = int(every)
        self._last: int | None = None

    def take(self, index: int) -> bool:
        if self._last is not None and 0 <= index - self._last < self.every:
            return False
        self._last = int(index)
        return True


def _palette(n: int) -> np.ndarray:
    """n well-separated RGB colours (golden-angle hues), for "one colour per detection"."""
    out = np.empty((n, 3), dtype=np.uint8)
    for i in range(n):
        r, g, b = colorsys.hsv_to_rgb((0.11 + i * 0.618033988749895) % 1.0, 0.8, 1.0)
        out[i] = (int(r * 255), int(g * 255), int(b * 255))
    return out


_TRACK_PALETTE = _palette(64)


def _entity_part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def annotation_context() -> rr.AnnotationContext:
    """The class registry (COCO + semmap's own classes) with the classes' colours."""
    return rr.AnnotationContext([rr.AnnotationInfo(id=i, label=n, color=class_color(i))
                                 for i, n in enumerate(CLASS_NAMES)])


def _boxes2d(dets: list[Detection], labels: list[str], colors: np.ndarray | None = None,
             show_labels: bool = True) -> rr.Boxes2D:
    boxes = np.array([d.box for d in dets], dtype=np.float32).reshape(-1, 4)
    return rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY, labels=labels,
                      class_ids=np.array([d.class_id for d in dets], dtype=np.uint16),
                      colors=colors, show_labels=show_labels)


def _det_label(d: Detection) -> str:
    return f"{'dynamic ' if d.dynamic else ''}{d.class_name} {d.score:.2f}"


def object_label(o: ObjectView) -> str:
    """``chair #12 p=0.93`` plus the runners-up of its fused class distribution (Nakajima & Saito),
    e.g. ``chair #12 p=0.93 [chair 0.81, bench 0.17]``."""
    label = f"{'dynamic ' if o.dynamic else ''}{o.class_name} #{o.id} p={o.persistence:.2f}"
    top = [(name, p) for name, p in top_classes(o.class_probs, 3) if p >= 0.05]
    if len(top) > 1:
        label += " [" + ", ".join(f"{name} {p:.2f}" for name, p in top) + "]"
    return label


def _top_text(o: ObjectView) -> str:
    if o.class_probs is None:
        return o.class_name
    return ", ".join(f"{name} {p:.2f}" for name, p in top_classes(o.class_probs, 3) if p >= 0.01)


def depth_mm(depth: np.ndarray) -> np.ndarray:
    """float32 metres (0 = invalid) -> uint16 millimetres, rounded; NaN -> 0, beyond 65.535 m -> 65535."""
    mm = depth * np.float32(1000.0)
    np.fmax(mm, 0.0, out=mm)  # fmax maps NaN to 0 (the readers already do, but it is free here)
    np.minimum(mm, 65535.0, out=mm)
    mm += np.float32(0.5)  # non-negative: +0.5 and truncation round to nearest
    return mm.astype(np.uint16)


def _time_kind(time_s: float) -> str:
    """How the ``time`` timeline holds a recording time: an absolute Unix time (RealSense devices
    stamp frames so) as a timestamp, shown as a date; seconds since the start as a duration."""
    return "timestamp" if time_s > 1e8 else "duration"


def known_up(source) -> str | None:
    """The world axis that points up in a recording whose world frame is gravity-aligned from the
    start, else None (the up direction then comes from the floor the segmenter finds):

    - the simulator (``sim://``): ``+z`` (its world is z-up, floor at z = 0);
    - robot logs whose poses are in a ROS ``map`` / ``odom`` / ``world`` frame: ``+z`` (REP 103);
    - TUM RGB-D with its ground truth (motion-capture frame, z up): ``+z``;
    - 7-Scenes, manifests, RealSense, and anything with RGB-D odometry poses (the world is the
      first camera's frame): None."""
    kind = getattr(source, "pose_source", "")
    if kind == "odometry":
        return None  # the world is the first camera
    if kind == "simulator":
        return "+z"
    if type(source).__name__ == "TumSource" and kind == "groundtruth":
        return "+z"
    frame = str(getattr(source, "pose_frame", "") or "").strip("/").rsplit("/", 1)[-1]
    if kind in ("tf", "pose topic") and frame in ("map", "odom", "world"):
        return "+z"
    return None


def _axis(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return v


def _finite_pose(pose) -> bool:
    return pose is not None and np.all(np.isfinite(np.asarray(pose, dtype=float)[:3, :4]))


class Upright:
    """The level frame of the 3D view: ``level_from_world`` (R, t) turning the map frame so
    that its up direction is +z, with the first camera's foot at the origin and its view
    direction along +x (so the blueprint's default eye, ``EYE_POSITION``, looks at the scene).

    Up is the recording's known axis (``known_up``) from the first pose on, or else the
    segmenter's latest floor (``FrameResult.floor``, camera frame, n pointing down; the
    segmenter tracks it in the map frame and replaces a wrong plane when it finds a lower one,
    so an average over the frames would keep a wrong early plane's tilt) turned into the map
    frame; the floor's offset puts it at z = 0.
    A known axis that the floor contradicts by more than ``DISAGREE_DEG`` after ``MIN_FLOORS``
    fits gives way to the floor. ``update`` returns a new (R, t) when it should be logged:
    the first time, then when up turns by ``TURN_DEG`` or the floor moves by ``SHIFT_M``."""

    TURN_DEG = 2.0
    SHIFT_M = 0.05
    DISAGREE_DEG = 20.0
    MIN_FLOORS = 5

    def __init__(self, known: str | None = None):
        self.known = None if known is None else _axis(known)
        self._origin: np.ndarray | None = None  # first camera position, map frame
        self._forward: np.ndarray | None = None  # its optical axis, map frame
        self._floor_up: np.ndarray | None = None  # the latest floor's normal, pointing up, map frame
        self._floors = 0
        self._offset: float | None = None  # its c_w: a point's height above the floor is up . p + c_w
        self.logged: tuple[np.ndarray, float] | None = None  # (up, floor offset) last returned
        self.up: np.ndarray | None = None
        self.offset: float | None = None

    def update(self, result: FrameResult) -> tuple[np.ndarray, np.ndarray] | None:
        pose = result.frame.world_from_camera
        if pose is None:
            pose = np.eye(4)  # no poses at all: the map frame is the camera's (floor still known)
        if not _finite_pose(pose):
            return None
        pose = np.asarray(pose, dtype=float)
        if self._origin is None:
            self._origin, self._forward = pose[:3, 3].copy(), pose[:3, 2].copy()
        floor = result.floor
        if floor is not None:
            n_w = pose[:3, :3] @ np.asarray(floor[0], dtype=float)
            if np.all(np.isfinite(n_w)) and np.linalg.norm(n_w) > 0.5:
                n_w /= np.linalg.norm(n_w)
                self._floor_up = -n_w  # up = minus the downward normal
                self._floors += 1
                # n_w . p = c_w on the floor, c_w = c + n_w . t; height above it = -n_w . p + c_w
                self._offset = float(floor[1]) + float(n_w @ pose[:3, 3])
        up = self.known
        measured = self._floor_up
        if up is not None and measured is not None and self._floors >= self.MIN_FLOORS:
            if np.degrees(np.arccos(np.clip(up @ measured, -1, 1))) > self.DISAGREE_DEG:
                up = None  # the recording's axis is not what its floor says
        if up is None:
            up = measured
        if up is None:
            return None
        offset = self._offset
        if self.logged is not None:
            old_up, old_off = self.logged
            turned = np.degrees(np.arccos(np.clip(old_up @ up, -1, 1)))
            moved = (offset is not None and (old_off is None or abs(offset - old_off) > self.SHIFT_M))
            if turned < self.TURN_DEG and not moved:
                return None
        self.logged = (up.copy(), offset)
        self.up, self.offset = up, offset
        return self.transform(up, offset)

    def transform(self, up: np.ndarray, offset: float | None) -> tuple[np.ndarray, np.ndarray]:
        """(R, t), level = R @ world + t: rows of R are the level frame's x (the first camera's
        view direction along the floor), y, z (= up) in the map frame."""
        z = up / np.linalg.norm(up)
        f = self._forward - (self._forward @ z) * z
        if np.linalg.norm(f) < 1e-3:  # looking straight down: its image-up axis instead
            f = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
        x = f / np.linalg.norm(f)
        R = np.stack([x, np.cross(z, x), z])
        o = R @ self._origin
        # Height above the floor = up . p + offset (offset = c_w of n_w . p = c_w, n_w = -up): the
        # floor at z = 0. Without a floor the world's own height stays.
        t = np.array([-o[0], -o[1], 0.0 if offset is None else offset])
        return R, t


class _SeriesBuffer:
    """Scalars per entity, sent with ``send_columns`` every ``every`` frames.

    Per frame a run has ~20 series (stage timings, counts); one ``rec.log`` each costs ~0.05-0.15
    ms of Python and GIL time on the logging thread, one column per entity per batch a small
    fraction of that. The rows land on the same ``frame`` / ``time`` timelines as ``log`` would
    put them (no ``log_time``: nothing reads it). Entities may come and go between frames."""

    def __init__(self, rec: rr.RecordingStream, every: int):
        self.rec = rec
        self.every = max(1, int(every))
        self._rows: dict[str, tuple[list[int], list[float | None], list[float]]] = {}
        self._frame = 0
        self._time: float | None = None
        self._frames = 0
        self._styled: set[str] = set()

    @staticmethod
    def style(entity: str):
        """Static styling of the inspector's series: events as points, a size's three lines named."""
        if entity.endswith("/event"):
            return rr.SeriesPoints(names="event (1 updated, 0 missed)", marker_sizes=3.0)
        if entity.startswith(OBJECTS + "/") and entity.endswith("/size"):
            return rr.SeriesLines(names=["x", "y", "z"])
        return None

    def at(self, frame: int, time_s: float | None) -> None:
        self._frame, self._time = int(frame), time_s

    def add(self, entity: str, value: float) -> None:
        frames, times, values = self._rows.setdefault(entity, ([], [], []))
        frames.append(self._frame)
        times.append(self._time)
        values.append(float(value))

    def add_vector(self, entity: str, value) -> None:
        """Several scalars in one row (one entity, one line each: a size's x, y, z)."""
        frames, times, values = self._rows.setdefault(entity, ([], [], []))
        frames.append(self._frame)
        times.append(self._time)
        values.append(tuple(float(v) for v in value))

    def frame_done(self) -> None:
        self._frames += 1
        if self._frames >= self.every:
            self.flush()

    def flush(self) -> None:
        rows, self._rows, self._frames = self._rows, {}, 0
        for entity, (frames, times, values) in rows.items():
            # Same timelines as RerunLogger.set_time; rows without a time get the frame index only.
            groups: dict[str | None, list[int]] = {}
            for i, t in enumerate(times):
                groups.setdefault(None if t is None else _time_kind(t), []).append(i)
            for kind, idx in groups.items():
                indexes = [rr.TimeColumn("frame", sequence=[frames[i] for i in idx])]
                if kind is not None:
                    indexes.append(rr.TimeColumn("time", **{kind: [times[i] for i in idx]}))
                self.rec.send_columns(entity, indexes=indexes,
                                      columns=rr.Scalars.columns(scalars=np.array([values[i] for i in idx],
                                                                                  dtype=np.float64)))
            if entity not in self._styled:
                self._styled.add(entity)
                style = self.style(entity)
                if style is not None:
                    self.rec.log(entity, style, static=True)


class RerunLogger:
    """Logs FrameResults to the injected recording stream.

    ``images``: log colour and depth (off for light-weight recordings); ``image_every``: only
    on every N-th frame (``ImageStride``; boxes, segments and the map are logged every frame).
    A frame whose colour / depth array is empty (0x0) and has no file bytes logs none (the
    logger process strips the images of the frames its own stride leaves out).
    ``jpeg_quality`` of the colour image. Depth is uint16 millimetres (lossless at the sensors'
    resolution): ``depth_encoding="png"`` logs it as a PNG ``EncodedDepthImage`` (~7 ms of
    OpenCV a frame, GIL released; 108 KB on Kinect depth, 380 KB on the simulator's noisy
    depth), ``"raw"`` as a ``DepthImage`` (0.5 ms here, Rerun's file writer LZ4-compresses it
    off the Python thread: 177 KB on Kinect depth, 590 KB on the simulator's).

    ``series_every``: timings and counts are buffered and sent with ``send_columns`` every this
    many frames (1: every frame). Call ``flush()`` at the end of the run (before the recording
    stream is closed) so the last buffered frames are written.

    ``world_up``: the recording's up axis when known from the start (``known_up``), else the
    floor gives it (``Upright``). ``inspect``: a map object id whose update/miss events are also
    written as text (``world/map/objects/<id>/log``); every object's inspector series are logged.
    """

    def __init__(self, rec: rr.RecordingStream, *, images: bool = True, jpeg_quality: int = 80,
                 depth: bool = True, depth_encoding: str = "png", series_every: int = SERIES_EVERY_FILE,
                 image_every: int = 1, world_up: str | None = None, inspect: int | None = None):
        if depth_encoding not in ("raw", "png"):
            raise ValueError(f"depth_encoding must be 'raw' or 'png', not {depth_encoding!r}")
        self.rec = rec
        self.images = images
        self._stride = ImageStride(image_every)
        self.depth = depth
        self.depth_encoding = depth_encoding
        self.jpeg_quality = int(jpeg_quality)
        self._series = _SeriesBuffer(rec, series_every)
        self._intrinsics: Intrinsics | None = None
        self._cam_piece: list[np.ndarray] = []
        self._cam_piece_index = 0
        self._last_cam: np.ndarray | None = None
        self._skipped_total = 0
        self._static_done = False
        self._upright = Upright(world_up)
        self._first: tuple[int, float | None] | None = None  # the first frame logged (index, time)
        self.inspect = None if inspect is None else int(inspect)

    # ---- static ----------------------------------------------------------------------------
    def log_static(self) -> None:
        """The class annotation context (COCO + semmap classes): once, as static data."""
        self.rec.log("world", annotation_context(), static=True)
        # The 3D view's frame: z up; ``world`` is turned into it by ``_log_upright``.
        self.rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._static_done = True

    # ---- time ------------------------------------------------------------------------------
    def set_time(self, frame: int, time_s: float | None) -> None:
        self.rec.set_time("frame", sequence=int(frame))
        if time_s is None:
            return  # unknown (a message about a frame never read): the frame index only
        self.rec.set_time("time", **{_time_kind(time_s): float(time_s)})

    def text(self, message: str, *, level: str = "INFO", frame: int | None = None,
             time_s: float | None = None, entity: str | None = None) -> None:
        """A text-log line (warnings, dropped frames, config changes) at the given frame."""
        if frame is not None:
            self.set_time(frame, time_s)
        self.rec.log(entity or (WARNINGS if level in ("WARN", "ERROR") else EVENTS),
                     rr.TextLog(message, level=level))

    def flush(self) -> None:
        """Send the buffered time series (call before closing the stream; harmless twice)."""
        self._series.flush()

    # ---- one frame -------------------------------------------------------------------------
    def log(self, result: FrameResult, *, extra_counts: dict[str, float] | None = None) -> None:
        if not self._static_done:
            self.log_static()
        f = result.frame
        if self._first is None:
            self._first = (int(f.index), f.timestamp)
        self._log_upright(result)
        self.set_time(f.index, f.timestamp)
        self._series.at(f.index, f.timestamp)
        self._log_camera(result)
        if self.images and self._stride.take(f.index):
            self._log_images(result)
        self._log_detections(result)
        self._log_segments(result)
        self._log_map(result)
        self._log_series(result, extra_counts or {})
        self._log_warnings(result)
        if result.layers:
            self._log_layers(result.layers)
        self._series.frame_done()

    def _log_upright(self, result: FrameResult) -> None:
        got = self._upright.update(result)
        if got is None:
            return
        R, t = got
        level = rr.Transform3D(translation=t, mat3x3=R)
        # Every new estimate also at the first frame (latest-at takes the newest row there): the
        # recording opens level with the best floor known, also on the frames before it was seen.
        index, time_s = self._first
        if index != result.frame.index:
            self.set_time(index, time_s)
            self.rec.log("world", level)
        self.set_time(result.frame.index, result.frame.timestamp)
        self.rec.log("world", level)

    def _log_layers(self, layers: dict) -> None:
        """Optional map layers (semmap_core.layers): logged on the frames that carry them;
        latest-at shows the newest in between."""
        obs = layers.get("obstacles")
        if obs is not None and "points" in obs:
            self.rec.log(LAYER_OBSTACLES, rr.Points3D(np.asarray(obs["points"], np.float32),
                                                      colors=obs.get("colors"), radii=0.01))
        grid = layers.get("grid")
        if grid is not None:
            if "cell_centers" in grid:
                self.rec.log(LAYER_GRID, rr.Points3D(np.asarray(grid["cell_centers"], np.float32),
                                                     colors=grid.get("cell_colors"),
                                                     radii=float(grid.get("resolution", 0.1)) / 2))
            if "image" in grid:
                self.rec.log(LAYER_GRID_IMAGE, rr.Image(np.ascontiguousarray(grid["image"])))
        for key, ms in (layers.get("timings_ms") or {}).items():
            self._series.add(f"{TIMINGS}/{_entity_part('layers.' + key)}", ms)

    def _log_camera(self, result: FrameResult) -> None:
        f = result.frame
        if f.world_from_camera is not None:
            pose = np.asarray(f.world_from_camera, dtype=np.float64)
            self.rec.log(CAMERA, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
            self._extend_camera_path(pose[:3, 3])
        if f.intrinsics != self._intrinsics:  # the pinhole only when it changes
            k = f.intrinsics
            self.rec.log(IMAGE, rr.Pinhole(image_from_camera=k.matrix, resolution=[k.width, k.height],
                                           camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.5))
            self._intrinsics = k

    def _extend_camera_path(self, position: np.ndarray) -> None:
        if self._last_cam is not None and np.linalg.norm(position - self._last_cam) < 0.005:
            return  # a camera standing still adds nothing to its path
        self._last_cam = position.copy()
        self._cam_piece.append(position.astype(np.float32))
        self.rec.log(f"{CAMERA_PATH}/{self._cam_piece_index:05d}",
                     rr.LineStrips3D([np.array(self._cam_piece)], colors=[CAMERA_PATH_COLOR], radii=[0.005]))
        if len(self._cam_piece) >= CAMERA_PATH_PIECE:
            # Start the next piece at this point so the drawn path stays continuous. Older pieces
            # are never logged again (latest-at keeps them), so the data grows linearly.
            self._cam_piece = [self._cam_piece[-1]]
            self._cam_piece_index += 1

    def _log_images(self, result: FrameResult) -> None:
        f = result.frame
        jpeg = f.rgb_jpeg  # the recording's own JPEG: exactly the frame's colour, no encoding
        if jpeg is None and f.rgb.size:
            # cvtColor, not rgb[:, :, ::-1] + a contiguous copy: 0.1 ms against 1-2 ms at 640x480.
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            jpeg = buf.tobytes() if ok else None
        if jpeg is not None:
            self.rec.log(RGB, rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
        if not self.depth:
            return
        png, units = f.depth_png, f.depth_png_units  # the recording's own 16-bit PNG, lossless
        if png is None and not f.depth.size:
            return
        if png is None:
            mm = depth_mm(f.depth)
            if self.depth_encoding == "raw":
                self.rec.log(DEPTH, rr.DepthImage(mm, meter=1000.0))
                return
            # zlib's RLE strategy: on Kinect depth 7 ms and 106 KB against 10 ms and 120 KB at level 1.
            ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                                cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
            if not ok:
                return
            png, units = buf.tobytes(), 1000.0
        self.rec.log(DEPTH, rr.EncodedDepthImage(blob=png, media_type="image/png", meter=float(units)))

    def _log_detections(self, result: FrameResult) -> None:
        rec = self.rec
        # Every list is logged every frame, also when empty: latest-at would otherwise keep
        # showing the previous frame's boxes.
        for name, dets in result.detections.items():
            # The raw and fused boxes lie on the tracked ones: their text is there on hover and
            # selection, only the tracked boxes draw theirs (one label per object in the image).
            rec.log(f"{DETECTIONS}/{_entity_part(name)}", _boxes2d(dets, [_det_label(d) for d in dets],
                                                                   show_labels=False))
        rec.log(FUSED, _boxes2d(result.fused, [_det_label(d) for d in result.fused], show_labels=False))
        tracked = result.tracked
        labels, colors = [], np.zeros((len(tracked), 3), dtype=np.uint8)
        for i, d in enumerate(tracked):
            if d.track_id == NO_TRACK:
                labels.append(f"? {d.class_name}")  # seen, not (yet) a confirmed track
                colors[i] = UNCONFIRMED_COLOR
            else:
                labels.append(f"#{d.track_id} {'dynamic ' if d.dynamic else ''}{d.class_name}")
                colors[i] = _TRACK_PALETTE[d.track_id % len(_TRACK_PALETTE)]
        rec.log(TRACKED, _boxes2d(tracked, labels, colors))

    def _log_segments(self, result: FrameResult) -> None:
        segs = result.segments
        pal = _palette(max(1, len(segs)))
        chosen_pts, chosen_col, rej_pts, rej_col = [], [], [], []
        bmin, bmax, blabels, bcol, centers = [], [], [], [], []
        for i, s in enumerate(segs):
            col = pal[i]
            dim = (0.45 * col + 0.55 * 110).astype(np.uint8)  # same hue, washed out
            clusters = s.clusters if s.clusters else [s.points]
            for j, c in enumerate(clusters):
                c = np.asarray(c, dtype=np.float32).reshape(-1, 3)
                if len(c) == 0:
                    continue
                if j == s.chosen or not s.clusters:
                    chosen_pts.append(c)
                    chosen_col.append(np.broadcast_to(col, (len(c), 3)))
                else:
                    rej_pts.append(c)
                    rej_col.append(np.broadcast_to(dim, (len(c), 3)))
            bmin.append(s.box_min)
            bmax.append(s.box_max)
            score = s.scores[s.chosen] if s.scores and 0 <= s.chosen < len(s.scores) else float("nan")
            track = f"#{s.detection.track_id} " if s.detection.track_id != NO_TRACK else ""
            blabels.append(f"{track}{s.detection.class_name} ({len(clusters)} clusters, score {score:.2f})")
            bcol.append(col)
            centers.append(s.center)
        self.rec.log(CHOSEN, self._points(chosen_pts, chosen_col, 0.012))
        self.rec.log(REJECTED, self._points(rej_pts, rej_col, 0.006))
        bmin_a = np.array(bmin, dtype=np.float32).reshape(-1, 3)
        bmax_a = np.array(bmax, dtype=np.float32).reshape(-1, 3)
        colors = np.array(bcol, dtype=np.uint8).reshape(-1, 3)
        self.rec.log(SEGMENT_BOXES, rr.Boxes3D(centers=(bmin_a + bmax_a) / 2, sizes=bmax_a - bmin_a,
                                               colors=colors))
        # The segments' text beside the map's labels made a heap of strings: a debug layer.
        self.rec.log(SEGMENT_TEXT, rr.Points3D(np.array(centers, dtype=np.float32).reshape(-1, 3),
                                               labels=blabels, colors=colors, radii=0.01))

    @staticmethod
    def _points(pts: list[np.ndarray], cols: list[np.ndarray], radius: float) -> rr.Points3D:
        if not pts:
            return rr.Points3D(np.zeros((0, 3), np.float32), colors=np.zeros((0, 3), np.uint8))
        p = np.concatenate(pts)
        c = np.concatenate(cols)
        if len(p) > MAX_CLUSTER_POINTS:  # bounded per frame; an even stride keeps every cluster
            idx = np.linspace(0, len(p) - 1, MAX_CLUSTER_POINTS).astype(np.int64)
            p, c = p[idx], c[idx]
        return rr.Points3D(p, colors=c, radii=radius)

    def _log_map(self, result: FrameResult) -> None:
        objs = result.objects
        centers = np.array([o.position for o in objs], dtype=np.float32).reshape(-1, 3)
        sizes = np.array([o.size for o in objs], dtype=np.float32).reshape(-1, 3)
        colors = np.array([DYNAMIC_COLOR if o.dynamic else class_color(o.class_id) for o in objs],
                          dtype=np.uint8).reshape(-1, 3)
        # The class only in 3D; the rest per instance in components (Rerun's selection panel).
        boxes = rr.Boxes3D(centers=centers, sizes=sizes, colors=colors,
                           labels=[o.class_name for o in objs], show_labels=True,
                           class_ids=np.array([o.class_id for o in objs], dtype=np.uint16))
        if not objs:  # AnyValues refuses empty batches
            self.rec.log(OBJECTS, boxes)
        else:
            self.rec.log(OBJECTS, boxes, rr.AnyValues(
                object_id=np.array([o.id for o in objs], dtype=np.int64),
                persistence=np.array([o.persistence for o in objs], dtype=np.float64),
                updates=np.array([o.updates for o in objs], dtype=np.int64),
                points=np.array([o.n_points for o in objs], dtype=np.int64),
                dynamic=np.array([o.dynamic for o in objs], dtype=bool),
                top_classes=[_top_text(o) for o in objs],
                details=[object_label(o) for o in objs]))
        self._log_inspector(result)
        strips, labels = [], []
        for o in objs:
            if o.dynamic and o.trajectory is not None and len(o.trajectory) >= 2:
                strips.append(np.asarray(o.trajectory, dtype=np.float32)[-TRAJECTORY_MAX_POINTS:, 1:4])
                labels.append(f"#{o.id}")
        self.rec.log(TRAJECTORIES, rr.LineStrips3D(strips, labels=labels, colors=[DYNAMIC_COLOR],
                                                   radii=[0.01], show_labels=False))
        for d in result.deleted:
            o = d.object
            self.rec.log(EVENTS, rr.TextLog(
                f"deleted {object_label(o)} (seen {o.first_seen:.2f}-{o.last_seen:.2f} s, {o.updates} updates)",
                level="INFO"))
            if o.dynamic and o.trajectory is not None and len(o.trajectory) >= 2:
                # The path of someone who left stays visible (dimmed) from here on; logged once.
                self.rec.log(f"{DEPARTED}/{o.id}", rr.LineStrips3D(
                    [np.asarray(o.trajectory, dtype=np.float32)[:, 1:4]], labels=[f"#{o.id} (left)"],
                    colors=[(160, 90, 90)], radii=[0.005], show_labels=False))
            if self.inspect == o.id:
                self.rec.log(f"{OBJECTS}/{o.id}/log", rr.TextLog(f"deleted at frame {d.frame}", level="WARN"))

    def _log_inspector(self, result: FrameResult) -> None:
        """Per object, its series under ``world/map/objects/<id>`` (buffered, sent as columns:
        a few list appends per object and frame here); events only on frames where the map
        expected or associated it. The pinned object (``inspect``) also gets a text line."""
        add = self._series.add
        for o in result.objects:
            base = f"{OBJECTS}/{o.id}"
            add(f"{base}/persistence", o.persistence)
            add(f"{base}/points", o.n_points)
            self._series.add_vector(f"{base}/size", o.size)
            for name, p in top_classes(o.class_probs, 3) if o.class_probs is not None else []:
                add(f"{base}/class/{_entity_part(name)}", p)
            if o.associated or o.expected:
                add(f"{base}/event", 1.0 if o.associated else 0.0)
            if o.id == self.inspect and (o.associated or o.expected):
                what = "updated" if o.associated else "missed"
                self.rec.log(f"{base}/log", rr.TextLog(
                    f"{what}: {object_label(o)}, {o.updates} updates, {o.n_points} points, "
                    f"size {o.size[0]:.2f} x {o.size[1]:.2f} x {o.size[2]:.2f} m",
                    level="INFO" if o.associated else "WARN"))

    def _log_series(self, result: FrameResult, extra: dict[str, float]) -> None:
        for key, ms in result.timings_ms.items():
            self._series.add(f"{TIMINGS}/{_entity_part(key)}", ms)
        dynamic = sum(1 for o in result.objects if o.dynamic)
        self._skipped_total += len(result.skipped)
        counts: dict[str, float] = {
            "objects": len(result.objects), "static": len(result.objects) - dynamic, "dynamic": dynamic,
            "deleted": len(result.deleted), "fused": len(result.fused),
            "tracked": sum(1 for d in result.tracked if d.track_id != NO_TRACK),
            "segments": len(result.segments), "skipped": self._skipped_total,
        }
        for name, dets in result.detections.items():
            counts[f"detections.{name}"] = len(dets)
        counts.update(extra)
        for key, v in counts.items():
            self._series.add(f"{COUNTS}/{_entity_part(key)}", v)

    def _log_warnings(self, result: FrameResult) -> None:
        for s in result.skipped:
            self.rec.log(WARNINGS, rr.TextLog(f"skipped frame {s.frame} ({s.path}): {s.reason}", level="WARN"))


# ---- sinks -----------------------------------------------------------------------------------
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect_url(addr: str) -> str:
    """``9876``, ``host:port`` or a full ``rerun+http://host:port/proxy`` URL."""
    addr = addr.strip()
    if "://" in addr:
        return addr
    if addr.isdigit():
        return f"rerun+http://127.0.0.1:{addr}/proxy"
    return f"rerun+http://{addr}/proxy"


def _check_listening(url: str, given: str) -> None:
    """Fail at once, with a message, when nothing listens where --connect points."""
    import socket
    from urllib.parse import urlsplit

    from semmap_core.errors import SemmapError

    parts = urlsplit(url.replace("rerun+", "", 1))
    host, port = parts.hostname or "127.0.0.1", parts.port or 9876
    try:
        with socket.create_connection((host, port), timeout=3.0):
            pass
    except OSError as exc:
        raise SemmapError(f"--connect {given}: no Rerun viewer listening at {host}:{port} ({exc.strerror or exc}); "
                          f"start one with `rerun` or use --spawn / --serve") from None


def has_display() -> bool:
    import os
    import sys

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


# The web viewer's parent in its session: runs ``python -m rerun ARGS`` and, when semmap is gone
# without stopping it (SIGKILL, SIGHUP: no cleanup ran), stops its whole session itself.
_WEB_WATCHDOG = """
import os, signal, subprocess, sys, time
parent = int(sys.argv[1])
viewer = subprocess.Popen([sys.executable, "-m", "rerun", *sys.argv[2:]], stdin=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
while viewer.poll() is None:
    if os.getppid() != parent:
        os.killpg(0, signal.SIGTERM)
    time.sleep(0.5)
"""

# Web viewers started and not yet stopped: stopped at interpreter exit too, so an exit path that
# never reaches Viewer.close() (an exception before it exists in the caller) leaves no orphan.
_WEB_VIEWERS: set = set()


def _stop_web_viewers_at_exit() -> None:
    import os
    import signal

    for proc in list(_WEB_VIEWERS):
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=5)
        except Exception:
            pass


atexit.register(_stop_web_viewers_at_exit)


class Viewer:
    """The recording stream and its sinks: a file (``save``), a web viewer served on 127.0.0.1
    (``serve``), the native viewer (``spawn``) and/or a running viewer (``connect``).

    ``close()`` flushes and disconnects, which writes the .rrd footer: call it also after an
    interruption so the file stays valid. ``write_footer=False`` keeps memory flat on endless
    runs; such a file still plays in the viewer (``rerun rrd optimize`` adds the footer later). ``url`` is the web viewer's address when serving.
    """

    def __init__(self, *, save: str | None = None, serve: bool = False, spawn: bool = False,
                 connect: str | None = None, web_port: int = 0, grpc_port: int = 0,
                 server_memory_limit: str = "1GiB", recording_id: str | None = None,
                 application_id: str = "semmap", write_footer: bool = True, inspect: int | None = None):
        import os
        import uuid

        from semmap_core.errors import SemmapError

        from .blueprint import default_blueprint

        if spawn and os.environ.get("SEMMAP_NO_VIEWER"):
            raise SemmapError("--spawn: starting a viewer is disabled here (SEMMAP_NO_VIEWER is set)")
        live = bool(serve or spawn or connect)
        # The .rrd footer (a manifest that `rerun rrd verify` and random access need) keeps one
        # entry per chunk in memory until the file is closed: measured 45 MB per 1,000 frames
        # with Rerun's default 200 ms batches. With no live viewer to feed, batches of 2 s
        # (16 MiB at most) make 5x fewer chunks (9.6 MB / 1,000 frames); ``write_footer=False``
        # (live cameras, very long recordings) makes it flat. The byte limit is per entity: raw
        # 640x480 depth (600 KB a frame) reaches it in ~27 frames (9 depth chunks in 240 frames).
        batcher = None if live else rr.ChunkBatcherConfig(flush_tick=2.0, flush_num_bytes=16 << 20)
        self.inspect = inspect
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()),
                                      batcher_config=batcher)
        self.url: str | None = None
        self.grpc_url: str | None = None
        self._web = None
        connect_url = None
        if connect:  # checked before anything is started: nothing to stop when it fails
            connect_url = _connect_url(connect)
            _check_listening(connect_url, connect)
        try:
            self._set_sinks(save, serve, spawn, connect_url, web_port, grpc_port, server_memory_limit,
                            write_footer, default_blueprint)
        except BaseException as exc:
            # Whatever was started (the web viewer in its own session) must not outlive the failure.
            self.rec.disconnect()
            if self._web is not None:
                self._stop_web_viewer()
            if isinstance(exc, RuntimeError):  # Rerun's own errors, e.g. a file it cannot create
                raise SemmapError(f"Rerun sink{f' {save}' if save else ''}: {exc}") from None
            raise

    def _set_sinks(self, save, serve, spawn, connect_url, web_port, grpc_port, server_memory_limit,
                   write_footer, default_blueprint) -> None:
        sinks: list = []
        if save:
            sinks.append(rr.FileSink(str(save), write_footer=write_footer))
        if serve:
            # The SDK's own serve_web_viewer binds 0.0.0.0; the gRPC server is hosted here on the
            # loopback address and the web viewer assets by the rerun CLI with --bind 127.0.0.1.
            gport = grpc_port or _free_port()
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=gport,
                                           server_memory_limit=server_memory_limit))
            self.grpc_url = f"rerun+http://127.0.0.1:{gport}/proxy"
            self._start_web_viewer(web_port or _free_port())
        if spawn:
            port = _free_port()
            self.rec.spawn(port=port, connect=False)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        if connect_url:
            sinks.append(rr.GrpcSink(connect_url))
        self.enabled = bool(sinks)
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=default_blueprint(self.inspect))

    def _start_web_viewer(self, port: int) -> None:
        import subprocess
        import sys
        import urllib.parse

        import os

        self._web = subprocess.Popen(
            [sys.executable, "-c", _WEB_WATCHDOG, str(os.getpid()), "--serve-web", "--bind", "127.0.0.1",
             "--web-viewer-port", str(port), self.grpc_url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
            start_new_session=True)  # Ctrl-C reaches semmap only; semmap stops the viewer itself
        _WEB_VIEWERS.add(self._web)
        self.url = f"http://127.0.0.1:{port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    def close(self) -> None:
        """Flush everything and finalise the sinks (the .rrd footer); stop the web viewer."""
        from semmap_core.errors import SemmapError

        try:
            self.rec.flush(timeout_sec=60.0)
        except RuntimeError as exc:  # e.g. a viewer that went away
            raise SemmapError(f"Rerun sink: {exc}") from None
        finally:
            self.rec.disconnect()
            if self._web is not None:
                self._stop_web_viewer()

    def _stop_web_viewer(self) -> None:
        import os
        import signal

        # ``python -m rerun`` runs the viewer binary as its child: stop the whole process group
        # (its own session, see _start_web_viewer), or the binary outlives semmap.
        try:
            os.killpg(self._web.pid, signal.SIGTERM)
            self._web.wait(timeout=5)
        except Exception:
            try:
                os.killpg(self._web.pid, signal.SIGKILL)
            except Exception:
                pass
        _WEB_VIEWERS.discard(self._web)
        self._web = None
