"""Print a saved map's objects next to a truth file: each map object's nearest truth object of its
class and the distance, so a false positive or a far match can be placed at a glance.

    python tools/map_digest.py MAP.json TRUTH.json
"""
from __future__ import annotations

import sys

import numpy as np

from semmap_core.map_io import objects_from_map, read_map
from semmap_core.truth import load_truth


def main(map_path: str, truth_path: str) -> None:
    objects, deleted = objects_from_map(read_map(map_path))
    truth = load_truth(truth_path)
    for o in sorted(objects, key=lambda o: o.id):
        same = [t for t in truth.objects if t.class_id == o.class_id]
        near = min(same, key=lambda t: np.linalg.norm(o.position - t.position), default=None)
        d = None if near is None else float(np.linalg.norm(o.position - near.position))
        print(f"#{o.id:<4d} {o.class_name:14s} {'dyn' if o.dynamic else 'sta'} upd {o.updates:4d} "
              f"pos {np.round(o.position, 2)} size {np.round(o.size, 2)} "
              f"nearest {near.id if near else '-'} {'' if d is None else f'{d:.2f} m'}")
    for t in truth.objects:
        print(f"truth {t.id:18s} {t.class_name:14s} pos {np.round(t.position, 2)}{' optional' if t.optional else ''}")
    print(f"{len(deleted)} deleted: " + ", ".join(f"#{d.object.id} {d.object.class_name}@{d.frame}" for d in deleted
                                                 if not d.object.dynamic))


if __name__ == "__main__":
    main(*sys.argv[1:3])
