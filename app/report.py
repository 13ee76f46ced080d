"""``semmap eval … --report DIR``: one self-contained ``index.html`` (plots inlined as base64
PNG, no server, no files beside it) with the summary table, precision / recall / F1 over
time, a per-class table, a top-down plot of the map's objects against the truth's
(matched, missed, false, duplicate in their own colours) and the stage timings.

``ReportCollector.on_frame(result)`` is handed every FrameResult of the evaluation run
(``evaluate_recording`` / ``evaluate_with_truth``'s ``on_frame``): it keeps the stage timings,
the last map, the level frame (``upright.Upright``: what the 3D view calls up, so
"top-down" is along the floor's normal, also on a recording whose world frame is tilted)
and, for a truth-file run, scores the map every ``every`` frames (``score_against_truth`` on
that frame's objects and the deletions so far). A simulated run's per-frame scores come from
the evaluator's summary (``per_frame``).
"""
from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any

import numpy as np

from semmap_core.results import FrameResult

# Colours of the top-down plot's kinds (also the legend).
KIND_COLORS = {"matched": "#2a9d3a", "missed": "#d62728", "false positive": "#ff7f0e",
               "duplicate": "#9467bd", "wrong class": "#8c564b", "not scored": "#bbbbbb"}


class ReportCollector:
    """What the report needs from the run, frame by frame (cheap: no copies of images)."""

    def __init__(self, truth=None, every: int = 10, known_up: str | None = None):
        from semmap_app.upright import Upright

        self.truth = truth  # semmap_core.truth.RecordingTruth, or None for a simulated run
        self.every = max(1, int(every))
        self.timings: dict[str, list[float]] = {}
        self.frames = 0
        self.scores: list[dict] = []  # truth-file runs: {"frame", "precision", "recall", "f1"}
        self.deleted: list = []
        self.objects: list = []  # the last frame's map objects (ObjectView)
        self.sim_truth = None  # the last simulated frame's truth
        self.upright = Upright(known_up)
        self.level: tuple[np.ndarray, np.ndarray] | None = None
        self._last_index = None

    def on_frame(self, result: FrameResult) -> None:
        self.frames += 1
        for k, v in result.timings_ms.items():
            self.timings.setdefault(k, []).append(float(v))
        self.deleted.extend(result.deleted)
        self.objects = result.objects
        self._last_index = int(result.frame.index)
        if result.frame.truth is not None:
            self.sim_truth = result.frame.truth
        got = self.upright.update(result)
        if got is not None:
            self.level = got
        if self.truth is not None and (self.frames - 1) % self.every == 0:
            self._score(result.frame.index)

    def _score(self, index: int) -> None:
        from semmap_core.truth import score_against_truth

        s = score_against_truth(self.objects, self.deleted, self.truth)
        self.scores.append({"frame": int(index), "precision": s["precision"], "recall": s["recall"], "f1": s["f1"]})

    def finish(self) -> None:
        """Score the last frame too (a truth-file run) so the curve ends where the summary is."""
        if self.truth is not None and self._last_index is not None and (
                not self.scores or self.scores[-1]["frame"] != self._last_index):
            self._score(self._last_index)


# ---- plots ---------------------------------------------------------------------------------------
def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(w: float = 7.0, h: float = 3.5):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(w, h))


def plot_scores(rows: list[dict]) -> str | None:
    if not rows:
        return None
    fig, ax = _figure()
    f = [r["frame"] for r in rows]
    for key, col in (("precision", "#1f77b4"), ("recall", "#d62728"), ("f1", "#2a9d3a")):
        ax.plot(f, [np.nan if r.get(key) is None else r[key] for r in rows], label=key, color=col, lw=1.5)
    ax.set_xlabel("frame")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("precision / recall / F1 over time")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return _png(fig)


def plot_timings(timings: dict[str, list[float]]) -> str | None:
    keys = [k for k in timings if k != "total" and timings[k]]
    if not keys:
        return None
    fig, ax = _figure(7.0, 0.4 * len(keys) + 1.2)
    med = [float(np.median(timings[k])) for k in keys]
    p95 = [float(np.percentile(timings[k], 95)) for k in keys]
    y = np.arange(len(keys))
    ax.barh(y, p95, color="#c6dbef", label="p95")
    ax.barh(y, med, color="#2171b5", label="median")
    ax.set_yticks(y, keys)
    ax.invert_yaxis()
    ax.set_xlabel("ms per frame")
    ax.set_title("stage timings")
    ax.legend(loc="lower right")
    return _png(fig)


def plot_top_down(items: list[dict], title: str) -> str | None:
    """``items``: {"xy": (2,), "kind", "label", "truth": bool}; map objects as squares, truth
    objects as circles, a line from a matched/duplicate map object to its truth."""
    if not items:
        return None
    fig, ax = _figure(6.5, 6.5)
    seen = set()
    for it in items:
        kind = it["kind"]
        marker = "o" if it["truth"] else "s"
        face = "none" if it["truth"] else KIND_COLORS[kind]
        name = f"{'truth' if it['truth'] else 'map'}: {kind}"
        ax.scatter([it["xy"][0]], [it["xy"][1]], marker=marker, s=90 if it["truth"] else 40,
                   facecolors=face, edgecolors=KIND_COLORS[kind], linewidths=1.6,
                   label=None if name in seen else name, zorder=3)
        seen.add(name)
        if it.get("to") is not None:
            ax.plot([it["xy"][0], it["to"][0]], [it["xy"][1], it["to"][1]], color=KIND_COLORS[kind], lw=0.8, zorder=2)
        ax.annotate(it["label"], it["xy"], fontsize=6, xytext=(3, 3), textcoords="offset points", color="#444")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    return _png(fig)


# ---- the page -----------------------------------------------------------------------------------
def _to_plane(collector: ReportCollector, points: np.ndarray) -> tuple[np.ndarray, str]:
    """Map-frame points -> top-down (x, y) in the level frame (floor plane), and what it is."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if collector.level is not None:
        R, t = collector.level
        return (pts @ R.T + t)[:, :2], "floor plane (level frame: the first camera at the origin, looking along +x)"
    return pts[:, :2], "world x-y (no floor found)"


def _top_down_items(summary: dict, collector: ReportCollector) -> tuple[list[dict], str]:
    objs = {int(o.id): o for o in collector.objects}
    kind_of = {int(o["id"]): o for o in summary.get("objects", [])}
    truth_pos: dict[Any, np.ndarray] = {}
    truth_cls: dict[Any, str] = {}
    if collector.truth is not None:
        for t in collector.truth.objects:
            truth_pos[t.id], truth_cls[t.id] = np.asarray(t.position, float), t.class_name
    elif collector.sim_truth is not None:
        from semmap_core.classes import class_name

        tr = collector.sim_truth
        for r, i in enumerate(tr.ids):
            if not tr.dynamic[r] and tr.alive[r]:
                truth_pos[int(i)], truth_cls[int(i)] = np.asarray(tr.centers[r], float), class_name(int(tr.class_ids[r]))
    matched_truth = {o["truth_id"] for o in summary.get("objects", []) if o["kind"] == "matched"}
    missed = {m["truth_id"] for m in summary.get("missed", [])}
    pts, meta = [], []
    for tid, p in truth_pos.items():
        kind = "matched" if tid in matched_truth else "missed" if tid in missed else "not scored"
        pts.append(p)
        meta.append({"kind": kind, "label": f"{truth_cls[tid]} {tid}", "truth": True})
    truth_n = len(pts)
    for oid, rep in kind_of.items():
        o = objs.get(oid)
        if o is None:
            continue
        pts.append(np.asarray(o.position, float))
        meta.append({"kind": rep["kind"], "label": f"#{oid}", "truth": False, "truth_id": rep.get("truth_id")})
    if not pts:
        return [], ""
    xy, plane = _to_plane(collector, np.array(pts))
    by_id = dict(zip(truth_pos.keys(), xy[:truth_n]))
    items = []
    for k, m in enumerate(meta):
        it = {"xy": xy[k], "kind": m["kind"], "label": m["label"], "truth": m["truth"]}
        if not m["truth"] and m.get("truth_id") is not None and m["kind"] in ("matched", "duplicate", "wrong class"):
            it["to"] = by_id.get(m["truth_id"])
        items.append(it)
    return items, plane


def _table(head: list[str], rows: list[list[Any]], cls: str) -> str:
    def cell(v):
        if v is None:
            return "n/a"
        if isinstance(v, float):
            return f"{v:.3f}"
        if isinstance(v, (list, tuple)):
            return ", ".join(map(str, v)) or "-"
        return str(v)

    out = [f'<table class="{cls}"><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr></thead><tbody>"]
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(cell(v))}</td>" for v in r) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def per_class_rows(summary: dict) -> list[list[Any]]:
    counts: dict[str, dict[str, int]] = {}
    kinds = ("matched", "duplicate", "false positive", "wrong class")
    for o in summary.get("objects", []):
        c = counts.setdefault(o["class"], dict.fromkeys((*kinds, "missed"), 0))
        c[o["kind"]] = c.get(o["kind"], 0) + 1
    for m in summary.get("missed", []):
        counts.setdefault(m["class"], dict.fromkeys((*kinds, "missed"), 0))["missed"] += 1
    rows = []
    for name in sorted(counts):
        c = counts[name]
        n_map = sum(c[k] for k in kinds)
        req = c["matched"] + c["missed"]
        p = c["matched"] / n_map if n_map else None
        r = c["matched"] / req if req else None
        rows.append([name, n_map, c["matched"], c["duplicate"], c["false positive"], c["wrong class"], c["missed"], p, r])
    return rows


def write_report(out_dir: str | Path, summary: dict, collector: ReportCollector, *, title: str,
                 keys: tuple[str, ...]) -> Path:
    """Write ``out_dir/index.html``; returns its path."""
    from semmap_core.io_utils import atomic_write_text

    collector.finish()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    per_frame = collector.scores or summary.get("per_frame") or []
    items, plane = _top_down_items(summary, collector)
    plots = {
        "scores": plot_scores(per_frame),
        "top_down": plot_top_down(items, f"map vs truth, top-down: {plane}"),
        "timings": plot_timings(collector.timings),
    }
    summary_rows = [[k, summary.get(k)] for k in keys if k in summary]
    timing_rows = [[k, float(np.mean(v)), float(np.median(v)), float(np.percentile(v, 95))]
                   for k, v in collector.timings.items() if v]
    parts = [f"<h1>{html.escape(title)}</h1>",
             f"<p>{collector.frames} frames. Per-frame scores: "
             f"{'the map scored against the truth file every %d frames' % collector.every if collector.truth is not None else 'the simulator evaluator'}.</p>",
             "<h2>Summary</h2>", _table(["metric", "value"], summary_rows, "summary")]

    def img(key: str, alt: str) -> str:
        if plots[key] is None:
            return f'<p class="empty">{html.escape(alt)}: nothing to plot</p>'
        return f'<img class="plot" id="{key}" alt="{html.escape(alt)}" src="data:image/png;base64,{plots[key]}">'

    parts += ["<h2>Precision, recall and F1 over time</h2>", img("scores", "precision/recall/F1 over time"),
              "<h2>Per class</h2>",
              _table(["class", "map objects", "matched", "duplicate", "false positive", "wrong class", "missed",
                      "precision", "recall"], per_class_rows(summary), "per-class"),
              "<h2>Top-down: map objects against truth</h2>",
              "<p>Circles: truth objects (filled outline green = matched, red = missed, grey = not scored); squares: "
              "map objects (green matched, purple duplicate, orange false positive, brown wrong class), a line to "
              "the truth object they belong to. Plane: " + html.escape(plane or "none") + ".</p>",
              img("top_down", "top-down map vs truth"),
              "<h2>Stage timings</h2>", img("timings", "stage timings"),
              _table(["stage", "mean ms", "median ms", "p95 ms"], timing_rows, "timings")]
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>" + html.escape(title) + "</title><style>"
            "body{font-family:sans-serif;margin:2em;max-width:60em}table{border-collapse:collapse;margin:1em 0}"
            "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#eee}"
            "td:first-child{text-align:left}img.plot{max-width:100%;display:block;margin:1em 0}"
            "</style></head><body>" + "".join(parts) + "</body></html>")
    path = out / "index.html"
    atomic_write_text(path, page)
    return path
