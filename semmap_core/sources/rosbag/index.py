"""The index pass over a robot log: header stamps, colour/depth pairs, lost frames and the intrinsics."""
from __future__ import annotations

import logging

import numpy as np

from ...errors import RecordingError
from ...frame import Intrinsics
from ..tum import associate
from .messages import _field, _stamp

log = logging.getLogger("semmap.sources.rosbag")


class IndexPass:
    """``RosbagSource``'s index pass: sets ``_entries`` (one per frame), ``intrinsics``, ``t0``, ``frame_rate``."""

    def _read_index(self, frames: int | None) -> None:
        r = self._reader
        # per topic: (header stamp, log time) in log order; a message that does not decode has no stamp
        seen: dict[str, list[tuple[float, int]]] = {self.color.name: [], self.depth.name: []}
        gaps: list[int] = []  # colour messages read before each unreadable part of the log
        info = None
        for conn, t_log, raw in self._messages(self._frame_connections(), gaps=gaps, gap_key=lambda: len(seen[self.color.name])):
            if conn.topic == self.info_topic.name:
                if info is None:
                    try:
                        info = r.deserialize(raw, conn.msgtype)
                    except Exception:  # noqa: BLE001
                        pass
                if conn.topic not in seen:
                    continue
            try:
                seen[conn.topic].append((_stamp(r.deserialize(raw, conn.msgtype)), t_log))
            except Exception:  # noqa: BLE001 - an undecodable message has no stamp: it is left out
                seen[conn.topic].append((np.nan, t_log))
        if info is None:
            raise RecordingError(self.file, f"{self.info_topic.name} holds no readable CameraInfo message")
        self._build_frames(seen[self.color.name], seen[self.depth.name], gaps, frames)
        K = np.asarray(_field(info, "K"), dtype=float).reshape(-1)
        D = np.asarray(_field(info, "D"), dtype=float).reshape(-1)
        if K.size != 9 or K[0] <= 0 or K[4] <= 0 or not np.all(np.isfinite(K)):
            raise RecordingError(self.file, f"{self.info_topic.name}: CameraInfo K is not a camera matrix: {K.tolist()}")
        if np.any(np.abs(D) > 1e-9):
            self.warnings.append(f"{self.info_topic.name}: lens distortion {D.tolist()} is ignored")
            log.warning("%s: %s", self.file, self.warnings[-1])
        self.intrinsics = Intrinsics(int(info.width), int(info.height), float(K[0]), float(K[4]), float(K[2]), float(K[5]))
        self.info_frame_id = info.header.frame_id
        w, h = self.intrinsics.width, self.intrinsics.height
        for t in (self.color, self.depth):
            if t.size is not None and t.size != (w, h):
                what = "depth" if t is self.depth else "colour"
                raise RecordingError(self.file, f"{what} topic {t.name} is {t.size[0]}x{t.size[1]} but "
                                                f"{self.info_topic.name} says {w}x{h}"
                                     + (": depth must be registered to colour (record an aligned_depth_to_color "
                                        "topic)" if t is self.depth else ""))
        if self.depth.frame_id and self.color.frame_id and self.depth.frame_id != self.color.frame_id:
            self.warnings.append(f"depth frame {self.depth.frame_id!r} differs from colour frame "
                                 f"{self.color.frame_id!r}: taken as registered to colour (same size)")
            log.warning("%s: %s", self.file, self.warnings[-1])

    def _frame_connections(self) -> list:
        """Colour, depth and CameraInfo: the index and the frames read the same set, so that a broken
        part of the log is stepped over the same way both times."""
        out = []
        for t in (self.color, self.depth, self.info_topic):
            out += [c for c in t.connections if c not in out]
        return out

    def _build_frames(self, colors: list, depths: list, gaps: list[int], frames: int | None) -> None:
        """Frames in colour order: (colour log time, depth log time, colour stamp), and a lost
        frame (None, None, nan) for each colour message an unreadable part of the log held."""
        c_t = np.array([s for s, _ in colors], dtype=float)
        d_t = np.array([s for s, _ in depths], dtype=float)
        ok_c = np.flatnonzero(np.isfinite(c_t))
        ok_d = np.flatnonzero(np.isfinite(d_t))
        order_c = ok_c[np.argsort(c_t[ok_c], kind="stable")]
        order_d = ok_d[np.argsort(d_t[ok_d], kind="stable")]
        pairs = dict((int(order_c[i]), int(order_d[j])) for i, j in associate(c_t[order_c], d_t[order_d],
                                                                              self.sync_tolerance))
        good = np.sort(c_t[ok_c])
        period = float(np.median(np.diff(good))) if len(good) > 1 else 1.0 / 30.0
        missing = max(0, self.color.count - len(colors))  # colour messages the index promised but never came
        lost_at: dict[int, int] = {}
        for g in gaps:  # each gap's share from the stamps on either side of it
            if 0 < g < len(colors) and np.isfinite(c_t[g]) and np.isfinite(c_t[g - 1]):
                m = min(missing, max(0, int(round((c_t[g] - c_t[g - 1]) / period)) - 1))
                lost_at[g] = lost_at.get(g, 0) + m
                missing -= m
        if missing and gaps:  # the rest went where no stamp tells: the last gap
            lost_at[gaps[-1]] = lost_at.get(gaps[-1], 0) + missing
        entries = []
        for i in sorted(set(range(len(colors))) | set(lost_at)):
            entries += [(None, None, np.nan)] * lost_at.get(i, 0)
            if i < len(colors) and i in pairs:
                entries.append((colors[i][1], depths[pairs[i]][1], float(c_t[i])))
        self.unpaired_color = len(colors) - len(pairs)
        self.lost_color = sum(lost_at.values())
        if frames is not None:
            entries = entries[:frames]
        self._entries = entries
        ts = np.array([e[2] for e in entries if np.isfinite(e[2])])
        if not len(ts):
            raise RecordingError(self.file, f"no colour message of {self.color.name} has a depth message of "
                                            f"{self.depth.name} within {self.sync_tolerance * 1e3:.0f} ms")
        self.t0 = float(ts[0])
        step = float(np.median(np.diff(ts))) if len(ts) > 1 else 0.0
        self.frame_rate = 1.0 / step if step > 0 else 30.0
