"""Procedural scenes: ``office`` (default), ``warehouse`` and ``stress``. Deterministic per seed.

Every scene takes ``layout``: the office's default ``"varied"`` draws its object set per seed,
``"fixed"`` is the original office; warehouse and stress have one layout (their seeds vary
positions and sizes only) and accept ``"fixed"`` alone."""
from __future__ import annotations

import numpy as np

from ..classes import class_color, class_id
from . import shapes as S
from .camera import LoopCamera, PathCamera
from .scene import Scene, SimObject, SmoothPath, chaikin

FLOOR, WALL, CEILING, FURNITURE = (0.55, 0.52, 0.48), (0.82, 0.8, 0.74), (0.9, 0.9, 0.9), (0.45, 0.32, 0.22)


def _rot(x: float, y: float, turns: int) -> tuple[float, float]:
    for _ in range(turns % 4):
        x, y = -y, x
    return x, y


class _Builder:
    def __init__(self, rng: np.random.Generator, parts: bool):
        self.rng, self.parts = rng, parts
        self.objects: list[SimObject] = []
        self.bg: list[list[float]] = []
        self.bg_albedo: list[tuple] = []
        self.bg_kind: list[int] = []

    def add(self, shape, x: float, y: float, z0: float = 0.0, turns: int = 0, **kw) -> SimObject:
        name, boxes, part = shape
        cid = class_id(name)
        albedo = np.clip(np.array(class_color(cid)) / 255.0 * 0.8 * self.rng.uniform(0.85, 1.1), 0, 1)
        part = np.asarray(part)
        obj = SimObject(len(self.objects) + 1, cid, S.rotate_boxes(boxes, turns), albedo,
                        np.array([x, y, z0], dtype=float), box_part=part,
                        has_parts=self.parts and len(set(part.tolist())) > 1, **kw)
        self.objects.append(obj)
        return obj

    def add_bg(self, box, albedo=FURNITURE, kind: int = 0) -> None:
        self.bg.append(list(box))
        self.bg_albedo.append(albedo)
        self.bg_kind.append(kind)

    def room(self, w: float, d: float, h: float) -> None:
        t = 0.1
        self.add_bg([0, 0, -t / 2, w + 2 * t, d + 2 * t, t], FLOOR, 1)
        self.add_bg([0, 0, h + t / 2, w + 2 * t, d + 2 * t, t], CEILING)
        for sx in (-1, 1):
            self.add_bg([sx * (w + t) / 2, 0, h / 2, t, d + 2 * t, h], WALL)
        for sy in (-1, 1):
            self.add_bg([0, sy * (d + t) / 2, h / 2, w + 2 * t, t, h], WALL)

    def scene(self, name: str, camera, duration: float, max_range: float, seed: int) -> Scene:
        return Scene(name, self.objects, np.array(self.bg, dtype=float), np.array(self.bg_albedo, dtype=float),
                     np.array(self.bg_kind, dtype=int), camera, duration, max_range, seed)


def _person_trips(rng, doors: list[np.ndarray], ring, duration: float, speed_range=(1.0, 1.3)) -> list[SmoothPath]:
    """Two trips (if time allows): in at a door, along the ring, out at another door."""
    trips = []
    t = rng.uniform(0.5, max(0.6, 0.3 * duration))
    for _ in range(2):
        if t > duration - 2.0:
            break
        d_in, d_out = rng.choice(len(doors), 2, replace=len(doors) < 2)
        pts = ring(doors[d_in], doors[d_out], rng)
        trip = SmoothPath(chaikin(pts, 4), t, rng.uniform(*speed_range))
        trips.append(trip)
        t = trip.t_end + rng.uniform(2.0, 6.0)
    return trips


def _one_layout(scene: str, layout: str) -> None:
    if layout != "fixed":
        raise ValueError(f"scene {scene!r} has one layout ('fixed'), not {layout!r}")


# ---- office ------------------------------------------------------------------------------------
def _office_groups(b: _Builder, monitors: bool = False):
    """Wall groups in local coordinates (x along the wall, y into the room): place(lx, ly, z0, shape, turns).
    ``monitors``: desks carry a screen (the varied layout; the fixed one has none)."""
    parts = b.parts

    def lounge(place):
        place(0, 0.5, 0, S.couch(parts))
        place(1.25, 0.3, 0, S.potted_plant())

    def media(place):
        place(0, 0.25, 0, None, bg=[1.3, 0.45, 0.5])
        place(0, 0.25, 0.5, S.tv(0))
        place(-0.45, 0.3, 0.5, S.book(0))

    def kitchen(place):
        place(-0.9, 0.4, 0, S.refrigerator())
        place(0.4, 0.32, 0, None, bg=[1.3, 0.62, 0.9])
        place(0.2, 0.35, 0.9, S.microwave(0))
        place(0.75, 0.35, 0.9, S.bottle(0))

    def desk(place):
        place(0, 0.35, 0, S.table(1.2, 0.65, 0.74))
        place(0, 0.95, 0, S.chair(parts), 2)
        place(-0.25, 0.35, 0.74, S.laptop(0))
        place(0.35, 0.3, 0.74, S.cup(0))
        place(0.4, 0.5, 0.74, S.book(0))
        if monitors:
            place(0.05, 0.12, 0.74, S.monitor(0))

    def shelf(place):
        place(0, 0.18, 0, None, bg=[0.9, 0.32, 1.8])
        for k, x in enumerate((-0.3, -0.15, 0.2)):
            place(x, 0.2, 0.9 if k < 2 else 1.35, S.book(0, standing=True))
        place(0.85, 0.3, 0, S.potted_plant())

    def rest(place):
        place(0, 0.3, 0, S.bench(parts))
        place(0, 0.03, 1.8, S.clock(0))

    def plant(place):
        place(0, 0.3, 0, S.potted_plant(scale=1.2))

    def storage(place):
        place(0, 0.4, 0, S.refrigerator())
        place(0.75, 0.3, 0, S.potted_plant(scale=0.8))

    return [lounge, media, kitchen, desk, shelf, rest, plant, storage]


def office(seed: int = 0, duration: float = 30.0, parts: bool = False, persons: int | None = None,
           layout: str = "varied") -> Scene:
    """An office. ``layout="varied"`` (default): room size, wall furniture, tables, chairs, what
    stands on the tables and every yaw drawn per seed (``_office_varied``); ``"fixed"``: the
    original 10 m x 7 m office whose object set is the same for every seed (``_office_fixed``)."""
    if layout == "fixed":
        return _office_fixed(seed, duration, parts, persons)
    if layout != "varied":
        raise ValueError(f"unknown office layout {layout!r}; layouts are varied, fixed")
    return _office_varied(seed, duration, parts, persons)


def _office_ring(ra: float, rb: float):
    """Person walks: in at a door, round the elliptic ring (semi-axes ra, rb), out at a door."""

    def ring(d_in, d_out, rng):
        a_in, a_out = np.arctan2(d_in[1] / rb, d_in[0] / ra), np.arctan2(d_out[1] / rb, d_out[0] / ra)
        span = (a_out - a_in) % (2 * np.pi)
        if rng.random() < 0.5:
            span -= 2 * np.pi
        if abs(span) < 1.0:  # same door: walk most of the way round
            span = np.sign(span or 1) * 2 * np.pi * 0.8
        angles = a_in + np.linspace(0, span, max(3, int(abs(span) / 0.17)))
        arc = np.stack([ra * np.cos(angles), rb * np.sin(angles)], axis=1)
        # Leave out the arc ends so the turns from the doors onto the ring are wide (smooth walking).
        return np.vstack([d_in, arc[2:-2] if len(arc) > 5 else arc, d_out])

    return ring


def _office_varied(seed: int, duration: float, parts: bool, persons: int | None) -> Scene:
    """A W x D office (W 9-12 m, D 6.5-8 m) drawn per seed: wall groups chosen with repeats (a slot
    may stay empty), one to three tables in the middle at a slant, 0-6 chairs each at any yaw
    (some pulled out and turned), 0-4 things on each table; one chair removed, one moved."""
    rng = np.random.default_rng([seed, 1, 30])
    W, D, H = rng.uniform(9.0, 12.0), rng.uniform(6.5, 8.0), rng.uniform(2.6, 3.0)
    b = _Builder(rng, parts)
    b.room(W, D, H)
    nx = int((W - 3.6) // 3.0) + 1
    xs = np.linspace(-(W / 2 - 1.8), W / 2 - 1.8, nx)
    ys = (-(D / 2 - 1.9), D / 2 - 1.9)
    slots = [(x, -D / 2, 0) for x in xs] + [(x, D / 2, 2) for x in xs]
    slots += [(W / 2, y, 1) for y in ys] + [(-W / 2, y, 3) for y in ys]
    order = rng.permutation(len(slots))
    groups = _office_groups(b, monitors=True)
    kinds = list(rng.permutation(len(groups))) + list(rng.integers(0, len(groups), len(slots)))
    doors = []
    for k, si in enumerate(order):
        ox, oy, turns = slots[si]
        jit = rng.uniform(-0.25, 0.25)
        if k < 2:  # two doors
            dx, dy = _rot(jit, 0.35, turns)
            doors.append(np.array([ox + dx, oy + dy]))
            continue
        if rng.random() < 0.15:
            continue
        slant = rng.normal(0.0, 0.12)  # free-standing things are not square to the wall

        def place(lx, ly, z0, shape, extra_turns=0, bg=None, ox=ox, oy=oy, turns=turns, jit=jit, slant=slant):
            wx, wy = _rot(lx + jit, ly, turns)
            if bg is not None:
                sx, sy = (bg[0], bg[1]) if turns % 2 == 0 else (bg[1], bg[0])
                b.add_bg([ox + wx, oy + wy, z0 + bg[2] / 2, sx, sy, bg[2]])
            else:
                yaw = (turns + extra_turns) * np.pi / 2 + (slant if z0 == 0 else rng.normal(0.0, 0.05))
                b.add(shape, ox + wx, oy + wy, z0, yaw=yaw)

        groups[int(kinds[k - 2])](place)

    # Tables along the room's long axis inside the camera's loop, chairs around them.
    a_cam, b_cam = W / 2 - 2.3, D / 2 - 1.8
    n_tables = min(int(rng.integers(1, 4)), int(2 * (a_cam - 0.6) // 2.0) + 1)
    centres = (np.arange(n_tables) - (n_tables - 1) / 2) * rng.uniform(2.0, 2.3) + rng.uniform(-0.2, 0.2)
    chairs, free_seats = [], []
    on_top = [lambda z: S.cup(z), lambda z: S.cup(z), lambda z: S.bottle(z), lambda z: S.laptop(z),
              lambda z: S.book(z), lambda z: S.potted_plant(z, scale=0.45)]
    for cx in centres:
        tw, td, th = rng.uniform(1.1, 1.7), rng.uniform(0.65, 0.9), rng.uniform(0.72, 0.78)
        cy, tyaw = rng.uniform(-0.15, 0.15), rng.uniform(-0.3, 0.3) + np.pi * (rng.random() < 0.5)
        c, s_ = np.cos(tyaw), np.sin(tyaw)
        to_world = lambda lx, ly, cx=cx, cy=cy, c=c, s_=s_: (cx + c * lx - s_ * ly, cy + s_ * lx + c * ly)  # noqa: E731
        b.add(S.table(tw, td, th), cx, cy, yaw=tyaw)
        per_side = 3 if tw > 1.5 else 2
        seats = [((i + 0.5) / per_side - 0.5) * tw for i in range(per_side)]
        seats = [(lx, side) for lx in seats for side in (-1, 1)]
        taken = rng.permutation(len(seats))[:int(rng.integers(0, len(seats) + 1))]
        for k, (lx, side) in enumerate(seats):
            ly = side * (td / 2 + 0.22)
            if k not in taken:
                free_seats.append(to_world(lx, ly))
                continue
            yaw = tyaw + (0.0 if side < 0 else np.pi) + rng.normal(0.0, 0.25)
            if rng.random() < 0.15:  # pulled out and turned any way
                ly += side * 0.25
                yaw = rng.uniform(-np.pi, np.pi)
            x, y = to_world(lx + rng.uniform(-0.06, 0.06), ly)
            chairs.append(b.add(S.chair(parts), x, y, 0, yaw=yaw))
        # A screen in the middle of some tables, facing either side, and things on the top, one
        # per cell of a 3 x 2 grid (the middle column left to the screen) so they do not overlap.
        cells = np.arange(6)
        if rng.random() < 0.35:
            b.add(S.monitor(0.0), cx, cy, th, yaw=tyaw + np.pi * (rng.random() < 0.5) + rng.normal(0.0, 0.2))
            cells = cells[cells % 3 != 1]
        cells = rng.permutation(cells)[:int(rng.integers(0, 5))]
        for cell in cells:
            lx = ((cell % 3 + 0.5) / 3 - 0.5) * (tw - 0.35) + rng.uniform(-0.05, 0.05)
            ly = ((cell // 3 + 0.5) / 2 - 0.5) * (td - 0.3) + rng.uniform(-0.04, 0.04)
            x, y = to_world(lx, ly)
            b.add(on_top[int(rng.integers(len(on_top)))](0.0), x, y, th, yaw=rng.uniform(-np.pi, np.pi))
    if len(chairs) >= 2:
        gone, moved = rng.permutation(len(chairs))[:2]
        chairs[gone].removed_at = 0.4 * duration
        if free_seats:  # moved to a free seat (a pure translation: the truth keeps its yaw)
            x, y = free_seats[int(rng.integers(len(free_seats)))]
            chairs[moved].moved_at, chairs[moved].moved_to = 0.6 * duration, np.array([x, y, 0.0])

    n_persons = int(rng.integers(1, 4)) if persons is None else persons
    ring = _office_ring(W / 2 - 1.45, D / 2 - 1.25)
    for _ in range(n_persons):
        b.add(S.person(rng.uniform(1.6, 1.9)), *doors[0], 0.0, dynamic=True,
              trips=_person_trips(rng, doors, ring, duration))
    cam = LoopCamera(a_cam, b_cam, rng.uniform(1.25, 1.55), period=30.0, rng=rng)
    return b.scene("office", cam, duration, max_range=8.0, seed=seed)


def _office_fixed(seed: int = 0, duration: float = 30.0, parts: bool = False, persons: int | None = None) -> Scene:
    """A 10 m x 7 m office: two tables with chairs in the middle, furniture along the walls,
    two doors persons use, a hand-held camera looping between them with yaw sweeps."""
    rng = np.random.default_rng([seed, 1])
    W, D, H = 10.0, 7.0, 2.8
    b = _Builder(rng, parts)
    b.room(W, D, H)
    # Wall slots: (origin x, y, quarter turns so that local +y points into the room).
    slots = [(x, -D / 2, 0) for x in (-3.2, 0.0, 3.2)] + [(x, D / 2, 2) for x in (-3.2, 0.0, 3.2)]
    slots += [(W / 2, y, 1) for y in (-1.6, 1.6)] + [(-W / 2, y, 3) for y in (-1.6, 1.6)]
    order = rng.permutation(len(slots))
    groups = _office_groups(b)
    doors = []
    for k, si in enumerate(order):
        ox, oy, turns = slots[si]
        jit = rng.uniform(-0.25, 0.25)
        if k >= len(groups):  # the two remaining slots are doors
            dx, dy = _rot(jit, 0.35, turns)
            doors.append(np.array([ox + dx, oy + dy]))
            continue

        def place(lx, ly, z0, shape, extra_turns=0, bg=None, ox=ox, oy=oy, turns=turns, jit=jit):
            wx, wy = _rot(lx + jit, ly, turns)
            if bg is not None:
                sx, sy = (bg[0], bg[1]) if turns % 2 == 0 else (bg[1], bg[0])
                b.add_bg([ox + wx, oy + wy, z0 + bg[2] / 2, sx, sy, bg[2]])
            else:
                b.add(shape, ox + wx, oy + wy, z0, turns + extra_turns)

        groups[k](place)

    # Two tables in the middle, chairs around them; one chair removed, one moved part-way through.
    ax, bx = -0.95 + rng.uniform(-0.15, 0.15), 1.0 + rng.uniform(-0.15, 0.15)
    b.add(S.table(1.6, 0.9, 0.75), ax, 0.0)
    b.add(S.table(1.4, 0.8, 0.75), bx, 0.0)
    chairs_a = [b.add(S.chair(parts), ax + dx, sy * 0.72, 0, 0 if sy < 0 else 2) for dx in (-0.4, 0.4) for sy in (-1, 1)]
    chairs_b = [b.add(S.chair(parts), bx + dx, 0.67, 0, 2) for dx in (-0.35, 0.35)]
    removed = chairs_a[int(rng.integers(len(chairs_a)))]
    removed.removed_at = 0.4 * duration
    moved = chairs_b[int(rng.integers(len(chairs_b)))]
    moved.moved_at = 0.6 * duration
    moved.moved_to = np.array([moved.position[0], -0.67, 0.0])
    # The moved chair is only translated to the table's other side (it then faces away: a
    # careless move, and it keeps the truth a pure translation).
    b.add(S.laptop(0), ax - 0.3, 0.05, 0.75)
    b.add(S.bottle(0), ax + 0.45, -0.1, 0.75)
    b.add(S.cup(0), bx - 0.3, 0.1, 0.75)
    b.add(S.potted_plant(scale=0.45), bx + 0.3, -0.05, 0.75)

    n_persons = int(rng.integers(1, 4)) if persons is None else persons
    ring = _office_ring(3.55, 2.25)

    for _ in range(n_persons):
        b.add(S.person(rng.uniform(1.6, 1.9)), *doors[0], 0.0, dynamic=True, trips=_person_trips(rng, doors, ring, duration))

    cam = LoopCamera(2.7, 1.7, 1.4, period=30.0, rng=rng)
    return b.scene("office", cam, duration, max_range=8.0, seed=seed)


# ---- warehouse ---------------------------------------------------------------------------------
def warehouse(seed: int = 0, duration: float = 30.0, parts: bool = False, persons: int | None = None,
              layout: str = "fixed") -> Scene:
    """A 40 m x 20 m hall: five rows of racks with long aisles, pallet zones at both ends,
    cardboard box stacks along the long walls, dock gates, parked forklifts, walking persons.
    The camera is an AGV (0.8 m high, looking almost horizontally, ground visible)."""
    _one_layout("warehouse", layout)
    rng = np.random.default_rng([seed, 2])
    W, D, H = 40.0, 20.0, 8.0
    b = _Builder(rng, parts)
    b.room(W, D, H)
    rows = [-7.4, -3.7, 0.0, 3.7, 7.4]
    for y in rows:
        for k in range(8):
            b.add(S.rack(2.7, 1.1, rng.choice([2.5, 3.0, 3.5])), -10.5 + 3.0 * k, y)
    for sx in (-1, 1):  # pallet zones
        for i in range(4):
            for j in range(9):
                if rng.random() < 0.04:
                    continue
                b.add(S.pallet(), sx * (15.6 + 1.05 * i), -6.0 + 1.5 * j + rng.uniform(-0.1, 0.1), 0, 1)
    gates_x = [-12.0, 0.0, 12.0]
    for sy, turns in ((-1, 0), (1, 2)):
        for gx in gates_x:
            b.add(S.gate(), gx, sy * (D / 2 - 0.2), 0, turns)
    # Box stacks along the long walls, leaving the gates free.
    n_boxes = 0
    for sy in (-1, 1):
        x = -18.0
        while x < 18.0 and n_boxes < 120:
            if min(abs(x - g) for g in gates_x) < 2.4:
                x += 0.6
                continue
            sx_, sy_, sz_ = rng.uniform(0.4, 0.6), rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.5)
            z = 0.0
            for _ in range(int(rng.integers(1, 4))):
                b.add(S.cardboard_box(sx_, sy_, sz_), x, sy * (D / 2 - 0.6), z)
                z += sz_
                n_boxes += 1
            x += sx_ + rng.uniform(0.15, 0.5)
    # Forklifts parked at the hall ends, clear of the aisles the AGV and the persons use.
    for fx, fy in ((-17.0, -8.0), (17.0, 8.0), (17.0, -8.0)):
        b.add(S.forklift(), fx + rng.uniform(-0.3, 0.3), fy, 0, int(rng.choice([1, 3])))
    # Semi-static events: a pallet removed, a box stack moved.
    pallets = [o for o in b.objects if o.class_id == class_id("pallet")]
    pallets[int(rng.integers(len(pallets)))].removed_at = 0.4 * duration
    boxes_ = [o for o in b.objects if o.class_id == class_id("cardboard box") and o.position[2] == 0.0]
    mv = boxes_[int(rng.integers(len(boxes_)))]
    mv.moved_at, mv.moved_to = 0.6 * duration, mv.position + np.array([0.0, -np.sign(mv.position[1]) * 1.2, 0.0])
    # A box sitting on the moved one is carried along.
    for o in b.objects:
        if o is not mv and o.class_id == mv.class_id and np.allclose(o.position[:2], mv.position[:2]) and o.position[2] > 0:
            o.moved_at, o.moved_to = mv.moved_at, o.position + (mv.moved_to - mv.position)

    aisles = [(rows[i] + rows[i + 1]) / 2 for i in range(len(rows) - 1)]
    cross = 13.4  # cross aisles between the rack ends (|x| < 11.85) and the pallet zones (|x| > 15)

    def walk(d_in, d_out, rng):
        """In at a gate, along the wall corridor to a cross aisle, through one aisle, out at a gate."""
        sx = rng.choice([-1, 1])
        y0 = rng.choice(aisles)
        return np.array([d_in, [sx * cross, d_in[1]], [sx * cross, y0], [-sx * cross, y0],
                         [-sx * cross, d_out[1]], d_out])

    doors = [np.array([x, sy * 8.45]) for x in gates_x for sy in (-1, 1)]  # wall corridors
    n_persons = 3 if persons is None else persons
    for _ in range(n_persons):
        b.add(S.person(rng.uniform(1.6, 1.9)), *doors[0], 0.0, dynamic=True,
              trips=_person_trips(rng, doors, walk, duration, (1.1, 1.5)))

    start = int(rng.integers(2))
    ya, yb = aisles[start], aisles[start + 2]
    waypoints = [[-cross, ya], [cross, ya], [cross, aisles[start + 1]], [-cross, aisles[start + 1]], [-cross, yb], [cross, yb]]
    cam = PathCamera(np.array(waypoints), height=rng.uniform(0.6, 1.1), speed=1.2, pitch=-0.1,
                     sweep=0.45, sweep_period=8.0, rng=rng, shake=0.01)
    return b.scene("warehouse", cam, duration, max_range=10.0, seed=seed)


# ---- stress ------------------------------------------------------------------------------------
def stress(seed: int = 0, duration: float = 30.0, parts: bool = False, persons: int | None = None,
           layout: str = "fixed") -> Scene:
    """5,000+ small objects on a 90 m x 90 m floor and a camera flying a lawnmower path over them."""
    _one_layout("stress", layout)
    rng = np.random.default_rng([seed, 3])
    W = 90.0
    b = _Builder(rng, parts)
    b.room(W, W, 6.0)
    makers = [lambda: S.cardboard_box(*rng.uniform(0.3, 0.7, 3)), lambda: S.chair(parts), S.pallet,
              lambda: S.potted_plant(), lambda: S.bottle(0), lambda: S.refrigerator()]
    n = 76
    step = 1.15
    for i in range(n):
        for j in range(n):
            x, y = (i - n / 2) * step + rng.uniform(-0.2, 0.2), (j - n / 2) * step + rng.uniform(-0.2, 0.2)
            if i % 12 == 6:  # flight corridors
                continue
            b.add(makers[int(rng.integers(len(makers)))](), x, y, 0, int(rng.integers(4)))
    b.objects[0].removed_at = 0.4 * duration
    b.objects[1].moved_at, b.objects[1].moved_to = 0.6 * duration, b.objects[1].position + [0, 0.3, 0]
    corridors = [(i - n / 2) * step for i in range(n) if i % 12 == 6]
    lanes = []
    for k, x in enumerate(corridors):
        ends = [-35.0, 35.0] if k % 2 == 0 else [35.0, -35.0]
        lanes += [[x, ends[0]], [x, ends[1]]]
    doors = [np.array(p) for p in lanes[:4]]

    def walk(d_in, d_out, rng):
        return np.array([d_in, (d_in + d_out) / 2 + rng.uniform(-2, 2, 2), d_out])

    for _ in range(3 if persons is None else persons):
        b.add(S.person(), *doors[0], 0.0, dynamic=True, trips=_person_trips(rng, doors, walk, duration))
    cam = PathCamera(np.array(lanes), height=2.5, speed=2.0, pitch=-0.45, sweep=0.6, sweep_period=9.0,
                     rng=rng, shake=0.03)
    return b.scene("stress", cam, duration, max_range=10.0, seed=seed)


SCENES = {"office": office, "warehouse": warehouse, "stress": stress}
