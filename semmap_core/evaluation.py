"""Map quality against the simulator's truth, per frame (streaming) and at the end.

How the issue's metrics are read here:

- **Matching** (precision, recall, F1, position/size error): static map objects against the
  static true objects that are alive and have been *observed* (at least ``min_observed_frames``
  frames with ``min_area`` of the image and centre within ``max_range``; a moved object counts
  again only once observed at its new place). A pair may match when the classes are equal and
  the map centre is within ``match_distance`` of the true centre or inside the true box grown
  by ``match_margin``; the optimal assignment minimises the summed centre distance (Hungarian,
  per connected group of candidate pairs so the stress scene stays cheap). Position error is the
  mean centre distance, size error the mean norm of the size difference, over matched pairs.
  An empty map has precision 0 (unless the truth is empty too).
- **Owners** (duplicates, parts, ghosts, lost): class-agnostic. A matched map object belongs to its
  match; any other to the alive static true object it gates that is nearest relative to its
  size (distance / (half diagonal + margin)). ``duplicates`` = sum over true
  objects of (owners - 1); ``parts_merged`` = fraction of observed objects built from parts that
  have exactly one owner, among those with at least one (None when there are none).
- **Ghosts**: a static map object with no alive owner that gates an object removed, or the old
  place of an object moved, ``removal_grace`` s (3, the issue's bar) or more after the camera first
  saw that empty place (a change out of view cannot be known; a saved map's score counts from the
  change itself); a dynamic map object not matched to any visible person for longer than
  ``ghost_grace`` (2 s). ``ghosts`` counts those in the final map,
  ``ghosts_ever`` every map id that was a ghost in some frame (``dynamic_ghosts_ever``: the
  dynamic ones among them).
- **static_lost**: deleted static map objects whose true object is still alive, observed and in
  place, and held by no other static map object (deleting a duplicate loses nothing).
  ``static_lost_out_of_view``: those deleted in a frame where the true object has no visible
  pixel (the mapping-core issue's bar, "no static object lost while out of view"); the others
  were deleted while in view, after misses there (a stricter failure the bar does not name).
- **Dynamic**: each frame, dynamic map objects are assigned to visible persons (and other
  dynamic true objects) within ``dynamic_gate`` by centre distance. ``dynamic_coverage`` =
  matched person-frames / visible person-frames; ``id_switches`` = times a person's matched map
  id changes (MOT style, gaps do not count); ``trajectory_error_m`` = mean matched distance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from .classes import class_name
from .errors import SemmapError
from .geometry import project
from .results import DeletedObject, FrameResult, ObjectView


@dataclass
class EvalConfig:
    match_distance: float = 0.5  # m
    match_margin: float = 0.25  # m, growth of the true box for the "centre inside" gate
    min_area: float = 0.0015  # fraction of the image an object must cover to count as observed in a frame
    min_observed_frames: int = 5
    max_range: float = 5.0  # m, the segmentation's default range
    ghost_grace: float = 2.0  # s, a dynamic map object unmatched this long is a ghost
    removal_grace: float = 3.0  # s after the camera sees a removed (or moved) object's empty place
    dynamic_gate: float = 1.0  # m
    every: int = 1  # score the static map every n-th frame (always the last)


@dataclass
class _Person:
    last_map_id: int | None = None
    switches: int = 0
    visible_frames: int = 0
    covered_frames: int = 0


@dataclass
class _Event:
    true_id: int
    center: np.ndarray
    size: np.ndarray
    time: float
    seen: float | None = None  # when the camera first saw the empty place (None: not yet)


class Evaluator:
    """Feed every frame's result with ``add``; ``summary()`` gives the metrics at any time."""

    def __init__(self, config: EvalConfig | None = None, **overrides):
        self.cfg = config or EvalConfig()
        for k, v in overrides.items():
            if not hasattr(self.cfg, k):
                raise TypeError(f"unknown evaluation setting {k!r}")
            setattr(self.cfg, k, v)
        self.frames = 0
        self.observed: dict[int, int] = {}
        self._last_center: dict[int, np.ndarray] = {}
        self._was_alive: dict[int, bool] = {}
        self.events: list[_Event] = []  # removals and old places of moved objects
        self.persons: dict[int, _Person] = {}
        self._unmatched_since: dict[int, float] = {}
        self.ghost_ids: set[int] = set()  # static and dynamic ghosts ever (ghosts_ever)
        self.dynamic_ghost_ids: set[int] = set()
        self.static_lost = 0
        self.static_lost_out_of_view = 0  # of those, deleted in a frame that does not show the object
        self.lost_ids: list[int] = []
        self._traj_err: list[float] = []
        self.per_frame: list[dict] = []
        self._last: tuple | None = None

    # ---- streaming -------------------------------------------------------------------------
    def add(self, result: FrameResult) -> dict | None:
        """Account one frame; returns that frame's static scores when it was scored."""
        truth = result.frame.truth
        if truth is None:
            raise SemmapError(f"frame {result.frame.index}: evaluation needs a simulated recording (no truth)")
        return self.add_truth(truth, result.objects, result.deleted, frame=result.frame)

    def add_truth(self, truth, objects: list[ObjectView], deleted: list[DeletedObject] = (),
                  frame=None) -> dict | None:
        """``frame`` (with depth and intrinsics) tells when the camera sees a removed or moved
        object's empty place; without it the place counts as seen when the change happens."""
        self.frames += 1
        self._observe(truth)
        self._see_events(truth, frame)
        self._dynamic(truth, objects)
        self._lost(truth, deleted, objects)
        self._last = (truth, objects)
        if (self.frames - 1) % max(1, self.cfg.every) == 0:
            scores = self._score_static(truth, objects)
            self.per_frame.append({"frame": int(truth.index), "time": float(truth.time), **_brief(scores)})
            return scores
        return None

    def observe_only(self, truth) -> None:
        """Account a frame's truth with no map (for ``score_map`` of a saved map)."""
        self.frames += 1
        self._observe(truth)

    # ---- truth bookkeeping -----------------------------------------------------------------
    def _observe(self, truth) -> None:
        cfg = self.cfg
        seen = truth.alive & (truth.pixels >= cfg.min_area * truth.instance.size) & (truth.distances <= cfg.max_range)
        for r, oid in enumerate(truth.ids.tolist()):
            if truth.dynamic[r]:
                continue
            alive, c = bool(truth.alive[r]), truth.centers[r]
            prev = self._last_center.get(oid)
            if self._was_alive.get(oid, False) and not alive:
                self.events.append(_Event(oid, c.copy(), truth.sizes[r].copy(), truth.time))
            elif prev is not None and alive and np.linalg.norm(c - prev) > 0.05:
                self.events.append(_Event(oid, prev.copy(), truth.sizes[r].copy(), truth.time))
                self.observed[oid] = 0  # must be seen again at the new place
            self._last_center[oid] = c.copy()
            self._was_alive[oid] = alive
            if seen[r]:
                self.observed[oid] = self.observed.get(oid, 0) + 1

    def _see_events(self, truth, frame) -> None:
        """Mark the events whose place the camera sees now: its centre projects into the image
        within ``max_range`` and the median valid depth of the 5 x 5 pixels there is not nearer by
        more than 0.5 m (not hidden; no valid depth at all counts as seen: nothing hides it)."""
        for e in self.events:
            if e.seen is not None:
                continue
            if frame is None or frame.depth is None:
                e.seen = e.time
                continue
            T = truth.world_from_camera
            pc = T[:3, :3].T @ (e.center - T[:3, 3])
            if pc[2] <= 0 or np.linalg.norm(pc) > self.cfg.max_range:
                continue
            u, v = project(pc[None], frame.intrinsics)[0][0]
            h, w = frame.depth.shape[:2]
            if not (0 <= u < w and 0 <= v < h):
                continue
            win = frame.depth[max(0, int(v) - 2):int(v) + 3, max(0, int(u) - 2):int(u) + 3]
            win = win[win > 0]  # a depth hole says nothing (a hidden place may show one)
            if len(win) and float(np.median(win)) < pc[2] - 0.5:
                continue
            e.seen = truth.time

    def _targets(self, truth) -> np.ndarray:
        """Rows of the static true objects the map should hold now."""
        obs = np.array([self.observed.get(int(i), 0) >= self.cfg.min_observed_frames for i in truth.ids], dtype=bool)
        return np.flatnonzero(obs & truth.alive & ~truth.dynamic)

    # ---- gates -----------------------------------------------------------------------------
    def _gate(self, pos: np.ndarray, centers: np.ndarray, sizes: np.ndarray) -> np.ndarray:
        """(M, T) bool: map centres near or inside (grown) true boxes."""
        d = np.linalg.norm(pos[:, None] - centers[None], axis=2)
        inside = np.all(np.abs(pos[:, None] - centers[None]) <= sizes[None] / 2 + self.cfg.match_margin, axis=2)
        return (d <= self.cfg.match_distance) | inside, d

    def _candidates(self, pos: np.ndarray, centers: np.ndarray, sizes: np.ndarray):
        """Sparse candidate pairs (m, t, distance) of the geometric gate, via a KD-tree."""
        if not len(pos) or not len(centers):
            return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        reach = max(self.cfg.match_distance, float(np.linalg.norm(sizes / 2 + self.cfg.match_margin, axis=1).max()))
        tree = cKDTree(centers)
        ms, ts = [], []
        for m, cand in enumerate(tree.query_ball_point(pos, reach)):
            ms.extend([m] * len(cand))
            ts.extend(cand)
        ms, ts = np.asarray(ms, int), np.asarray(ts, int)
        if not len(ms):
            return ms, ts, np.zeros(0)
        diff = pos[ms] - centers[ts]
        d = np.linalg.norm(diff, axis=1)
        ok = (d <= self.cfg.match_distance) | np.all(np.abs(diff) <= sizes[ts] / 2 + self.cfg.match_margin, axis=1)
        return ms[ok], ts[ok], d[ok]

    # ---- static scoring --------------------------------------------------------------------
    def _score_static(self, truth, objects: list[ObjectView], report: bool = False) -> dict:
        """The static scores of one frame; ``report`` adds the per-object ``objects`` / ``missed``
        lists (``_object_report``), which only the final summary needs."""
        cfg = self.cfg
        statics = [o for o in objects if not o.dynamic]
        rows = self._targets(truth)
        pos = np.array([o.position for o in statics], dtype=float).reshape(-1, 3)
        siz = np.array([o.size for o in statics], dtype=float).reshape(-1, 3)
        mcls = np.array([o.class_id for o in statics], dtype=int)
        # Optimal class-equal assignment against every alive static object: a map object of a
        # real object is correct even if the evaluation did not count that object as observed
        # (precision); recall counts the matches of the observed ones.
        alive_rows = np.flatnonzero(truth.alive & ~truth.dynamic)
        tc, ts, tcls = truth.centers[alive_rows], truth.sizes[alive_rows], truth.class_ids[alive_rows]
        m_i, t_i, d = self._candidates(pos, tc, ts)
        same = mcls[m_i] == tcls[t_i]
        pairs = _assign(m_i[same], t_i[same], d[same], len(statics), len(alive_rows))
        is_target = np.isin(alive_rows, rows)
        matched = len(pairs)
        matched_targets = sum(bool(is_target[t]) for _, t in pairs)
        pe = [float(np.linalg.norm(pos[m] - tc[t])) for m, t in pairs]
        se = [float(np.linalg.norm(siz[m] - ts[t])) for m, t in pairs]
        precision = matched / len(statics) if statics else (1.0 if not len(rows) else 0.0)
        recall = matched_targets / len(rows) if len(rows) else 1.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        # Owners among all alive static true objects (class-agnostic).
        owner = np.full(len(statics), -1)
        for m, t in pairs:  # a matched map object belongs to its match
            owner[m] = alive_rows[t]
        # The others to the gated object nearest relative to its size (a map object on a table
        # top belongs to the table, not to the cup beside its centre).
        best = np.full(len(statics), np.inf)
        scale = np.linalg.norm(ts, axis=1) / 2 + cfg.match_margin
        matched_m = {m for m, _ in pairs}
        for m, t, dd in zip(m_i, t_i, d):
            if m in matched_m:
                continue
            rel = dd / scale[t]
            if rel < best[m]:
                best[m], owner[m] = rel, alive_rows[t]
        target_set = set(rows.tolist())
        counts: dict[int, int] = {}
        for m, r in enumerate(owner):
            if r >= 0 and r in target_set:
                counts[int(r)] = counts.get(int(r), 0) + 1
        duplicates = sum(c - 1 for c in counts.values())
        part_rows = [r for r in rows if truth.has_parts[r] and counts.get(int(r), 0) > 0]
        parts_merged = (sum(counts[int(r)] == 1 for r in part_rows) / len(part_rows)) if part_rows else None
        # Static ghosts.
        ghosts = []
        old = [e for e in self.events if e.seen is not None and truth.time - e.seen >= cfg.removal_grace]
        if old and len(statics):
            ec = np.array([e.center for e in old])
            es = np.array([e.size for e in old])
            g, _ = self._gate(pos, ec, es)
            for m in np.flatnonzero((owner < 0) & g.any(axis=1)):
                ghosts.append(statics[m].id)
        self.ghost_ids.update(ghosts)
        dyn_ghosts = [i for i, t0 in self._unmatched_since.items() if truth.time - t0 > cfg.ghost_grace]
        per_class: dict[str, dict[str, int]] = {}
        for c in truth.class_ids[rows]:
            per_class.setdefault(class_name(int(c)), {"true": 0, "matched": 0})["true"] += 1
        for _, t in pairs:
            if is_target[t]:
                per_class[class_name(int(tcls[t]))]["matched"] += 1
        extra = _object_report(statics, pairs, owner, alive_rows, rows, truth, pos, tc) if report else {}
        return {"precision": precision, "recall": recall, "f1": f1,
                "position_error_m": float(np.mean(pe)) if pe else 0.0,
                "size_error_m": float(np.mean(se)) if se else 0.0,
                "matched": matched, "matched_observed": int(matched_targets), "map_objects": len(statics),
                "true_objects": int(len(rows)),
                "duplicates": int(duplicates), "parts_merged": parts_merged,
                "parts_objects": len(part_rows),
                "ghosts": len(ghosts) + len(dyn_ghosts), "static_ghosts": len(ghosts),
                "dynamic_ghosts": len(dyn_ghosts), "per_class": per_class, **extra}

    # ---- dynamic objects -------------------------------------------------------------------
    def _dynamic(self, truth, objects: list[ObjectView]) -> None:
        cfg = self.cfg
        dyn = [o for o in objects if o.dynamic]
        # Assignment against every dynamic object in view (for ghosts and id switches); coverage
        # counts only those big and near enough to be mapped (``min_area``, ``max_range``).
        vis = np.flatnonzero(truth.dynamic & truth.alive & (truth.pixels > 0))
        countable = (truth.pixels[vis] >= cfg.min_area * truth.instance.size) & (truth.distances[vis] <= cfg.max_range)
        pos = np.array([o.position for o in dyn], dtype=float).reshape(-1, 3)
        pairs = []
        if len(dyn) and len(vis):
            d = np.linalg.norm(pos[:, None] - truth.centers[vis][None], axis=2)
            cost = np.where(d <= cfg.dynamic_gate, d, 1e6)
            pairs = [(m, t) for m, t in zip(*linear_sum_assignment(cost)) if d[m, t] <= cfg.dynamic_gate]
        matched_map = {m for m, _ in pairs}
        for t in vis[countable]:
            self.persons.setdefault(int(truth.ids[t]), _Person()).visible_frames += 1
        for m, t in pairs:
            p = self.persons.setdefault(int(truth.ids[vis[t]]), _Person())
            p.covered_frames += bool(countable[t])
            if p.last_map_id is not None and p.last_map_id != dyn[m].id:
                p.switches += 1
            p.last_map_id = dyn[m].id
            self._traj_err.append(float(np.linalg.norm(pos[m] - truth.centers[vis[t]])))
        present = set()
        for m, o in enumerate(dyn):
            present.add(o.id)
            if m in matched_map:
                self._unmatched_since.pop(o.id, None)
            else:
                t0 = self._unmatched_since.setdefault(o.id, truth.time)
                if truth.time - t0 > cfg.ghost_grace:
                    self.ghost_ids.add(o.id)
                    self.dynamic_ghost_ids.add(o.id)
        for i in list(self._unmatched_since):
            if i not in present:
                del self._unmatched_since[i]

    def _lost(self, truth, deleted, objects: list[ObjectView]) -> None:
        """Count deletions of static map objects whose true object is present and now held by
        no other static map object (deleting a duplicate loses nothing)."""
        gone = [d.object for d in deleted if not d.object.dynamic]
        if not gone:
            return
        rows = self._targets(truth)
        if not len(rows):
            return
        pos = np.array([o.position for o in gone], dtype=float)
        g, _ = self._gate(pos, truth.centers[rows], truth.sizes[rows])
        kept = np.array([o.position for o in objects if not o.dynamic], dtype=float).reshape(-1, 3)
        held = self._gate(kept, truth.centers[rows], truth.sizes[rows])[0].any(axis=0) if len(kept) else \
            np.zeros(len(rows), bool)
        lost = g & ~held[None]
        for k in np.flatnonzero(lost.any(axis=1)):
            self.static_lost += 1
            self.lost_ids.append(gone[k].id)
            if not truth.visible[rows[lost[k]]].any():
                self.static_lost_out_of_view += 1

    # ---- results ---------------------------------------------------------------------------
    def summary(self) -> dict:
        if self._last is None:
            raise SemmapError("no frames were evaluated")
        # the last frame scored again (it may not have been: ``every``), now with the object report
        final = self._score_static(*self._last, report=True)
        vis = sum(p.visible_frames for p in self.persons.values())
        cov = sum(p.covered_frames for p in self.persons.values())
        out = dict(final)
        out.update({
            "frames": self.frames,
            "ghosts_ever": len(self.ghost_ids),
            "dynamic_ghosts_ever": len(self.dynamic_ghost_ids),
            "static_lost": self.static_lost,
            "static_lost_out_of_view": self.static_lost_out_of_view,
            "id_switches": sum(p.switches for p in self.persons.values()),
            "dynamic_coverage": cov / vis if vis else None,
            "trajectory_error_m": float(np.mean(self._traj_err)) if self._traj_err else None,
            "dynamic_objects_seen": len(self.persons),
        })
        return out


def _assign(m_i: np.ndarray, t_i: np.ndarray, d: np.ndarray, n_m: int, n_t: int) -> list[tuple[int, int]]:
    """Minimum-distance one-to-one assignment over sparse candidate pairs, per connected group."""
    if not len(m_i):
        return []
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(m_i)), (m_i, n_m + t_i)), shape=(n_m + n_t, n_m + n_t))
    _, label = connected_components(graph, directed=False)
    pairs = []
    comp = label[m_i]
    for c in np.unique(comp):
        sel = comp == c
        ms, ts = np.unique(m_i[sel]), np.unique(t_i[sel])
        cost = np.full((len(ms), len(ts)), 1e6)
        cost[np.searchsorted(ms, m_i[sel]), np.searchsorted(ts, t_i[sel])] = d[sel]
        for a, b in zip(*linear_sum_assignment(cost)):
            if cost[a, b] < 1e6:
                pairs.append((int(ms[a]), int(ts[b])))
    return pairs


def _object_report(statics, pairs, owner, alive_rows, rows, truth, pos, tc) -> dict:
    """Why the scores are what they are, per object: ``objects`` has one row per static map
    object ("matched" with its position error; "duplicate" of a true object matched by another
    map object; "wrong class" near a true object that nothing matched; "false positive" near
    none), ``missed`` the observed true objects without a match."""
    row_of = {int(r): k for k, r in enumerate(alive_rows)}
    matched_rows = {int(alive_rows[t]) for _, t in pairs}
    match = dict(pairs)
    objects = []
    for m, o in enumerate(statics):
        r = int(alive_rows[match[m]]) if m in match else int(owner[m])
        kind = ("matched" if m in match else "false positive" if r < 0
                else "duplicate" if r in matched_rows else "wrong class")
        item = {"id": int(o.id), "class": class_name(int(o.class_id)), "kind": kind, "updates": int(o.updates),
                "truth_id": None, "truth_class": None, "error_m": None}
        if r >= 0:
            item.update(truth_id=int(truth.ids[r]), truth_class=class_name(int(truth.class_ids[r])),
                        error_m=float(np.linalg.norm(pos[m] - tc[row_of[r]])))
        objects.append(item)
    missed = [{"truth_id": int(truth.ids[r]), "class": class_name(int(truth.class_ids[r]))}
              for r in rows if int(r) not in matched_rows]
    return {"objects": objects, "missed": missed}


def _brief(s: dict) -> dict:
    return {k: s[k] for k in ("precision", "recall", "f1", "position_error_m", "duplicates", "ghosts")}


def score_map(map_dict: dict, truth, config: EvalConfig | None = None, observed_all: bool | None = None) -> dict:
    """Score a saved map (``map_io.read_map``) against the truth.

    ``truth`` is the last frame's ``FrameTruth`` or a sequence of every frame's truth (the
    earlier ones only build the "observed" history). With a single truth (or
    ``observed_all=True``) every alive static object counts as observed. Dynamic metrics need
    the per-frame map and are None here.
    """
    from .map_io import objects_from_map

    seq = list(truth) if isinstance(truth, (list, tuple)) else [truth]
    if not seq:
        raise SemmapError("score_map needs at least one frame of truth")
    ev = Evaluator(config)
    for tr in seq:
        ev.observe_only(tr)
    if observed_all or (observed_all is None and len(seq) == 1):
        for i in seq[-1].ids.tolist():
            ev.observed[int(i)] = max(ev.observed.get(int(i), 0), ev.cfg.min_observed_frames)
    ev.events.extend(scene_events(seq[-1]))
    objects, deleted = objects_from_map(map_dict)
    scores = ev._score_static(seq[-1], objects, report=True)
    ev._lost(seq[-1], deleted, objects)
    scores.update({"frames": int(map_dict.get("frames") or len(seq)), "static_lost": ev.static_lost,
                   "static_lost_out_of_view": ev.static_lost_out_of_view, "ghosts_ever": len(ev.ghost_ids), "id_switches": None, "dynamic_coverage": None,
                   "trajectory_error_m": None})
    return scores


def scene_events(truth) -> list[_Event]:
    """Removals and old places of moved objects up to the truth's time, from its scene."""
    out = []
    scene = getattr(truth, "scene", None)
    for o in (scene.objects if scene is not None else []):
        if o.removed_at is not None and o.removed_at <= truth.time:
            c = o.position_at(o.removed_at - 1e-6) + o.local_center
            out.append(_Event(o.id, c, o.local_size.copy(), o.removed_at, seen=o.removed_at))
        if o.moved_at is not None and o.moved_at <= truth.time:
            out.append(_Event(o.id, o.position + o.local_center, o.local_size.copy(), o.moved_at, seen=o.moved_at))
    return out
