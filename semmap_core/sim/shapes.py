"""Objects as a few boxes with realistic sizes (metres), in their own frame: origin on the floor
under the object, local +y = the side facing into the room. Each factory returns
``(class name, boxes (K, 6) cx cy cz sx sy sz, part index per box)``.

With ``parts=True`` chairs, couches and benches get their back raised 0.15 m above the seat with
nothing joining them: a gap wider than the segmentation's default cluster tolerance (0.1 m),
so the segmentation splits them (the failure issue 8's merge must repair).
"""
from __future__ import annotations

import numpy as np

GAP = 0.15  # seat-to-back gap of objects made of parts, > cluster tolerance 0.1 m


def _b(cx, cy, z0, sx, sy, sz):
    """A box by its footprint centre, bottom height and size."""
    return [cx, cy, z0 + sz / 2, sx, sy, sz]


def chair(parts: bool = False):
    s, h = 0.45, 0.45
    boxes = [_b(0, 0, h, s, s, 0.05)]
    boxes += [_b(x, y, 0, 0.04, 0.04, h) for x in (-0.2, 0.2) for y in (-0.2, 0.2)]
    z0 = h + 0.05 + (GAP if parts else 0.0)
    boxes.append(_b(0, -0.2, z0, s, 0.05, 0.42))
    return "chair", boxes, [0] * 5 + [1]


def bench(parts: bool = False):
    boxes = [_b(0, 0, 0.42, 1.4, 0.4, 0.05), _b(-0.62, 0, 0, 0.06, 0.4, 0.42), _b(0.62, 0, 0, 0.06, 0.4, 0.42)]
    boxes.append(_b(0, -0.18, 0.47 + (GAP if parts else 0.0), 1.4, 0.05, 0.35))
    return "bench", boxes, [0, 0, 0, 1]


def couch(parts: bool = False):
    boxes = [_b(0, 0, 0, 1.9, 0.85, 0.42)]
    part = [0]
    if not parts:
        boxes += [_b(-0.88, 0, 0.42, 0.14, 0.85, 0.2), _b(0.88, 0, 0.42, 0.14, 0.85, 0.2)]
        part += [0, 0]
    boxes.append(_b(0, -0.32, 0.42 + (GAP if parts else 0.0), 1.9, 0.2, 0.45))
    return "couch", boxes, part + [1]


def table(w: float = 1.6, d: float = 0.9, h: float = 0.75):
    boxes = [_b(0, 0, h - 0.04, w, d, 0.04)]
    boxes += [_b(x, y, 0, 0.06, 0.06, h - 0.04) for x in (-w / 2 + 0.06, w / 2 - 0.06)
              for y in (-d / 2 + 0.06, d / 2 - 0.06)]
    return "dining table", boxes, [0] * 5


def tv(z0: float):
    return "tv", [_b(0, 0, z0, 1.0, 0.08, 0.6)], [0]


def monitor(z0: float):
    """A desk screen (class tv): panel on a foot."""
    return "tv", [_b(0, 0, z0, 0.2, 0.18, 0.02), _b(0, 0, z0 + 0.02, 0.04, 0.04, 0.1),
                  _b(0, 0, z0 + 0.12, 0.55, 0.03, 0.34)], [0, 0, 0]


def laptop(z0: float):
    return "laptop", [_b(0, 0.02, z0, 0.34, 0.24, 0.02), _b(0, -0.1, z0 + 0.02, 0.34, 0.02, 0.22)], [0, 0]


def bottle(z0: float):
    return "bottle", [_b(0, 0, z0, 0.08, 0.08, 0.24), _b(0, 0, z0 + 0.24, 0.03, 0.03, 0.07)], [0, 0]


def cup(z0: float):
    return "cup", [_b(0, 0, z0, 0.09, 0.09, 0.11)], [0]


def book(z0: float, standing: bool = False):
    size = (0.05, 0.17, 0.24) if standing else (0.17, 0.24, 0.05)
    return "book", [_b(0, 0, z0, *size)], [0]


def potted_plant(z0: float = 0.0, scale: float = 1.0):
    p, f = 0.3 * scale, 0.55 * scale
    return "potted plant", [_b(0, 0, z0, p, p, p), _b(0, 0, z0 + p, f, f, f)], [0, 0]


def refrigerator():
    return "refrigerator", [_b(0, 0, 0, 0.7, 0.7, 1.8)], [0]


def microwave(z0: float):
    return "microwave", [_b(0, 0, z0, 0.5, 0.36, 0.3)], [0]


def clock(z0: float):
    return "clock", [_b(0, -0.02, z0, 0.32, 0.05, 0.32)], [0]


def person(height: float = 1.75):
    k = height / 1.75
    boxes = [_b(-0.1, 0, 0, 0.14, 0.18, 0.85 * k), _b(0.1, 0, 0, 0.14, 0.18, 0.85 * k),
             _b(0, 0, 0.85 * k, 0.42, 0.26, 0.6 * k), _b(0, 0, 1.5 * k, 0.2, 0.22, 0.25 * k),
             _b(-0.26, 0, 0.88 * k, 0.09, 0.1, 0.55 * k), _b(0.26, 0, 0.88 * k, 0.09, 0.1, 0.55 * k)]
    return "person", boxes, [0] * 6


# ---- warehouse ---------------------------------------------------------------------------------
def rack(length: float = 2.7, depth: float = 1.1, height: float = 3.0, levels: int = 3):
    x, y = length / 2 - 0.04, depth / 2 - 0.04
    boxes = [_b(sx * x, sy * y, 0, 0.08, 0.08, height) for sx in (-1, 1) for sy in (-1, 1)]
    for k in range(levels):
        z = 0.15 + k * (height - 0.3) / max(levels - 1, 1)
        boxes += [_b(0, -y, z, length, 0.06, 0.1), _b(0, y, z, length, 0.06, 0.1), _b(0, 0, z + 0.1, length, depth, 0.03)]
    return "rack", boxes, [0] * len(boxes)


def pallet():
    boxes = [_b(0, 0, 0.12, 1.2, 0.8, 0.024)] + [_b(0, y, 0, 1.2, 0.1, 0.12) for y in (-0.35, 0, 0.35)]
    return "pallet", boxes, [0] * 4


def cardboard_box(sx: float, sy: float, sz: float, z0: float = 0.0):
    return "cardboard box", [_b(0, 0, z0, sx, sy, sz)], [0]


def gate(width: float = 3.0, height: float = 3.2):
    boxes = [_b(-width / 2, 0, 0, 0.25, 0.3, height), _b(width / 2, 0, 0, 0.25, 0.3, height),
             _b(0, 0, height, width + 0.25, 0.3, 0.3), _b(0, 0.1, 0, width - 0.3, 0.06, 0.05)]
    return "gate", boxes, [0] * 4


def forklift():
    boxes = [_b(0, 0, 0.15, 1.1, 2.0, 1.05),  # body (long axis y), wheels below as a skirt
             _b(0, 0.3, 0, 1.0, 1.6, 0.15),
             _b(-0.5, -0.55, 1.2, 0.06, 0.06, 1.0), _b(0.5, -0.55, 1.2, 0.06, 0.06, 1.0),
             _b(0, -0.2, 2.2, 1.1, 0.9, 0.05),  # overhead guard
             _b(0, 1.05, 0, 0.9, 0.12, 2.3),  # mast at the front (+y)
             _b(-0.3, 1.55, 0.05, 0.12, 1.0, 0.05), _b(0.3, 1.55, 0.05, 0.12, 1.0, 0.05)]  # forks
    return "forklift", boxes, [0] * len(boxes)


def rotate_boxes(boxes: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Rotate boxes about z by multiples of 90 degrees (they stay axis-aligned)."""
    b = np.asarray(boxes, dtype=float).reshape(-1, 6).copy()
    for _ in range(quarter_turns % 4):  # (x, y) -> (-y, x), sizes swap
        b[:, [0, 1]] = np.stack([-b[:, 1], b[:, 0]], axis=1)
        b[:, [3, 4]] = b[:, [4, 3]]
    return b
