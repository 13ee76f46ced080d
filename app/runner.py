"""Moves frames source -> detectors -> pipeline -> sinks, in four threads with bounded queues.

    reader ──frames──▶ detector stage ──+detections──▶ pipeline ──results──▶ sinks (Rerun logger, ...)

- The reader decodes (or renders, or receives) the next frames while the detector stage runs
  the detectors (each in its own thread, ``DetectorSet``) on frame i+1 and the pipeline thread
  fuses, tracks, segments and maps frame i; the sink thread encodes and logs the previous result
  meanwhile. Every queue is bounded, so memory stays flat however long the recording is, and a
  slow sink slows the pipeline down instead of piling up results.
- Live cameras and ``realtime`` playback do not queue frames: the reader keeps only the newest
  frame in a one-slot mailbox and counts the ones the pipeline was too slow to take (dropped).
- The pipeline thread reads ONE config snapshot per frame from a thread-safe store
  (``semmap_app.param_store.ParamStore``) and hands a changed config to ``Pipeline.set_config``
  between frames, never during one. Changes are logged with the frame they took effect on.
- An optional playback controller (``semmap_app.playback.PlaybackControl``: pause, step, loop a
  range, replay from frame N) is asked before every frame. Replay restores the nearest
  ``Pipeline.snapshot()`` at or before N (kept every ``snapshot_every`` frames) and re-reads
  frames from there, from a cache of recent frames or by reopening the recording.
- The reader and detector threads are in ``semmap_app.stages``; the frame range, snapshots and
  frame cache for replays in ``semmap_app.playback``.
- Ctrl-C (SIGINT, also SIGTERM) asks the threads to stop after the current frame; the results already made
  are still logged, so the caller can write the map and close a valid .rrd. A second Ctrl-C
  interrupts hard.
"""
from __future__ import annotations

import logging
import queue
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from semmap_core.errors import SemmapError
from semmap_core.frame import Frame, SkipRecord
from semmap_core.results import FrameResult

from .playback import FrameFeed, FrameRange, Snapshots
from .stages import END as _END
from .stages import DetectStage, Reader

log = logging.getLogger("semmap.runner")

MAX_CONSECUTIVE_FAILURES = 10  # a stage failing this many frames in a row stops the run


class PipelineLike(Protocol):
    def process(self, frame: Frame) -> FrameResult: ...
    def set_config(self, cfg: Any) -> None: ...
    def snapshot(self) -> object: ...
    def restore(self, snap: object) -> None: ...


@dataclass
class RunStats:
    """What the progress bar and the summary show. Written by the runner's threads only."""

    frames: int = 0  # results produced
    skipped: list[SkipRecord] = field(default_factory=list)  # bad frames (reader) and failed frames
    dropped: int = 0  # frames not processed because the pipeline was behind (live / realtime)
    deleted: int = 0  # objects the map deleted during the run
    objects: int = 0
    dynamic: int = 0
    last_frame: int = -1
    started: float = field(default_factory=time.perf_counter)
    finished: float | None = None
    interrupted: bool = False
    timings: dict[str, deque] = field(default_factory=dict)
    # CPU seconds each of the runner's threads used (written by the thread as it ends: "reader",
    # "detect", "pipeline", "sinks"). Unlike wall times these do not grow when other processes
    # load the machine, so they show what a stage costs; the detectors' own worker threads
    # (DetectorSet) and Rerun's encoder threads are not included.
    thread_cpu: dict[str, float] = field(default_factory=dict)
    _recent: deque = field(default_factory=lambda: deque(maxlen=30))  # wall times of recent results

    @property
    def elapsed(self) -> float:
        return (self.finished or time.perf_counter()) - self.started

    @property
    def fps(self) -> float:
        """Frames per second over the whole run."""
        return self.frames / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def recent_fps(self) -> float:
        r = self._recent
        return (len(r) - 1) / (r[-1] - r[0]) if len(r) >= 2 and r[-1] > r[0] else 0.0

    def add(self, result: FrameResult) -> None:
        self.frames += 1
        self.last_frame = result.frame.index
        self.objects = len(result.objects)
        self.dynamic = sum(1 for o in result.objects if o.dynamic)
        self.deleted += len(result.deleted)
        for k, v in result.timings_ms.items():
            self.timings.setdefault(k, deque(maxlen=20000)).append(float(v))
        self._recent.append(time.perf_counter())

    def _add_cpu(self, thread: str, seconds: float) -> None:
        self.thread_cpu[thread] = self.thread_cpu.get(thread, 0.0) + seconds  # a replay adds a reader

    def cpu_ms_per_frame(self) -> dict[str, float]:
        return {k: v * 1e3 / self.frames for k, v in self.thread_cpu.items()} if self.frames else {}

    def stage_ms(self) -> dict[str, dict[str, float]]:
        return {k: {"mean": float(np.mean(v)), "median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
                for k, v in self.timings.items() if v}


class Runner:
    """Runs a pipeline over a recording and hands each result to the sinks.

    ``source``: an opened ``Source``; ``reopen``: a callable returning a fresh one (for a replay
    that goes back further than the frame cache). ``sinks``: callables taking a FrameResult, run on
    the sink thread in order (the Rerun logger's ``log``, an evaluator's ``add``, ...).
    ``text_sink(message, level, frame, time)``: where warnings (dropped frames, failures, config
    changes) go, also on the sink thread. ``store``: a ParamStore-like object with
    ``snapshot() -> (version, config)`` and ``take_changes()``; ``playback``: a
    PlaybackControl-like object with ``next_action(next_frame, timeout)``; ``hold_at_end``: with
    a playback controller, wait at the end of the recording for a replay instead of finishing.
    """

    def __init__(self, source: Any, pipeline: PipelineLike, *, reopen: Callable[[], Any] | None = None,
                 frames: FrameRange | None = None, sinks: list[Callable[[FrameResult], None]] | None = None,
                 text_sink: Callable[[str, str, int, float | None], None] | None = None,
                 store: Any = None, playback: Any = None, realtime: bool = False, speed: float = 1.0,
                 snapshot_every: int = 10, max_snapshots: int = 100, cache_frames: int = 60,
                 hold_at_end: bool = False, queue_depth: int = 4, overlap_detection: bool | None = None):
        self.pipeline = pipeline
        self.range = frames or FrameRange()
        # Recent frames are cached for replays without re-reading (only with a playback controller).
        self._feed = FrameFeed(source, reopen, self.range, cache_frames if playback is not None else 0)
        self.sinks = list(sinks or [])
        self.text_sink = text_sink
        self.store = store
        self.playback = playback
        self.realtime = realtime
        self.speed = speed
        self.hold_at_end = hold_at_end
        self.queue_depth = queue_depth
        self.stats = RunStats()
        self.last_result: FrameResult | None = None
        self._stop = threading.Event()
        self._results: queue.Queue = queue.Queue(maxsize=queue_depth)
        self._error: BaseException | None = None
        self._snapshots = Snapshots(snapshot_every, max_snapshots) if playback is not None else None
        self._config_version = store.snapshot()[0] if store is not None else None
        self._reader: Reader | DetectStage | None = None
        # With overlap, the runner runs the pipeline's detectors in their own stage thread and
        # hands the detections to ``Pipeline.process(frame, detections)``; it then also applies
        # config changes to the detectors (from the same per-frame snapshot as the pipeline).
        # Overlap is off by default under a playback controller (live tuning): detection running
        # one frame ahead would see a change one frame late, and the user asked for "the next frame".
        self._overlap = overlap_detection if overlap_detection is not None else playback is None
        self._detset: Any = None
        self._det_snap = store.snapshot() if store is not None else None

    # ---- control ---------------------------------------------------------------------------
    def stop(self) -> None:
        """Finish after the current frame (thread-safe; what the first Ctrl-C does)."""
        self.stats.interrupted = True
        self._stop.set()
        if self.playback is not None and hasattr(self.playback, "stop"):
            self.playback.stop()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # ---- frames ----------------------------------------------------------------------------
    @property
    def source(self) -> Any:
        """The recording being read (a fresh one after a replay that reopened it)."""
        return self._feed.source

    def _start_reader(self, start: int) -> None:
        if self._reader is not None:
            self._reader.stop()
        live = bool(getattr(self.source, "is_live", False))
        self._feed.trailing_skips = []
        reader = Reader(self._feed.frames_from(start), latest=self.realtime or live,
                         pace=self.realtime and not live, speed=self.speed, depth=self.queue_depth,
                         stats=self.stats)
        # Live: hold at most one detected frame, so the pipeline never maps a stale backlog.
        self._reader = (DetectStage(reader, self._detect, depth=1 if reader.latest else 2, stats=self.stats)
                        if self._detset is not None else reader)

    def _detect(self, frame: Frame) -> tuple[dict, dict[str, float], tuple[int, Any] | None]:
        """Detector stage: (detections per detector, ms per detector and "detect", config snapshot)."""
        snap = self.store.snapshot() if self.store is not None else None
        if snap is not None and self._det_snap is not None and snap[0] != self._det_snap[0]:
            self._detset.reconfigure(self._det_snap[1], snap[1])
        self._det_snap = snap
        t0 = time.perf_counter()
        dets, per = self._detset.detect(frame)
        ms = {"detect": (time.perf_counter() - t0) * 1e3}
        ms.update({f"detect.{k}": v for k, v in per.items()})
        return dets, ms, snap

    # ---- the pipeline thread ---------------------------------------------------------------
    def _emit_text(self, message: str, level: str, frame: int, t: float | None) -> None:
        self._put_result(("text", message, level, frame, t))

    def _put_result(self, item: Any) -> None:
        while True:
            try:
                self._results.put(item, timeout=0.1)
                return
            except queue.Full:
                if self._error is not None:
                    return

    def _apply_config(self, frame: Frame, snap: tuple[int, Any] | None = None) -> None:
        if self.store is None:
            return
        version, cfg = snap if snap is not None else self.store.snapshot()
        if version == self._config_version:
            return
        self.pipeline.set_config(cfg)  # between frames: this frame is the first to use it
        self._config_version = version
        changes = self.store.take_changes() if hasattr(self.store, "take_changes") else []
        for c in changes:
            self._emit_text(f"config {c.path}: {c.old!r} -> {c.new!r} (from frame {frame.index})",
                            "INFO", frame.index, frame.timestamp)
        if not changes:
            self._emit_text(f"config changed (from frame {frame.index})", "INFO", frame.index, frame.timestamp)

    def _seek(self, n: int) -> int:
        """Replay from frame n: restore the nearest snapshot at or before n. Returns the frame
        index the replay really starts at (the snapshot's)."""
        n = max(n, self.range.start)
        snap = self._snapshots.at_or_before(n) if self._snapshots else None
        start = snap[0] if snap else self.range.start
        if snap:
            self.pipeline.restore(snap[1])
            self._snapshots.drop_after(start)
            if self.store is not None:  # restore brought the snapshot's config back: re-run with today's
                self.pipeline.set_config(self.store.snapshot()[1])
        self._emit_text(f"replay from frame {start} (asked {n})", "INFO", start, None)
        self._start_reader(start)
        return start

    def _pipeline_loop(self) -> None:
        failures = 0
        next_index = self.range.start
        dropped_seen = 0
        first = True
        self._start_reader(self.range.start)
        at_end = False
        while not self._stop.is_set():
            if self.playback is not None:
                action, n = self.playback.next_action(next_index, timeout=0.1)
                if action == "stop":
                    break
                if action == "idle":
                    continue
                if action == "seek":
                    next_index = self._seek(n)
                    at_end = False
                    dropped_seen = 0  # the new reader counts from 0
                    continue
            if at_end:  # holding at the end of the recording for a replay
                time.sleep(0.05)
                continue
            item = self._reader.get(timeout=0.1)
            if item is None:
                continue
            if item is _END:
                if self._reader.error is not None:
                    raise self._reader.error
                for s in self._feed.trailing_skips:
                    self.stats.skipped.append(s)
                    self._emit_text(f"skipped frame {s.frame} ({s.path}): {s.reason}", "WARN",
                                    s.frame, None)
                if self.playback is not None and self.hold_at_end:
                    at_end = True
                    continue
                break
            frame, skips = item[0], item[1]
            detected = item[2] if len(item) > 2 else None
            if self._reader.dropped > dropped_seen:
                n_new = self._reader.dropped - dropped_seen
                dropped_seen = self._reader.dropped
                self.stats.dropped += n_new
                self._emit_text(f"dropped {n_new} frame(s) before frame {frame.index}: the pipeline is "
                                f"behind real time ({self.stats.dropped} so far)", "WARN",
                                frame.index, frame.timestamp)
            self._apply_config(frame, detected[2] if detected else None)
            if self._snapshots is not None:  # the first frame always: a replay can go back to it
                self._snapshots.maybe_take(frame.index, self.pipeline, force=first)
                first = False
            try:
                if detected is None:
                    result = self.pipeline.process(frame)
                else:
                    result = self.pipeline.process(frame, detections=detected[0])
                    # The detector stage's own times replace the pipeline's "detect: 0"; a
                    # frame's total is its time in the stages (not the time it waited between).
                    rest = {k: v for k, v in result.timings_ms.items() if k not in detected[1]}
                    rest["total"] = rest.get("total", 0.0) + detected[1]["detect"]
                    result.timings_ms = {**detected[1], **rest}
                failures = 0
            except SemmapError:
                raise
            except Exception as exc:  # a stage failing on one frame: counted, logged, run goes on
                failures += 1
                log.warning("frame %d failed: %s\n%s", frame.index, exc, traceback.format_exc())
                rec = SkipRecord(frame.index, str(getattr(self.source, "uri", "")), f"pipeline failed: {exc!r}")
                self.stats.skipped.append(rec)
                self._emit_text(f"skipped frame {frame.index}: pipeline failed: {exc!r}", "ERROR",
                                frame.index, frame.timestamp)
                if failures >= MAX_CONSECUTIVE_FAILURES:
                    raise
                next_index = frame.index + 1
                continue
            known = {(s.frame, s.reason) for s in result.skipped}
            result.skipped = [s for s in skips if (s.frame, s.reason) not in known] + list(result.skipped)
            self.stats.skipped.extend(result.skipped)
            self._put_result(("result", result))
            next_index = frame.index + 1

    def _pipeline_main(self) -> None:
        try:
            self._pipeline_loop()
        except BaseException as exc:
            self._error = exc
        finally:
            if self._reader is not None:
                self._reader.stop()
            self.stats._add_cpu("pipeline", time.thread_time())
            self._put_result(_END)

    # ---- the sink thread -------------------------------------------------------------------
    def _sink_main(self) -> None:
        try:
            self._sink_loop()
        finally:
            self.stats._add_cpu("sinks", time.thread_time())

    def _sink_loop(self) -> None:
        while True:
            item = self._results.get()
            if item is _END:
                return
            if self._error is not None:
                continue  # stopping after a failure: drain the queue
            try:
                if item[0] == "text":
                    _, message, level, frame, t = item
                    if self.text_sink is not None:
                        self.text_sink(message, level, frame, t)
                    continue
                result = item[1]
                self.stats.add(result)
                self._update_status(result)
                for sink in self.sinks:
                    sink(result)
                self.last_result = result
            except BaseException as exc:  # a failing sink stops the run (it would fail every frame)
                if self._error is None:
                    self._error = exc
                self._stop.set()

    def _update_status(self, result: FrameResult) -> None:
        st = getattr(self.playback, "status", None)
        if st is None:
            return
        st.frame = result.frame.index
        st.fps = self.stats.recent_fps
        st.stage_ms = dict(result.timings_ms)
        st.objects = len(result.objects)

    # ---- run -------------------------------------------------------------------------------
    def run(self, progress: Callable[["Runner"], None] | None = None, *, handle_sigint: bool = True) -> RunStats:
        """Run to the end (or until stopped). ``progress(runner)`` is called about 10 times a
        second on the calling thread. Raises what a stage or sink raised, after the threads stop."""
        self.stats = RunStats()
        pipe_t = threading.Thread(target=self._pipeline_main, name="semmap-pipeline", daemon=True)
        sink_t = threading.Thread(target=self._sink_main, name="semmap-sinks", daemon=True)
        old_handlers = {}
        if handle_sigint and threading.current_thread() is threading.main_thread():
            def on_signal(signum, frame):  # first Ctrl-C (or SIGTERM): stop cleanly; second: hard
                signal.signal(signal.SIGINT, signal.default_int_handler)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                self.stop()
            old_handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        if self._overlap and getattr(self.pipeline, "detectors", None) is not None:
            self._detset, self.pipeline.detectors = self.pipeline.detectors, None
        try:
            sink_t.start()
            pipe_t.start()
            while pipe_t.is_alive() or sink_t.is_alive():
                pipe_t.join(timeout=0.1)
                if progress is not None:
                    progress(self)
                if not pipe_t.is_alive():
                    sink_t.join(timeout=0.1)
        except KeyboardInterrupt:  # the second Ctrl-C
            self.stop()
            raise
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
            self.stats.finished = time.perf_counter()
            if self._detset is not None:  # the pipeline owns (and closes) its detectors again
                self.pipeline.detectors, self._detset = self._detset, None
            if self.source is not None:
                self.source.close()
        if progress is not None:
            progress(self)
        if self._error is not None:
            raise self._error
        return self.stats
