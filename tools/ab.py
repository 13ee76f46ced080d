"""A/B runs of mapping configurations on the same frames and the same detector boxes.

The real recording's detections (YOLOX + motion) and each simulated seed's (sim + sim-motion) are
computed once, then every variant maps them: the difference between variants is the mapping alone.

    python tools/ab.py --real ../shared/data/7scenes-redkitchen --sim-seeds 1,2,3 --sim-frames 300 \
        --variant paper=@paper --variant noring=segmentation.context_margin=0
    python tools/ab.py --real ... --sim-seeds ... --steps --markdown docs/steps.md   # the step audit

A variant is ``name=key=value,key=value`` (values parsed as JSON, else kept as text); ``@paper`` stands
for every switch of ``PAPER_STEPS_ONLY`` (``semmap_app.benchmarks.mapping``). ``--steps`` runs, for each
step of ``STEPS`` there, the default with that step off (or, for a step off by default, with it on)
and the paper's steps with that step on.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from semmap_app.benchmarks import fmt
from semmap_app.benchmarks.mapping import PAPER_STEPS_ONLY, STEPS
from semmap_app.param_store import value_at
from semmap_core.config import PipelineConfig

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
MODEL = SHARED / "models/yolox-nano/yolox_nano.onnx"


def parse_variant(text: str) -> tuple[str, dict]:
    name, _, rest = text.partition("=")
    changes: dict = {}
    for part in filter(None, rest.split(",")):
        if part == "@paper":
            changes.update(PAPER_STEPS_ONLY)
            continue
        key, _, raw = part.partition("=")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        changes[key] = value
    return name, changes


def config_of(changes: dict, base: PipelineConfig | None = None) -> PipelineConfig:
    cfg = base or PipelineConfig()
    for k, v in changes.items():
        cfg = cfg.with_value(k, v)
    return cfg


def load_real(path: str, frames: int | None, detectors: str = "yolox,motion"):
    """Frames and raw per-detector boxes of a real recording (computed once)."""
    from semmap_core.detectors import build_detectors
    from semmap_core.recording import open_source

    cfg = PipelineConfig().with_value("detectors.yolox.model", str(MODEL))
    dets = build_detectors(detectors, cfg)
    src = open_source(path)
    out = []
    for f in src:
        out.append((f, {d.name: d.detect(f) for d in dets}))
        if frames and len(out) >= frames:
            break
    src.close()
    for d in dets:
        d.close()
    return out


def load_sim(seed: int, frames: int, extra: str = "", detectors: str = "sim,sim-motion"):
    from semmap_core.detectors import build_detectors
    from semmap_core.recording import open_source

    cfg = PipelineConfig()
    dets = build_detectors(detectors, cfg)
    src = open_source(f"sim://office?seed={seed}&frames={frames}{extra}")
    out = [(f, {d.name: d.detect(f) for d in dets}) for f in src]
    src.close()
    for d in dets:
        d.close()
    return out


def map_real(data, cfg: PipelineConfig, truth) -> dict:
    from semmap_core.pipeline import Pipeline
    from semmap_core.truth import score_against_truth

    pipe = Pipeline(cfg, None)
    for f, d in data:
        pipe.process(f, d)
    out = score_against_truth(pipe.map.objects(), pipe.deleted, truth)
    pipe.close()
    return out


def map_sim(data, cfg: PipelineConfig) -> dict:
    from semmap_core.evaluation import Evaluator
    from semmap_core.pipeline import Pipeline

    pipe = Pipeline(cfg, None)
    ev = Evaluator()
    for f, d in data:
        ev.add(pipe.process(f, d))
    pipe.close()
    return ev.summary()


REAL_KEYS = ("precision", "recall", "position_error_m", "duplicates", "churn", "dynamic_left")
SIM_KEYS = ("precision", "recall", "position_error_m", "ghosts", "static_lost", "duplicates")


def run(args) -> dict:
    variants = [("default", {})] + [parse_variant(v) for v in args.variant]
    if args.steps:
        paper = dict(PAPER_STEPS_ONLY)
        variants = [("default", {}), ("paper", paper)]
        for step, (key, off, on) in STEPS.items():
            if value_at(PipelineConfig(), key) == on:
                variants.append((f"-{step}", {key: off}))  # on by default: the default without it
            else:
                variants.append((f"+{step}", {key: on}))  # off by default: the default with it
            variants.append((f"paper+{step}", {**paper, key: on}))
    results: dict = {name: {"real": None, "sim": []} for name, _ in variants}
    configs = {name: config_of(ch) for name, ch in variants}
    if args.real:
        from semmap_core.truth import load_truth

        truth = load_truth(args.truth or Path(args.real) / "truth.json")
        t0 = time.time()
        data = load_real(args.real, args.real_frames)
        print(f"real: {len(data)} frames detected in {time.time() - t0:.0f} s", file=sys.stderr)
        for name, _ in variants:
            results[name]["real"] = map_real(data, configs[name], truth)
        del data
    for seed in args.sim_seeds:
        t0 = time.time()
        data = load_sim(seed, args.sim_frames, args.sim_extra)
        for name, _ in variants:
            s = map_sim(data, configs[name])
            s.pop("objects", None)
            s.pop("missed", None)
            s.pop("per_class", None)
            s["seed"] = seed
            results[name]["sim"].append(s)
        print(f"sim seed {seed}: {time.time() - t0:.0f} s", file=sys.stderr)
        del data
    return {"variants": {n: ch for n, ch in variants}, "results": results,
            "real": args.real, "sim_seeds": args.sim_seeds, "sim_frames": args.sim_frames}


def _fmt(v) -> str:
    return fmt(v, ".3f")


def table(doc: dict) -> str:
    rows = ["| variant | real P | real R | real pos m | real dup | churn | dyn left | sim P mean (min) | "
            "sim R mean (min) | sim pos m | sim ghosts | sim lost (out of view) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in doc["results"].items():
        real = r["real"] or {}
        sims = r["sim"]
        def agg(k, fn=np.mean):
            vals = [s[k] for s in sims if s.get(k) is not None]
            return float(fn(vals)) if vals else None
        sim_cells = [
            f"{_fmt(agg('precision'))} ({_fmt(agg('precision', np.min))})" if sims else "-",
            f"{_fmt(agg('recall'))} ({_fmt(agg('recall', np.min))})" if sims else "-",
            _fmt(agg("position_error_m")), _fmt(agg("ghosts", np.sum)),
            f"{_fmt(agg('static_lost', np.sum))} ({_fmt(agg('static_lost_out_of_view', np.sum))})" if sims else "-",
        ]
        rows.append("| " + " | ".join([name] + [_fmt(real.get(k)) for k in REAL_KEYS] + sim_cells) + " |")
    return "\n".join(rows)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", help="a real recording with a truth file")
    ap.add_argument("--truth", help="its truth file (default: truth.json in the recording folder)")
    ap.add_argument("--real-frames", type=int, default=None)
    ap.add_argument("--sim-seeds", type=lambda s: [int(x) for x in s.split(",") if x], default=[])
    ap.add_argument("--sim-frames", type=int, default=300)
    ap.add_argument("--sim-extra", default="", help="extra sim:// URI parameters, e.g. '&drift=1'")
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument("--steps", action="store_true", help="the step audit (tools/ab.py docstring)")
    ap.add_argument("--show", action="append", default=[], help="print the real map objects of this variant")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--markdown", help="write the table here")
    args = ap.parse_args(argv)
    doc = run(args)
    for name in args.show:
        real = doc["results"][name]["real"] or {}
        print(f"# {name}: real map objects")
        for o in real.get("objects", []):
            print(f'  {o["kind"]:15s} #{o["id"]:<4d} {o["class"]:14s} updates {o["updates"]:4d} '
                  f'truth {o["truth_id"]} err {o["error_m"] if o["error_m"] is None else round(o["error_m"], 3)}')
        print(f'  missed {real.get("missed_ids")}, churned {real.get("churned")}')
    text = table(doc)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1, default=float))
    if args.markdown:
        Path(args.markdown).write_text(text + "\n")


if __name__ == "__main__":
    main()
