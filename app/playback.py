"""Playback state shared by the tuning panel (writer, viser threads) and the runner (reader).

The runner calls ``next_action(frame_index)`` before each frame; it blocks while paused and
returns what to do: play the next frame, or seek back to a frame (replay, or the end of a loop
range). The panel only sets flags here; it never touches the pipeline.

Also the runner's replay support: ``FrameRange`` (the frames asked for), ``Snapshots`` (pipeline
states to go back to) and ``FrameFeed`` (the recording read from a frame on, with a cache of
recent frames).
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from semmap_core.errors import SemmapError
from semmap_core.frame import Frame, SkipRecord


@dataclass
class Status:
    frame: int = -1
    fps: float = 0.0
    stage_ms: dict[str, float] = field(default_factory=dict)
    objects: int = 0
    message: str = ""


class PlaybackControl:
    def __init__(self, realtime: bool = False):
        self._cond = threading.Condition()
        self._paused = False
        self._steps = 0
        self._seek: int | None = None
        self._stopped = False
        self.realtime = realtime
        self.loop: tuple[int, int] | None = None
        self.status = Status()

    # ---- panel side -------------------------------------------------------------------------
    def pause(self) -> None:
        with self._cond:
            self._paused = True

    def play(self) -> None:
        with self._cond:
            self._paused = False
            self._cond.notify_all()

    def step(self) -> None:
        """Run exactly one more frame, then stay paused."""
        with self._cond:
            self._paused = True
            self._steps += 1
            self._cond.notify_all()

    def replay_from(self, frame: int) -> None:
        """Reset the map to its state at ``frame`` and run again from there."""
        with self._cond:
            self._seek = int(frame)
            self._cond.notify_all()

    def set_loop(self, start: int | None, end: int | None) -> None:
        with self._cond:
            self.loop = None if start is None or end is None or end <= start else (int(start), int(end))

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()

    @property
    def paused(self) -> bool:
        return self._paused

    # ---- runner side ------------------------------------------------------------------------
    def next_action(self, next_frame: int, timeout: float | None = None) -> tuple[str, int]:
        """Block while paused; return ("play", next_frame), ("seek", n) or ("stop", -1)."""
        with self._cond:
            if self.loop and next_frame >= self.loop[1] and self._seek is None:
                self._seek = self.loop[0]
            while True:
                if self._stopped:
                    return "stop", -1
                if self._seek is not None:
                    n, self._seek = self._seek, None
                    return "seek", n
                if not self._paused:
                    return "play", next_frame
                if self._steps > 0:
                    self._steps -= 1
                    return "play", next_frame
                if not self._cond.wait(timeout):
                    return "idle", next_frame


@dataclass
class FrameRange:
    """Frame indices ``start <= index < end`` (``end`` None: to the end of the recording)."""

    start: int = 0
    end: int | None = None

    @classmethod
    def parse(cls, text: str | None) -> "FrameRange":
        """``"100:200"``, ``"100:"``, ``":50"`` or ``"7"`` (just frame 7)."""
        if not text:
            return cls()
        try:
            if ":" not in text:
                i = int(text)
                return cls(i, i + 1)
            a, b = text.split(":", 1)
            r = cls(int(a) if a.strip() else 0, int(b) if b.strip() else None)
        except ValueError:
            raise SemmapError(f"--frames {text!r}: expected START:END (frame indices, END exclusive)") from None
        if r.start < 0 or (r.end is not None and r.end <= r.start):
            raise SemmapError(f"--frames {text!r}: need 0 <= START < END")
        return r

    def __contains__(self, index: int) -> bool:
        return index >= self.start and (self.end is None or index < self.end)


class Snapshots:
    """Pipeline snapshots by frame index (state *before* that frame), bounded in number: when
    full, every other one of the older half is dropped, so far-back replays stay possible at a
    coarser spacing while recent ones keep the fine spacing."""

    def __init__(self, every: int, keep: int):
        self.every = max(1, every)
        self.keep = max(2, keep)
        self._snaps: OrderedDict[int, object] = OrderedDict()

    def maybe_take(self, index: int, pipeline: Any, force: bool = False) -> None:
        if (force or index % self.every == 0) and index not in self._snaps:
            self._snaps[index] = pipeline.snapshot()
            self._snaps = OrderedDict(sorted(self._snaps.items()))
            if len(self._snaps) > self.keep:
                keys = list(self._snaps)
                for k in keys[1:len(keys) // 2:2]:
                    del self._snaps[k]

    def at_or_before(self, index: int) -> tuple[int, object] | None:
        best = [k for k in self._snaps if k <= index]
        return (best[-1], self._snaps[best[-1]]) if best else None

    def drop_after(self, index: int) -> None:
        """After a replay from ``index`` with new parameters, later snapshots are stale."""
        for k in [k for k in self._snaps if k > index]:
            del self._snaps[k]


class FrameFeed:
    """The recording read for the runner from a frame on, inside ``range``, each frame with the
    skips since the previous one. With ``cache_size`` > 0 the recent frames are kept, so that a
    replay takes them from memory as far as the cache reaches; beyond it the recording is read
    again from its beginning (``reopen()`` gives a fresh source)."""

    def __init__(self, source: Any, reopen: Callable[[], Any] | None, range: FrameRange, cache_size: int = 0):
        self.source = source
        self._reopen = reopen
        self.range = range
        self._used = False
        self._end: int | None = None  # last frame index of the range, once read through
        self.trailing_skips: list[SkipRecord] = []  # bad frames at the very end, found when the reading ends
        self._cache: OrderedDict[int, Frame] = OrderedDict()
        self._cache_size = cache_size

    def frames_from(self, start: int) -> Iterator[tuple[Frame, list[SkipRecord]]]:
        """Frames with index >= start inside the range, each with the skips since the last."""
        if start in self._cache:  # replay from memory as far as the cache reaches, then read on
            last = start
            for i in sorted(k for k in self._cache if k >= start):
                yield self._cache[i], []
                last = i
            if self._end is None or last < self._end:
                yield from self._read(last + 1)
        else:
            yield from self._read(start)

    def _read(self, start: int) -> Iterator[tuple[Frame, list[SkipRecord]]]:
        if self._used:  # a replay: read the recording again from its beginning
            if self._reopen is None:
                raise SemmapError(f"{getattr(self.source, 'uri', 'recording')}: cannot be reopened for a replay")
            self.source.close()
            self.source = self._reopen()
        self._used = True
        src = self.source
        seen = len(src.skipped)
        begin = max(start, self.range.start)
        last = start - 1
        for frame in src:
            new = src.skipped[seen:]
            seen = len(src.skipped)
            if frame.index < begin:
                continue
            if self.range.end is not None and frame.index >= self.range.end:
                break
            if self._cache_size:
                self._cache[frame.index] = frame
                while len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
            last = frame.index
            yield frame, [s for s in new if s.frame >= begin]
        self._end = max(last, self._end if self._end is not None else -1)
        # Bad frames at the very end of the recording are reported with the end marker.
        self.trailing_skips = [s for s in src.skipped[seen:] if s.frame >= begin
                               and (self.range.end is None or s.frame < self.range.end)]
