"""Time series in Rerun: ``SeriesBuffer`` (scalars buffered per entity and sent as columns) and
each map object's inspector series (``log_inspector``: ``world/map/objects/<id>/...``), with the
objects' labels."""
from __future__ import annotations

import numpy as np
import rerun as rr

from semmap_core.results import FrameResult, ObjectView
from semmap_core.semantics import top_classes

from .entities import OBJECTS


def entity_part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def object_label(o: ObjectView) -> str:
    """``chair #12 p=0.93`` plus the runners-up of its fused class distribution (Nakajima & Saito),
    e.g. ``chair #12 p=0.93 [chair 0.81, bench 0.17]``."""
    label = f"{'dynamic ' if o.dynamic else ''}{o.class_name} #{o.id} p={o.persistence:.2f}"
    top = [(name, p) for name, p in top_classes(o.class_probs, 3) if p >= 0.05]
    if len(top) > 1:
        label += " [" + ", ".join(f"{name} {p:.2f}" for name, p in top) + "]"
    return label


def top_text(o: ObjectView) -> str:
    if o.class_probs is None:
        return o.class_name
    return ", ".join(f"{name} {p:.2f}" for name, p in top_classes(o.class_probs, 3) if p >= 0.01)


def time_kind(time_s: float) -> str:
    """How the ``time`` timeline holds a recording time: an absolute Unix time (RealSense devices
    stamp frames so) as a timestamp, shown as a date; seconds since the start as a duration."""
    return "timestamp" if time_s > 1e8 else "duration"


class SeriesBuffer:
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
                groups.setdefault(None if t is None else time_kind(t), []).append(i)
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


def log_inspector(rec: rr.RecordingStream, series: SeriesBuffer, result: FrameResult,
              inspect: int | None) -> None:
    """Per object, its series under ``world/map/objects/<id>`` (buffered, sent as columns:
    a few list appends per object and frame here); events only on frames where the map
    expected or associated it. The pinned object (``inspect``) also gets a text line."""
    add = series.add
    for o in result.objects:
        base = f"{OBJECTS}/{o.id}"
        add(f"{base}/persistence", o.persistence)
        add(f"{base}/points", o.n_points)
        series.add_vector(f"{base}/size", o.size)
        for name, p in top_classes(o.class_probs, 3) if o.class_probs is not None else []:
            add(f"{base}/class/{entity_part(name)}", p)
        if o.associated or o.expected:
            add(f"{base}/event", 1.0 if o.associated else 0.0)
        if o.id == inspect and (o.associated or o.expected):
            what = "updated" if o.associated else "missed"
            rec.log(f"{base}/log", rr.TextLog(
                f"{what}: {object_label(o)}, {o.updates} updates, {o.n_points} points, "
                f"size {o.size[0]:.2f} x {o.size[1]:.2f} x {o.size[2]:.2f} m",
                level="INFO" if o.associated else "WARN"))
