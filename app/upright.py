"""The level frame of the 3D view: which way is up in a recording (``known_up``) and the
transform that turns its map frame z-up, floor at z = 0 (``Upright``)."""
from __future__ import annotations

import numpy as np

from semmap_core.results import FrameResult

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
