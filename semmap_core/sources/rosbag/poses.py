"""Poses in a robot log: the /tf(+static) chain to the camera, or an Odometry / PoseStamped topic, at a stamp."""
from __future__ import annotations

import numpy as np

from ...errors import RecordingError
from .._io import slerp_pose
from .messages import ODOMETRY, POSE_STAMPED, TF, _pose_matrix, _stamp, _transform_matrix

POSE_TOLERANCE_S = 0.05  # nearest pose sample used when the stamp lies just outside the samples
MAX_POSE_GAP_S = 0.5  # poses are interpolated only between samples at most this far apart


class _Track:
    """Time-stamped 4x4 samples of one transform (a /tf edge or a pose topic)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.T: list[np.ndarray] = []
        self.static = False

    def add(self, t: float, T: np.ndarray) -> None:
        self.t.append(t)
        self.T.append(T)

    def finish(self) -> None:
        order = np.argsort(self.t, kind="stable")
        self.t = [self.t[i] for i in order]
        self.T = [self.T[i] for i in order]
        self._ta = np.array(self.t)

    def at(self, t: float) -> np.ndarray | None:
        if self.static:
            return self.T[-1]
        ts = self._ta
        k = int(np.searchsorted(ts, t))
        for j in (k - 1, k):  # a sample at t (up to stamp rounding) is used as it is
            if 0 <= j < len(ts) and abs(ts[j] - t) < 1e-6:
                return self.T[j]
        if 0 < k < len(ts) and ts[k] - ts[k - 1] <= MAX_POSE_GAP_S:
            return slerp_pose(t, ts[k - 1], self.T[k - 1], ts[k], self.T[k])
        near = [j for j in (k - 1, k) if 0 <= j < len(ts) and abs(ts[j] - t) <= POSE_TOLERANCE_S]
        return self.T[min(near, key=lambda j: abs(ts[j] - t))] if near else None



class PoseReader:
    """``RosbagSource``'s poses: ``_read_poses`` sets ``has_poses``, ``pose_source``, ``pose_frame``; ``pose_at(t)``."""

    def _read_poses(self, pose_frame: str | None, pose_topic: str | None) -> None:
        r = self._reader
        cam = self.color.frame_id
        if pose_frame and pose_frame in self.topics and pose_topic is None:
            pose_topic, pose_frame = pose_frame, None  # --pose-frame given a pose topic's name
        tf_topics = [t for t in self.topics.values() if t.msgtype == TF]
        edges: dict[tuple[str, str], _Track] = {}
        parent: dict[str, str] = {}
        for t in tf_topics:
            static = "static" in t.name
            for conn, _, raw in self._messages(t.connections):
                try:
                    msg = r.deserialize(raw, conn.msgtype)
                except Exception:  # noqa: BLE001
                    continue
                for ts in msg.transforms:
                    a, b = ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/")
                    tr = edges.setdefault((a, b), _Track())
                    tr.static = tr.static or static
                    tr.add(_stamp(ts), _transform_matrix(ts.transform))
                    parent.setdefault(b, a)
        for tr in edges.values():
            tr.finish()
        self._edges, self._parent = edges, parent
        self._pose_track: _Track | None = None
        self._chain: list[tuple[str, str]] = []
        self._tail: list[tuple[str, str]] = []  # static chain from the pose topic's frame to the camera
        cam = cam.lstrip("/")
        self.camera_frame = cam

        def chain_up(frame: str, stop: str | None = None) -> list[str]:
            out = [frame]
            while out[-1] in parent and out[-1] != stop and len(out) < 64:
                out.append(parent[out[-1]])
            return out

        pose_topics = [t for t in self.topics.values() if t.msgtype in (ODOMETRY, POSE_STAMPED) and t.count]
        up = chain_up(cam)
        # A chain of static transforms only (base_link -> camera) is the mount, not the motion: an
        # Odometry / PoseStamped topic then gives the motion, unless a fixed frame was asked for.
        moving = any(not edges[(up[k + 1], up[k])].static for k in range(len(up) - 1))
        use_tf = pose_topic is None and cam in parent and (moving or pose_frame or not pose_topics)
        if use_tf:
            up = chain_up(cam)
            if pose_frame:
                if pose_frame not in up:
                    raise RecordingError(self.file, f"--pose-frame {pose_frame}: /tf has no chain from it to the "
                                                    f"camera frame {cam}; frames above the camera: {', '.join(up[1:])}")
                fixed, why = pose_frame, "given"
            else:
                named = [f for f in ("map", "odom", "world") if f in up]
                fixed = named[0] if named else up[-1]
                why = f"{fixed!r} is above the camera in /tf" if named else "the root of the camera's /tf tree"
            path = up[: up.index(fixed) + 1]
            self._chain = [(path[k + 1], path[k]) for k in range(len(path) - 1)][::-1]
            self.pose_frame = fixed
            self.picked["poses"] = f"/tf chain {' -> '.join(path[::-1])} ({why})"
        elif pose_topic is not None or pose_topics:
            if pose_topic is None and len(pose_topics) > 1:
                raise RecordingError(self.file, "several pose topics and no /tf chain to the camera frame "
                                                f"{cam}; choose one with --pose-frame TOPIC: "
                                     + ", ".join(f"{t.name} ({t.msgtype})" for t in pose_topics))
            t = self._need(pose_topic, "--pose-frame") if pose_topic else pose_topics[0]
            if t.msgtype not in (ODOMETRY, POSE_STAMPED):
                raise RecordingError(self.file, f"pose topic {t.name} is a {t.msgtype}, not Odometry or PoseStamped")
            track, child = _Track(), ""
            self.pose_frame = None  # the messages' header frame; stays None when none of them reads
            for conn, _, raw in self._messages(t.connections):
                try:
                    msg = r.deserialize(raw, conn.msgtype)
                except Exception:  # noqa: BLE001
                    continue
                pose = msg.pose.pose if t.msgtype == ODOMETRY else msg.pose
                child = (msg.child_frame_id if t.msgtype == ODOMETRY else "") or child
                self.pose_frame = msg.header.frame_id
                track.add(_stamp(msg), _pose_matrix(pose))
            track.finish()
            child = child.lstrip("/")
            if child and child != cam:  # the pose is of the robot's base: reach the camera through /tf
                up = chain_up(cam)
                if child not in up:
                    raise RecordingError(self.file, f"{t.name} gives the pose of {child!r}, but /tf has no chain "
                                                    f"from it to the camera frame {cam!r}")
                path = up[: up.index(child) + 1]
                self._tail = [(path[k + 1], path[k]) for k in range(len(path) - 1)][::-1]
            self._pose_track = track
            self.picked["poses"] = f"{t.name} ({t.msgtype.rsplit('/', 1)[-1]}" + (
                f", then /tf {child} -> {cam})" if self._tail else ")")
        self.has_poses = bool(self._chain) or self._pose_track is not None
        self.pose_source = "tf" if self._chain else ("pose topic" if self.has_poses else "none")
        if not self.has_poses:
            self.pose_frame = None
            self.picked["poses"] = (f"none: no /tf chain to the camera frame {cam!r} and no Odometry/PoseStamped "
                                    "topic (semmap runs RGB-D odometry)")

    def _compose(self, links: list[tuple[str, str]], t: float) -> np.ndarray | None:
        T = np.eye(4)
        for a, b in links:
            E = self._edges[(a, b)].at(t)
            if E is None:
                return None
            T = T @ E
        return T

    def pose_at(self, t: float) -> np.ndarray | None:
        if self._pose_track is not None:
            base = self._pose_track.at(t)
            tail = self._compose(self._tail, t)
            return None if base is None or tail is None else base @ tail
        return self._compose(self._chain, t)
