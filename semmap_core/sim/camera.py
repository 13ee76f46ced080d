"""Camera trajectories: OpenCV optical camera (x right, y down, z forward) in a z-up world."""
from __future__ import annotations

import numpy as np

from .scene import chaikin


def look_pose(position: np.ndarray, yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """world_from_camera for a camera at ``position`` looking along heading ``yaw`` (rad, from
    world +x towards +y), tilted up by ``pitch`` and rolled by ``roll`` about the optical axis."""
    f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    r = np.array([f[1], -f[0], 0.0]) / np.hypot(f[0], f[1])  # f x up (np.cross is slow for 3-vectors)
    d = np.array([f[1] * r[2] - f[2] * r[1], f[2] * r[0] - f[0] * r[2], f[0] * r[1] - f[1] * r[0]])  # f x r
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        r, d = c * r + s * d, -s * r + c * d
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r, d, f, position
    return T


class LoopCamera:
    """Hand-held style: an elliptic loop looking towards the room centre with yaw sweeps,
    bobbing height and a little shake, so objects leave and re-enter the view."""

    def __init__(self, a: float, b: float, height: float, period: float, rng: np.random.Generator,
                 sweep: float = 0.9, sweep_period: float = 7.0, pitch: float = -0.25):
        self.a, self.b, self.h, self.period = a, b, height, period
        self.sweep, self.sweep_period, self.pitch = sweep, sweep_period, pitch
        self.phase = rng.uniform(0, 2 * np.pi)
        self.shake = rng.uniform(0, 2 * np.pi, 6)

    def __call__(self, t: float) -> np.ndarray:
        phi = self.phase + 2 * np.pi * t / self.period
        p = np.array([self.a * np.cos(phi), self.b * np.sin(phi),
                      self.h + 0.08 * np.sin(2 * np.pi * t / 3.1 + self.shake[0])])
        toward = np.arctan2(-p[1], -p[0])
        yaw = toward + self.sweep * np.sin(2 * np.pi * t / self.sweep_period + self.shake[1])
        pitch = self.pitch + 0.06 * np.sin(2 * np.pi * t / 4.3 + self.shake[2])
        roll = 0.03 * np.sin(2 * np.pi * t / 2.7 + self.shake[3])
        return look_pose(p, yaw, pitch, roll)


class PathCamera:
    """AGV or UAV style: drives a smoothed polyline at constant speed (looping back along it),
    heading along the path plus a yaw sweep."""

    def __init__(self, waypoints: np.ndarray, height: float, speed: float, pitch: float,
                 sweep: float, sweep_period: float, rng: np.random.Generator, shake: float = 0.0):
        pts = chaikin(np.asarray(waypoints, dtype=float), 5)
        self.pts = np.vstack([pts, pts[::-1][1:]])  # there and back: continuous, no jump
        seg = np.linalg.norm(np.diff(self.pts, axis=0), axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.h, self.speed, self.pitch = height, speed, pitch
        self.sweep, self.sweep_period, self.shake = sweep, sweep_period, shake
        self.phase = rng.uniform(0, 2 * np.pi, 3)

    def _xy(self, s: float) -> np.ndarray:
        s = s % self.cum[-1]
        return np.array([np.interp(s, self.cum, self.pts[:, 0]), np.interp(s, self.cum, self.pts[:, 1])])

    def __call__(self, t: float) -> np.ndarray:
        s = t * self.speed
        xy = self._xy(s)
        ahead = self._xy(s + 0.5) - self._xy(max(s - 0.5, 0.0))
        heading = float(np.arctan2(ahead[1], ahead[0]))
        yaw = heading + self.sweep * np.sin(2 * np.pi * t / self.sweep_period + self.phase[0])
        z = self.h + self.shake * np.sin(2 * np.pi * t / 2.3 + self.phase[1])
        pitch = self.pitch + self.shake * 0.5 * np.sin(2 * np.pi * t / 3.7 + self.phase[2])
        return look_pose(np.array([xy[0], xy[1], z]), yaw, pitch)
