"""Benchmarks printed by ``semmap bench``. One module per area; each defines

    def run(quick: bool) -> list[Figure]

Figures are measured in one run, side by side where a ratio is quoted; medians and p95 of
per-frame (or per-call) wall-clock times. Benchmarks are never asserted in unit tests (these
machines are noisy); a test runs each benchmark with ``quick=True`` only so it cannot rot.
"""
from __future__ import annotations

import importlib
import pkgutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Figure:
    area: str
    name: str
    value: float
    unit: str
    note: str = ""
    extra: dict = field(default_factory=dict)


def timings_ms(fn: Callable[[], object], repeat: int) -> np.ndarray:
    """Wall-clock ms of ``repeat`` calls of fn."""
    out = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def median_p95(area: str, name: str, ms: np.ndarray | list[float], note: str = "") -> list[Figure]:
    ms = np.asarray(ms, dtype=float)
    return [Figure(area, f"{name} median", float(np.median(ms)), "ms", note),
            Figure(area, f"{name} p95", float(np.percentile(ms, 95)), "ms", note)]


def fmt(v: object, spec: str = ".3f") -> str:
    """A figure in a table cell: "-" when missing (None or NaN), a float by ``spec``, else ``str``."""
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    return format(v, spec) if isinstance(v, float) else str(v)


def machine_reference(when: str) -> Figure:
    """The same fixed work (sorting 10^6 seeded floats, numpy; a 10^5-step Python loop), timed
    the same way in every run and every version: the machine's state, so that figures from two
    runs can be compared. These machines swing by 1.5x within an hour; a run whose reference is
    1.5x slower gives ~1.5x slower figures for the same code."""
    data = np.random.default_rng(0).random(1_000_000)

    def work() -> None:
        np.sort(data)
        total = 0
        for i in range(100_000):
            total += i * i

    ms = timings_ms(work, 7)
    return Figure("machine", f"reference work ({when})", float(np.median(ms)), "ms",
                  "median of 7; compare between runs, not with other figures")


ALIASES = {"detector-realism": "realism"}  # other names an area answers to on the command line


def areas() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def run_area(area: str, quick: bool, frames: int | None = None) -> list[Figure]:
    """``frames``: the length of the run, for the areas whose ``run`` takes it (``soak``)."""
    import inspect

    mod = importlib.import_module(f"{__name__}.{area}")
    if frames is not None and "frames" in inspect.signature(mod.run).parameters:
        return mod.run(quick, frames=frames)
    return mod.run(quick)
