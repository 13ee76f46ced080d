"""Detector realism: the real detectors (YOLOX + motion) on a real recording with a truth file and
the simulated ones (``sim``, ``sim-motion``) on ``sim://office?seed=N``, measured by the same
definitions (``semmap_core.realism``) and printed side by side (real | sim | ratio).

    python -m semmap_app.benchmarks.realism REC --truth FILE [--sim-seeds 1,2,3] [--frames N] [--json OUT]
    semmap bench realism [--quick]       # the shared 7-Scenes kitchen vs sim seeds 1-3

The raw boxes of each detector are measured (before fusion): what a simulated detector imitates.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from semmap_app.benchmarks import Figure, fmt

AREA = "realism"
ROOT = Path(__file__).resolve().parents[2]
TABLE_CLASSES = ("chair", "cup", "dining table", "tv")
DEFAULT_SIZE = 0.3  # m, a truth object's extent when the file gives neither match_box nor visible_span
MOVING_SPEED = 0.05  # m/s: a simulated object faster than this is moving (motion boxes on it are no alarms)


def _real_truth_frame(truth):
    from semmap_core.realism import TruthFrame

    objs = truth.objects
    sizes = [o.match_box if o.match_box is not None else
             (o.visible_span if o.visible_span is not None else np.full(3, DEFAULT_SIZE)) for o in objs]
    return TruthFrame([o.id for o in objs], [o.class_name for o in objs],
                      np.array([o.position for o in objs]).reshape(-1, 3), np.array(sizes).reshape(-1, 3))


MIN_PART_SPAN = 0.05  # m, floor of a visible part's extent (a flat screen seen face-on has ~0 depth span)
PART_EVERY = 10  # the visible-part pre-pass looks at every 10th frame
PART_POINTS = 300  # points per object and frame kept for it


def sim_visible_parts(uri: str, frames: int | None) -> dict:
    """Per simulated object, the centre and span of its visible part over the run (every
    ``PART_EVERY``-th frame), relative to its own box centre: the sim's truth then means what a real
    truth file's does (``semmap_core.realism.visible_parts``). Reads the instance image."""
    from semmap_core.realism import visible_parts
    from semmap_core.recording import open_source

    src = open_source(uri, poses="recording")
    n = len(src) if frames is None else min(frames, len(src))
    offsets: dict = {}
    for i in range(0, n, PART_EVERY):
        f = src.frame(i)
        t, intr = f.truth, f.intrinsics
        inst, depth, T = t.instance, f.depth, t.world_from_camera
        for r in np.flatnonzero(t.alive & (t.pixels > 0)):
            oid = int(t.ids[r])
            pix = np.flatnonzero((inst.ravel() == oid) & (depth.ravel() > 0))
            if len(pix) < 2:
                continue
            pix = pix[:: max(1, len(pix) // PART_POINTS)]
            v, u = np.divmod(pix, inst.shape[1])
            z = depth.ravel()[pix].astype(float)
            pc = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=1)
            offsets.setdefault(oid, []).append(pc @ T[:3, :3].T + T[:3, 3] - t.centers[r])
    return visible_parts(offsets)


def sim_truth_frame(truth, seed: int = 0, parts: dict | None = None):
    """Truth objects of a simulated frame (``frame.truth``): alive objects; with ``parts``
    (``sim_visible_parts``) at the centre of their visible part with its span, as a real truth file
    gives them, else their full world boxes."""
    from semmap_core.classes import class_name
    from semmap_core.realism import TruthFrame

    rows = np.flatnonzero(truth.alive)
    centers, sizes = truth.centers[rows].copy(), truth.sizes[rows].copy()
    for k, r in enumerate(rows):
        part = (parts or {}).get(int(truth.ids[r]))
        if part is not None:
            centers[k] += part[0]
            sizes[k] = np.maximum(part[1], MIN_PART_SPAN)
    moving = truth.dynamic[rows] & (np.linalg.norm(truth.velocities[rows], axis=1) > MOVING_SPEED)
    return TruthFrame([(seed, int(truth.ids[r])) for r in rows], [class_name(int(truth.class_ids[r])) for r in rows],
                      centers, sizes, moving)


def _boxes(detections) -> list[tuple[np.ndarray, str]]:
    return [(d.box, d.class_name) for d in detections]


def measure(uri: str, detector_names: Sequence[str], truth_of, evaluated, frames: int | None, cfg,
            frame_offset: int = 0, rcfg=None) -> list:
    """FrameObservations of every frame of ``uri`` (up to ``frames``) for the named detectors.

    ``truth_of(frame) -> TruthFrame``; ``evaluated``: class names, or None = the frame's truth classes.
    A simulated frame's truth is projected with the true pose (the frame may report a drifted one).
    """
    from semmap_core.detectors import build_detectors
    from semmap_core.errors import RecordingError
    from semmap_core.geometry import finite_pose
    from semmap_core.realism import RealismConfig, observe_frame
    from semmap_core.recording import open_source

    rcfg = rcfg or RealismConfig(max_range=cfg.segmentation.max_range)
    src = open_source(uri, poses="recording")
    if not src.has_poses:
        raise RecordingError(uri, "has no poses: the realism measure needs the recording's own poses "
                                  "(truth positions are in their frame)")
    dets = build_detectors(list(detector_names), cfg)
    motion = [d.name for d in dets if "motion" in d.name]
    out = []
    try:
        for k, frame in enumerate(src):
            if frames is not None and k >= frames:
                break
            if not finite_pose(frame.world_from_camera):
                raise RecordingError(uri, "frame without a finite pose", frame=frame.index)
            truth = truth_of(frame)
            boxes = {d.name: _boxes(d.detect(frame)) for d in dets}
            ev = evaluated if evaluated is not None else sorted(set(truth.class_names))
            pose = frame.truth.world_from_camera if frame.truth is not None else frame.world_from_camera
            out.append(observe_frame(frame.index + frame_offset, truth, boxes, frame.depth,
                                     pose, frame.intrinsics, ev, motion, rcfg))
    finally:
        for d in dets:
            close = getattr(d, "close", None)
            if close:
                close()
    return out


def _config(model: str | None, overrides: Sequence[str] = ()):
    """The default config with the YOLOX model and ``key=value`` overrides (values parsed as JSON
    when they parse, else strings: ``detectors.sim.model=independent``)."""
    from semmap_core.config import PipelineConfig
    from semmap_core.errors import ConfigError

    cfg = PipelineConfig()
    if model:
        cfg = cfg.with_value("detectors.yolox.model", str(model))
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        cfg = cfg.with_value(key.strip(), value)
    return cfg


def realism(rec: str, truth_path: str, seeds: Sequence[int] = (1, 2, 3), frames: int | None = None,
            model: str | None = None, sim_scene: str = "office", overrides: Sequence[str] = ()) -> dict:
    """Real and simulated stats dicts (``semmap_core.realism.summarize``) and the sim per seed."""
    from semmap_core.realism import RealismConfig, summarize
    from semmap_core.truth import load_truth

    truth = load_truth(truth_path)  # a missing or bad file raises TruthFileError naming it
    cfg = _config(model, overrides)
    rcfg = RealismConfig(max_range=cfg.segmentation.max_range)
    tf = _real_truth_frame(truth)
    real_obs = measure(rec, ["yolox", "motion"], lambda f: tf, list(truth.evaluated_classes), frames, cfg, rcfg=rcfg)
    real = summarize(real_obs, "yolox", list(truth.evaluated_classes),
                     "motion" if truth.static_scene else None, rcfg)
    sim_obs, per_seed = [], {}
    for k, seed in enumerate(seeds):
        uri = f"sim://{sim_scene}?seed={seed}"
        # Offsets keep runs and false-box chains of different seeds apart when pooled.
        parts = sim_visible_parts(uri, frames)
        obs = measure(uri, ["sim", "sim-motion"], lambda f, s=seed, p=parts: sim_truth_frame(f.truth, s, p), None,
                      frames, cfg, frame_offset=k * 1_000_000, rcfg=rcfg)
        classes = sorted({c for o in obs for c in o.class_names})
        per_seed[str(seed)] = summarize(obs, "sim", classes, "sim-motion", rcfg)
        sim_obs += obs
    classes = sorted({c for o in sim_obs for c in o.class_names})
    sim = summarize(sim_obs, "sim", classes, "sim-motion", rcfg) if sim_obs else None
    return {"real": real, "sim": sim, "sim_per_seed": per_seed,
            "recording": str(rec), "truth": str(truth_path), "sim_uris": [f"sim://{sim_scene}?seed={s}" for s in seeds],
            "frames": frames, "definitions": "semmap_core/realism.py docstring",
            "realism_config": rcfg.__dict__, "overrides": list(overrides),
            "yolox": cfg.detectors.yolox.model_dump(), "motion": cfg.detectors.motion.model_dump(),
            "sim_detector": cfg.detectors.sim.model_dump(),
            "sim_motion_detector": cfg.detectors.sim_motion.model_dump()}


# ---- the side-by-side table -------------------------------------------------------------------

def _ratio(a, b):
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or a == 0:
        return None
    return b / a


def rows(result: dict, classes: Sequence[str] = TABLE_CLASSES) -> list[tuple[str, str, object, object, object]]:
    """(class, figure, real, sim, sim / real) rows of the comparison."""
    real, sim = result["real"], result["sim"] or {}
    out = []
    keys = ("visible_frames", "detection_rate", "miss_run_mean", "miss_run_median", "miss_run_p90", "miss_run_max",
            "hit_run_mean")
    for c in classes:
        rc, sc = real["per_class"].get(c, {}), sim.get("per_class", {}).get(c, {})
        for k in keys:
            out.append((c, k, rc.get(k), sc.get(k), _ratio(rc.get(k), sc.get(k))))
        rf, sf = real["false_boxes_per_frame"].get(c), sim.get("false_boxes_per_frame", {}).get(c)
        out.append((c, "false_boxes_per_frame", rf, sf, _ratio(rf, sf)))
    # Over the table's classes only: the two sides evaluate different class sets.
    rn, sn = real.get("false_boxes_not_confusion_by_class", {}), sim.get("false_boxes_not_confusion_by_class", {})
    rf = sum(rn.get(c) or 0.0 for c in classes) if rn else None
    sf = sum(sn.get(c) or 0.0 for c in classes) if sn else None
    out.append((f"{len(classes)} classes", "false_boxes_not_confusion_per_frame", rf, sf, _ratio(rf, sf)))
    for k in ("mean", "median", "max", "chains"):
        a, b = real["false_box_persistence_frames"][k], sim.get("false_box_persistence_frames", {}).get(k)
        out.append(("all", f"false_box_persistence_{k}", a, b, _ratio(a, b)))
    ro, so = real.get("other_class_boxes_per_frame"), sim.get("other_class_boxes_per_frame")
    a, b = (sum(ro.values()) if ro is not None else None), (sum(so.values()) if so is not None else None)
    out.append(("other", "other_class_boxes_per_frame", a, b, _ratio(a, b)))
    for k in ("mean", "max"):
        a = (real.get("other_class_box_persistence_frames") or {}).get(k)
        b = (sim.get("other_class_box_persistence_frames") or {}).get(k)
        out.append(("other", f"other_class_box_persistence_{k}", a, b, _ratio(a, b)))
    rm, sm = real.get("motion_false_alarms") or {}, sim.get("motion_false_alarms") or {}
    for k in ("per_frame", "frames_with_any", "median_depth_m"):
        out.append(("motion", k, rm.get(k), sm.get(k), _ratio(rm.get(k), sm.get(k))))
    return out


def _fmt(v) -> str:
    return fmt(v, ".3g")


def format_table(result: dict, classes: Sequence[str] = TABLE_CLASSES) -> str:
    lines = [f"{'class':<13} {'figure':<38} {'real':>9} {'sim':>9} {'sim/real':>9}"]
    for c, k, a, b, r in rows(result, classes):
        lines.append(f"{c:<13} {k:<38} {_fmt(a):>9} {_fmt(b):>9} {_fmt(r):>9}")
    for side in ("real", "sim"):
        s = result[side]
        if s:
            top = ", ".join(f"{k} {v}" for k, v in list(s["confusions"].items())[:8]) or "none"
            lines.append(f"confusions {side}: {top}")
    for side in ("real", "sim"):
        s = result[side]
        if s:
            for c in classes:
                pc = s["per_class"].get(c)
                if pc:
                    bins = " ".join(f"[{lo:g},{hi:g}):{_fmt(r)}/{n}" for lo, hi, r, n in pc["rate_by_pixels"] if n)
                    lines.append(f"rate by projected px² {side} {c}: {bins}")
    return "\n".join(lines)


def markdown(result: dict, command: str) -> str:
    """The comparison as a Markdown section: the command, the table, confusions, per object, rate by size."""
    out = [f"```\n{command}\n```", "", "| class | figure | real | sim | sim/real |", "|---|---|---|---|---|"]
    out += [f"| {c} | {k} | {_fmt(a)} | {_fmt(b)} | {_fmt(r)} |" for c, k, a, b, r in rows(result)]
    for side in ("real", "sim"):
        s = result[side]
        if not s:
            continue
        out += ["", f"**{side}** ({s['source']}, {s['frames']} frames): confusions "
                + (", ".join(f"{k} {v}" for k, v in s["confusions"].items()) or "none")
                + f"; motion false alarms depth p10-p90 "
                + f"{_fmt((s.get('motion_false_alarms') or {}).get('depth_p10_m'))}-"
                + f"{_fmt((s.get('motion_false_alarms') or {}).get('depth_p90_m'))} m", ""]
        out += ["other-class boxes per frame: " + (", ".join(f"{k} {_fmt(v)}" for k, v in
                                                          list(s.get("other_class_boxes_per_frame", {}).items())[:10])
                                                 or "none"), ""]
        if side == "sim":
            seeds = []
            for seed, st in result.get("sim_per_seed", {}).items():
                rates = " / ".join(_fmt(st["per_class"].get(c, {}).get("detection_rate")) for c in TABLE_CLASSES)
                seeds.append(f"seed {seed} {rates}; {_fmt((st.get('motion_false_alarms') or {}).get('per_frame'))}")
            out.append("per seed (detection rate " + " / ".join(TABLE_CLASSES) + "; motion alarms per frame): "
                       + "; ".join(seeds))
            out.append("")
        if side == "real":
            out.append("per object: " + "; ".join(
                f"{k} ({v['class']}) {v['visible_frames']} visible, rate {_fmt(v['detection_rate'])}, "
                f"longest miss run {v['miss_run_max']}" for k, v in s["per_object"].items()))
            out.append("")
        for c in TABLE_CLASSES:
            pc = s["per_class"].get(c)
            if pc and pc["visible_frames"]:
                px = " ".join(f"[{lo:g},{hi:g}) {_fmt(r)}/{n}" for lo, hi, r, n in pc["rate_by_pixels"] if n)
                tr = " ".join(f"[{lo:g},{min(hi, 1):g}) {_fmt(r)}/{n}"
                              for lo, hi, r, n in pc["rate_by_truncation"] if n)
                out.append(f"- {c}: rate by projected px² (rate/visible frames) {px}; by truncation {tr}")
    return "\n".join(out) + "\n"


# ---- bench area ----------------------------------------------------------------------------------

def _shared() -> Path | None:
    p = Path(os.environ.get("SEMMAP_SHARED", ROOT.parent / "shared"))
    return p if p.is_dir() else None


def run(quick: bool, frames: int | None = None) -> list[Figure]:
    """``frames``: the first N frames of each recording (default: all; quick: 15)."""
    shared = _shared()
    if shared is None:
        return [Figure(AREA, "skipped", 0, "", "shared data folder not found (set SEMMAP_SHARED)")]
    rec = shared / "data" / "7scenes-redkitchen"
    model = shared / "models" / "yolox-nano" / "yolox_nano.onnx"
    res = realism(str(rec), str(rec / "truth.json"), seeds=(1,) if quick else (1, 2, 3),
                  frames=frames or (15 if quick else None), model=str(model) if model.is_file() else None)
    note = f"{rec.name} frames 0-{res['real']['frames'] - 1} vs {', '.join(res['sim_uris'])}"
    figs = []
    for c, k, a, b, r in rows(res):
        if a is None or b is None:
            continue
        figs.append(Figure(AREA, f"{c} {k} real", float(a), "", note))
        figs.append(Figure(AREA, f"{c} {k} sim", float(b), "", "simulated detectors, default config"))
        if r is not None:
            figs.append(Figure(AREA, f"{c} {k} sim/real", float(r), "x", ""))
    return figs or [Figure(AREA, "frames measured", float(res["real"]["frames"]), "frames", note)]


def main(argv: Sequence[str] | None = None) -> int:
    from semmap_core.errors import SemmapError

    ap = argparse.ArgumentParser(prog="python -m semmap_app.benchmarks.realism", description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", help="real recording with poses (e.g. ../shared/data/7scenes-redkitchen)")
    ap.add_argument("--truth", required=True, help="semmap-truth file of the recording")
    ap.add_argument("--sim-seeds", default="1,2,3", help="comma-separated seeds of sim://office (default 1,2,3)")
    ap.add_argument("--frames", type=int, default=None, help="first N frames of each recording (default: all)")
    ap.add_argument("--model", default=None, help="YOLOX ONNX model (default: the config's / the user cache)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for both sides, repeatable (e.g. detectors.sim.model=independent)")
    ap.add_argument("--json", default=None, help="also write the stats dicts to this JSON file")
    ap.add_argument("--markdown", default=None, help="also write the comparison as Markdown (command included)")
    a = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in a.sim_seeds.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--sim-seeds must be comma-separated integers, got {a.sim_seeds!r}")
    try:
        res = realism(a.recording, a.truth, seeds, a.frames, a.model, overrides=a.overrides)
    except SemmapError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=float))
    if a.markdown:
        cmd = "python -m semmap_app.benchmarks.realism " + " ".join(argv if argv is not None else sys.argv[1:])
        Path(a.markdown).write_text(markdown(res, cmd))
    return 0


if __name__ == "__main__":
    sys.exit(main())
