"""The runner's reader and detector threads, each feeding a bounded queue (a live one: a one-slot mailbox).

``stats`` is the runner's ``RunStats``: each thread adds its CPU seconds to it as it ends.
"""
from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from semmap_core.frame import Frame, SkipRecord

END = object()  # end of the recording, in the frame queue


class Stage:
    """A thread feeding a bounded queue; ``_put`` gives up when the stage is stopped."""

    _q: queue.Queue
    _stop: threading.Event

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def get(self, timeout: float) -> Any:
        """The next item, END, or None on timeout."""
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None


class Reader(Stage):
    """The reader thread: frames (with the skip records since the previous one) into a bounded
    queue, or into a one-slot mailbox that keeps the newest frame (``latest=True``)."""

    def __init__(self, frames: Iterator[tuple[Frame, list[SkipRecord]]], *, latest: bool, pace: bool,
                 speed: float = 1.0, depth: int = 4, stats: Any = None):
        self._frames = frames
        self._stats = stats
        self.latest = latest
        self.pace = pace
        self.speed = speed
        self._q: queue.Queue = queue.Queue(maxsize=1 if latest else depth)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.dropped = 0  # total
        self._carry: list[SkipRecord] = []  # skips of dropped frames, passed on with the next one
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="semmap-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self._read()
        finally:
            if self._stats is not None:
                self._stats._add_cpu("reader", time.thread_time())

    def _read(self) -> None:
        t_wall0 = t_rec0 = None
        try:
            for frame, skips in self._frames:
                if self._stop.is_set():
                    return
                if self.pace:  # play at the recording's speed
                    if t_wall0 is None:
                        t_wall0, t_rec0 = time.perf_counter(), frame.timestamp
                    delay = (frame.timestamp - t_rec0) / self.speed - (time.perf_counter() - t_wall0)
                    if delay > 0 and self._stop.wait(delay):
                        return
                if self.latest:
                    with self._lock:
                        try:  # the pipeline has not taken the previous frame: drop it, keep this one
                            old, old_skips = self._q.get_nowait()
                            self.dropped += 1
                            skips = old_skips + skips
                        except queue.Empty:
                            pass
                        self._q.put_nowait((frame, skips))
                elif not self._put((frame, skips)):
                    return
        except BaseException as exc:  # reported by the pipeline thread, which re-raises it
            self.error = exc
        self._put(END)

    def stop(self) -> None:
        self._stop.set()
        # The thread checks the flag between frames; a frame being decoded finishes first.
        self._thread.join(timeout=10.0)


class DetectStage(Stage):
    """The detector thread between the reader and the pipeline: detects on frame i+1 while the
    pipeline thread segments and maps frame i. Same interface as ``Reader``; items gain a
    third element, ``work(frame)``'s result."""

    def __init__(self, upstream: Reader, work: Callable[[Frame], Any], depth: int = 2,
                 stats: Any = None):
        self.upstream = upstream
        self._stats = stats
        self._work = work
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="semmap-detect", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        return self.upstream.dropped

    @property
    def error(self) -> BaseException | None:
        return self._error or self.upstream.error

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                item = self.upstream.get(timeout=0.1)
                if item is None:
                    continue
                if item is END:
                    break
                frame, skips = item
                if not self._put((frame, skips, self._work(frame))):
                    return
        except BaseException as exc:
            self._error = exc
        finally:
            if self._stats is not None:
                self._stats._add_cpu("detect", time.thread_time())
        self._put(END)

    def stop(self) -> None:
        self._stop.set()
        self.upstream.stop()
        self._thread.join(timeout=10.0)
