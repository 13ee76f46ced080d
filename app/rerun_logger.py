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

import colorsys
import cv2
import numpy as np
import rerun as rr

from semmap_core.classes import CLASS_NAMES, class_color
from semmap_core.frame import NO_TRACK, Detection, Intrinsics
from semmap_core.results import FrameResult

from .entities import (CAMERA, CAMERA_PATH, CHOSEN, COUNTS, DEBUG, DEPARTED, DEPTH, DETECTIONS,  # noqa: F401
                       EVENTS, EYE_POSITION, EYE_TARGET, FUSED, IMAGE, INSPECT_SERIES, LAYER_GRID, LAYER_GRID_IMAGE,
                       LAYER_OBSTACLES, OBJECTS, REJECTED, RGB, SEGMENT_BOXES, SEGMENT_TEXT, SEGMENTS, TIMINGS,
                       TRACKED, TRAJECTORIES, WARNINGS)  # the paths, also as rerun_logger.OBJECTS, ...
from .object_series import SeriesBuffer, entity_part, log_inspector, object_label, time_kind, top_text
from .upright import Upright, known_up  # noqa: F401  (re-exported)
from .viewer import Viewer, has_display  # noqa: F401  (re-exported)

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


def depth_mm(depth: np.ndarray) -> np.ndarray:
    """float32 metres (0 = invalid) -> uint16 millimetres, rounded; NaN -> 0, beyond 65.535 m -> 65535."""
    mm = depth * np.float32(1000.0)
    np.fmax(mm, 0.0, out=mm)  # fmax maps NaN to 0 (the readers already do, but it is free here)
    np.minimum(mm, 65535.0, out=mm)
    mm += np.float32(0.5)  # non-negative: +0.5 and truncation round to nearest
    return mm.astype(np.uint16)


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
        self._series = SeriesBuffer(rec, series_every)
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
        self.rec.set_time("time", **{time_kind(time_s): float(time_s)})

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
            self._series.add(f"{TIMINGS}/{entity_part('layers.' + key)}", ms)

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
            rec.log(f"{DETECTIONS}/{entity_part(name)}", _boxes2d(dets, [_det_label(d) for d in dets],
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
                top_classes=[top_text(o) for o in objs],
                details=[object_label(o) for o in objs]))
        log_inspector(self.rec, self._series, result, self.inspect)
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

    def _log_series(self, result: FrameResult, extra: dict[str, float]) -> None:
        for key, ms in result.timings_ms.items():
            self._series.add(f"{TIMINGS}/{entity_part(key)}", ms)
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
            self._series.add(f"{COUNTS}/{entity_part(key)}", v)

    def _log_warnings(self, result: FrameResult) -> None:
        for s in result.skipped:
            self.rec.log(WARNINGS, rr.TextLog(f"skipped frame {s.frame} ({s.path}): {s.reason}", level="WARN"))
