"""Batch runs and parameter searches on Ray (``semmap batch``, ``semmap sweep``).

A batch is every (recording x parameter set) of a base config and its ``--sweep`` values; each
is one Ray task (``run_one``) that maps the recording, scores it (the simulator's truth for
``sim://``, a truth file for others, no scores otherwise) and returns its row and its map's JSON
text. The driver writes, as each task ends, ``OUT/rows/RUN.json`` and ``OUT/maps/RUN.json``, and
then ``OUT/results.parquet`` / ``results.csv`` (one row per run) and ``OUT/plots/METRIC_vs_PARAM.png``.
A run that raises, or whose worker dies, is a row with ``status = "error"`` and the error; the
batch goes on. A run is named by a hash of what it computes (recording, parameters, base config,
truth, detectors, frames), so re-running with the same ``--out`` skips the rows already ``ok``
(failed ones run again).

Workers get the recording's URI: a path must be readable under the same name on every worker
(a shared file system); ``sim://`` recordings are rendered on the worker. Configs and truth
travel with the task; maps and rows come back to the driver, so only the driver writes ``OUT``.

``sweep`` runs Ray Tune over a search space (``a.b=uniform(lo,hi)``, ``loguniform``, ``randint``,
``choice(v1,v2)`` or a grid ``v1,v2``) for the best mean F1 over recordings with truth.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from semmap_core.config import PipelineConfig
from semmap_core.errors import ConfigError, SemmapError

# Metrics kept in the table and plotted when a run reports them (evaluate_recording / evaluate_with_truth).
METRICS = ("f1", "precision", "recall", "position_error_m", "size_error_m", "duplicates", "ghosts", "static_lost",
           "id_switches", "false_positives", "matched", "map_objects")
PLOTTED = ("f1", "precision", "recall", "position_error_m", "fps")
PARAM_PREFIX = "param:"


# ---- parameters ----------------------------------------------------------------------------------
def parse_value(text: str) -> Any:
    """A sweep value as TOML would read it: 3 -> int, 0.5 -> float, true -> bool, else the string."""
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    for conv in (int, float):
        try:
            return conv(t)
        except ValueError:
            pass
    return t.strip("'\"")


def parse_sweep(text: str) -> tuple[str, list[Any]]:
    """``'tracking.min_hits=1,3,5'`` -> ("tracking.min_hits", [1, 3, 5])."""
    if "=" not in text:
        raise SemmapError(f"--sweep {text!r}: expected NAME=V1,V2,... (e.g. tracking.min_hits=1,3,5)")
    name, values = text.split("=", 1)
    vals = [parse_value(v) for v in values.split(",") if v.strip()]
    if not name.strip() or not vals:
        raise SemmapError(f"--sweep {text!r}: expected NAME=V1,V2,... (e.g. tracking.min_hits=1,3,5)")
    return name.strip(), vals


def apply_params(cfg: PipelineConfig, params: dict[str, Any]) -> PipelineConfig:
    for name, value in params.items():
        try:
            cfg = cfg.with_value(name, value)
        except KeyError:
            raise ConfigError(f"unknown config field {name!r}") from None
    return cfg


def parameter_sets(sweeps: list[tuple[str, list[Any]]]) -> list[dict[str, Any]]:
    """The cartesian product of the sweeps (one empty set without sweeps)."""
    names = [n for n, _ in sweeps]
    return [dict(zip(names, combo)) for combo in itertools.product(*[v for _, v in sweeps])]


# ---- runs ----------------------------------------------------------------------------------------
@dataclass
class RunSpec:
    """Everything one task needs; it travels to the worker (pickled by Ray)."""

    recording: str
    params: dict[str, Any]
    config: PipelineConfig
    detectors: str
    truth: Any = None  # semmap_core.truth.RecordingTruth or None
    truth_file: str | None = None
    frames: int | None = None
    base_config: str = ""  # the base config's text, part of the run's identity
    source_options: dict = field(default_factory=dict)  # reader options (robot-log topics), for open_source
    run_id: str = field(default="")

    def __post_init__(self) -> None:
        if not self.run_id:
            key = json.dumps({"recording": self.recording, "params": self.params, "detectors": self.detectors,
                              "truth": self.truth_file, "frames": self.frames, "config": self.base_config,
                              "source": self.source_options},
                             sort_keys=True, default=str)
            self.run_id = hashlib.sha1(key.encode()).hexdigest()[:12]


def _scalar_metrics(summary: dict) -> dict:
    return {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
            for k, v in summary.items() if k in METRICS and (v is None or isinstance(v, (int, float)))}


def _map_only(spec: RunSpec, map_path: Path) -> dict:
    """A recording without truth: map it, no scores."""
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    src = open_source(spec.recording, **spec.source_options)
    pipe = None
    done = 0
    try:
        pipe = Pipeline(spec.config, build_detectors(spec.detectors, spec.config))
        for frame in src:
            if spec.frames is not None and done >= spec.frames:
                break
            pipe.process(frame)
            done += 1
        pipe.export_map(map_path, {"recording": spec.recording})
    finally:
        if pipe is not None:
            pipe.close()
        src.close()
    return {"frames": done}


def _row_head(spec: RunSpec) -> dict[str, Any]:
    """The columns naming a run: its id, recording and parameters (as JSON and one column each)."""
    return {"run_id": spec.run_id, "recording": spec.recording,
            "params": json.dumps(spec.params, sort_keys=True, default=str),
            **{PARAM_PREFIX + k: v for k, v in spec.params.items()}}


def run_one(spec: RunSpec) -> dict:
    """Map and score one run; never raises: a failure is the row's ``error``."""
    from semmap_app.commands.eval import evaluate_recording, evaluate_with_truth

    row: dict[str, Any] = {**_row_head(spec),
                           "truth": spec.truth_file or ("simulator" if spec.recording.startswith("sim://") else None),
                           "host": socket.gethostname(), "status": "ok", "error": None}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="semmap-batch-") as tmp:
        map_path = Path(tmp) / "map.json"
        try:
            if spec.truth is not None:
                summary = evaluate_with_truth(spec.recording, spec.config, spec.detectors, spec.truth, spec.frames,
                                              map_path, source_options=spec.source_options)
            elif spec.recording.startswith("sim://"):
                summary = evaluate_recording(spec.recording, spec.config, spec.detectors, spec.frames, map_path,
                                             source_options=spec.source_options)
            else:
                summary = _map_only(spec, map_path)
            row.update(_scalar_metrics(summary))
            row["frames"] = int(summary.get("frames") or 0)
            row["_map"] = map_path.read_text(encoding="utf-8")
        except BaseException as exc:  # noqa: BLE001 - a failed run is a row, never a lost batch
            if isinstance(exc, KeyboardInterrupt):
                raise
            row.update(status="error", error=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - t0
    row["fps"] = row.get("frames", 0) / row["wall_s"] if row.get("frames") else None
    row["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    return row


# ---- Ray ------------------------------------------------------------------------------------------
def _ray():
    try:
        import ray
    except ImportError:
        raise SemmapError("semmap batch / sweep need Ray: pip install 'semmap[batch]'") from None
    return ray


# Ray's switch for a single-machine instance on the loopback address (its default on macOS and
# Windows); ray.init's own ``_node_ip_address="127.0.0.1"`` is turned back into the LAN address.
_RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _loopback_only(ray) -> None:
    """Make the local Ray instance about to start listen on 127.0.0.1 only (not on every
    interface): its processes inherit the variable, this one reads the constant it set."""
    os.environ[_RAY_LOOPBACK_ENV] = "0"
    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    if constants is not None and hasattr(constants, "ENABLE_RAY_CLUSTER"):
        constants.ENABLE_RAY_CLUSTER = False


def connect(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Join Ray: an existing session (reused as it is), the cluster at ``address`` (``auto`` or
    ``ray://host:10001``), or a new local one. True when this call started it (and should shut it down)."""
    ray = _ray()
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    try:
        if address:
            ray.init(address=address, **kw)
        else:
            _loopback_only(ray)
            ray.init(num_cpus=num_cpus, **kw)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise SemmapError(f"cannot start or reach Ray{f' at {address}' if address else ''}: {exc}") from None
    return True


@dataclass
class BatchResult:
    rows: list[dict]
    ran: int  # runs computed by this call
    skipped: int  # runs already finished in OUT
    out: Path


def _read_row(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # a half-written or broken row is run again


def run_batch(specs: list[RunSpec], out: Path, *, on_row: Callable[[dict, int, int], None] | None = None,
              redo: bool = False) -> BatchResult:
    """Run every spec not yet finished in ``out`` as a Ray task (Ray must be connected, see ``connect``)."""
    ray = _ray()
    out = Path(out)
    (out / "rows").mkdir(parents=True, exist_ok=True)
    (out / "maps").mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    todo = []
    for s in specs:
        prev = None if redo else _read_row(out / "rows" / f"{s.run_id}.json")
        if prev is not None and prev.get("status") == "ok":
            rows[s.run_id] = prev
        else:
            todo.append(s)
    skipped = len(rows)
    # One CPU a run: the pipeline is mostly one busy thread; max_retries=0 so a crash is a row at once.
    task = ray.remote(num_cpus=1, max_retries=0)(run_one)
    pending = {task.remote(s): s for s in todo}
    done = 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        ref = ready[0]
        s = pending.pop(ref)
        try:
            row = ray.get(ref)
        except Exception as exc:  # noqa: BLE001 - the worker died or the task could not run
            row = {**_row_head(s), "status": "error",
                   "error": f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else ''}",
                   "host": None, "wall_s": None, "fps": None, "frames": 0}
        map_text = row.pop("_map", None)
        if map_text is not None:
            (out / "maps" / f"{s.run_id}.json").write_text(map_text, encoding="utf-8")
            row["map"] = str(Path("maps") / f"{s.run_id}.json")
        from semmap_core.io_utils import atomic_write_text

        atomic_write_text(out / "rows" / f"{s.run_id}.json", json.dumps(row, indent=1, default=str))
        rows[s.run_id] = row
        done += 1
        if on_row is not None:
            on_row(row, done, len(todo))
    ordered = [rows[s.run_id] for s in specs]
    write_table(ordered, out)
    return BatchResult(ordered, done, skipped, out)


# ---- outputs --------------------------------------------------------------------------------------
def table(rows: list[dict]):
    import pandas as pd

    df = pd.DataFrame(rows)
    front = ["run_id", "recording", "params"] + sorted(c for c in df.columns if c.startswith(PARAM_PREFIX)) + \
        ["status", "error"] + [m for m in METRICS if m in df.columns] + \
        [c for c in ("frames", "fps", "wall_s", "host", "truth", "map", "finished") if c in df.columns]
    return df[front + [c for c in df.columns if c not in front]]


def write_table(rows: list[dict], out: Path) -> None:
    df = table(rows)
    df.to_csv(out / "results.csv", index=False)
    # Parameter columns can mix types across sweeps (1 and "auto"): Parquet wants one type a column.
    pq = df.copy()
    for c in pq.columns:
        if pq[c].dtype == object and len({type(v) for v in pq[c].dropna()}) > 1:
            pq[c] = pq[c].map(lambda v: None if v is None else str(v))
    pq.to_parquet(out / "results.parquet", index=False)


def write_plots(rows: list[dict], out: Path) -> list[Path]:
    """One PNG per (metric, swept parameter): the metric's mean over the other parameters against
    the parameter's values, a line per recording."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = table(rows)
    ok = df[df["status"] == "ok"]
    params = [c for c in df.columns if c.startswith(PARAM_PREFIX) and df[c].nunique(dropna=True) > 1]
    written = []
    (out / "plots").mkdir(exist_ok=True)
    for p in params:
        values = list(dict.fromkeys(df[p].dropna().tolist()))
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        values = sorted(values) if numeric else values
        for m in PLOTTED:
            if m not in ok.columns or ok[m].dropna().empty:
                continue
            fig, ax = plt.subplots(figsize=(6, 4))
            for rec, grp in ok.groupby("recording"):
                ys = [grp[grp[p] == v][m].astype(float).mean() for v in values]
                xs = values if numeric else list(range(len(values)))
                ax.plot(xs, ys, marker="o", label=_short(rec))
            if not numeric:
                ax.set_xticks(range(len(values)), [str(v) for v in values])
            name = p[len(PARAM_PREFIX):]
            ax.set_xlabel(name)
            ax.set_ylabel(m)
            ax.set_title(f"{m} vs {name}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            path = out / "plots" / f"{m}_vs_{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}.png"
            fig.tight_layout()
            fig.savefig(path, dpi=100)
            plt.close(fig)
            written.append(path)
    return written


def _short(recording: str, width: int = 40) -> str:
    return recording if len(recording) <= width else "…" + recording[-(width - 1):]


# ---- Tune ------------------------------------------------------------------------------------------
_SPACE = re.compile(r"^(uniform|loguniform|randint|choice)\((.*)\)$")


def parse_space(text: str):
    """``a.b=uniform(0.3,0.9)`` / ``loguniform`` / ``randint(lo,hi)`` / ``choice(v1,v2)`` / ``v1,v2`` (grid)
    -> (name, Tune search space)."""
    from ray import tune

    if "=" not in text:
        raise SemmapError(f"--param {text!r}: expected NAME=uniform(LO,HI), loguniform(LO,HI), randint(LO,HI), "
                          "choice(V1,V2,...) or V1,V2,... (a grid)")
    name, spec = (s.strip() for s in text.split("=", 1))
    m = _SPACE.match(spec)
    if m is None:
        return name, tune.grid_search(parse_sweep(text)[1])
    kind, args = m.group(1), [parse_value(a) for a in m.group(2).split(",") if a.strip()]
    if kind == "choice":
        return name, tune.choice(args)
    if len(args) != 2 or not all(isinstance(a, (int, float)) for a in args):
        raise SemmapError(f"--param {text!r}: {kind} takes two numbers")
    return name, {"uniform": tune.uniform, "loguniform": tune.loguniform, "randint": tune.randint}[kind](*args)


def _mean(values: list) -> float | None:
    vals = [float(v) for v in values if isinstance(v, (int, float)) and not math.isnan(float(v))]
    return sum(vals) / len(vals) if vals else None


def tune_objective(params: dict, *, base: PipelineConfig, recordings: list[tuple[str, Any, str | None]],
                   detectors: dict[str, str], frames: int | None) -> dict:
    """Mean F1 / precision / recall of one parameter set over the recordings (each with its truth)."""
    cfg = apply_params(base, params)
    rows = [run_one(RunSpec(uri, params, cfg, detectors[uri], truth, tfile, frames)) for uri, truth, tfile in recordings]
    errors = [r["error"] for r in rows if r["status"] != "ok"]
    if errors:
        raise SemmapError("; ".join(errors))
    return {m: _mean([r.get(m) for r in rows]) for m in ("f1", "precision", "recall", "position_error_m")}


def run_sweep(space: dict, *, base: PipelineConfig, recordings: list[tuple[str, Any, str | None]],
              detectors: dict[str, str], frames: int | None, samples: int, out: Path, name: str = "semmap-sweep"):
    """Ray Tune over ``space`` for the best mean F1; returns the ResultGrid."""
    from ray import tune

    def trainable(config: dict) -> None:
        tune.report(tune_objective(config, base=base, recordings=recordings, detectors=detectors, frames=frames))

    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": 1}),
        param_space=space,
        tune_config=tune.TuneConfig(metric="f1", mode="max", num_samples=samples),
        run_config=tune.RunConfig(name=name, storage_path=str(Path(out).resolve() / "tune"), verbose=0),
    )
    return tuner.fit()
