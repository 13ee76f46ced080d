"""Playback state shared by the tuning panel (writer, viser threads) and the runner (reader).

The runner calls ``next_action(frame_index)`` before each frame; it blocks while paused and
returns what to do: play the next frame, or seek back to a frame (replay, or the end of a loop
range). The panel only sets flags here; it never touches the pipeline.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field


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
