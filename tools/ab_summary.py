"""Summarise a ``tools/ab.py --json`` file: per variant the real figures and the simulator's mean
and worst precision and recall, mean F1, position error, ghosts and static objects lost.

    python tools/ab_summary.py results.json
"""
from __future__ import annotations

import json
import sys

import numpy as np


def f1(p: float, r: float) -> float:
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


def main(path: str) -> None:
    doc = json.load(open(path))
    print(f"{'variant':24s} | real P   R    F1    pos   churn dyn | sim P mean(min) R mean(min) F1    pos   ghosts lost")
    for name, res in doc["results"].items():
        r = res.get("real") or {}
        ss = res.get("sim") or []
        real = (f"{r['precision']:.2f} {r['recall']:.2f} {f1(r['precision'], r['recall']):.3f} "
                f"{r['position_error_m'] or 0:.3f} {r['churn']:5d} {r['dynamic_left']:3d}") if r else "-" * 30
        if ss:
            P = np.array([s["precision"] for s in ss])
            R = np.array([s["recall"] for s in ss])
            pos = np.mean([s["position_error_m"] for s in ss if s["position_error_m"] is not None])
            sim = (f"{P.mean():.3f}({P.min():.2f}) {R.mean():.3f}({R.min():.2f}) "
                   f"{np.mean([f1(a, b) for a, b in zip(P, R)]):.3f} {pos:.3f} "
                   f"{sum(s['ghosts'] for s in ss):5d} {sum(s['static_lost'] for s in ss):4d}")
        else:
            sim = "-"
        print(f"{name:24s} | {real} | {sim}")


if __name__ == "__main__":
    main(sys.argv[1])
