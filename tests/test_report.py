"""``semmap eval … --report DIR`` (issue 34): a self-contained index.html with the summary, the
scores over time, a per-class table, the top-down map-vs-truth plot and the stage timings,
for a simulated run and for the shared kitchen with its truth file; opened in headless
Chromium, every plot loads with a nonzero size."""
from __future__ import annotations

import base64
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import CHROMIUM, CHROMIUM_ARGS
from semmap_app.cli import cli

KITCHEN = "data/7scenes-redkitchen"
MODEL = "models/yolox-nano/yolox_nano.onnx"
PLOTS = ("scores", "top_down", "timings")


def _eval(*args) -> str:
    res = CliRunner().invoke(cli, ["eval", *map(str, args)])
    assert res.exit_code == 0, f"{res.output}\n{res.exception!r}"
    return res.output


def _pngs(page: str) -> dict[str, bytes]:
    return {k: base64.b64decode(b) for k, b in re.findall(r'id="(\w+)" alt="[^"]*" src="data:image/png;base64,([^"]+)"', page)}


@pytest.fixture(scope="module")
def reports(tmp_path_factory, shared) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("reports")
    _eval("sim://office?seed=3&frames=90", "--report", out / "sim", "--json", out / "sim.json")
    _eval(shared / KITCHEN, "--truth", shared / KITCHEN / "truth.json", "--model", shared / MODEL, "--frames", 40,
          "--report", out / "kitchen", "--report-every", 10, "--json", out / "kitchen.json")
    return {"sim": out / "sim" / "index.html", "kitchen": out / "kitchen" / "index.html"}


@pytest.mark.parametrize("which", ["sim", "kitchen"])
def test_the_report_is_one_self_contained_page_with_its_plots_and_tables(reports, which):
    page = reports[which].read_text()
    assert not re.search(r'(src|href)="(?!data:)', page)  # nothing to fetch: no server, no files beside it
    pngs = _pngs(page)
    assert set(pngs) == set(PLOTS)
    for key, png in pngs.items():
        assert png.startswith(b"\x89PNG") and len(png) > 5000, key
    for cls in ("summary", "per-class", "timings"):
        assert f'<table class="{cls}">' in page
    assert "precision" in page and "recall" in page
    # The summary's numbers are the evaluation's.
    f1 = re.search(r"<td>f1</td><td>([0-9.]+)</td>", page)
    assert f1 and 0.0 <= float(f1.group(1)) <= 1.0
    metrics = json.loads((reports[which].parent.parent / f"{which}.json").read_text())  # eval --json, same run
    for key in ("precision", "recall", "f1"):
        assert f"<td>{key}</td><td>{metrics[key]:.3f}</td>" in page, (key, metrics[key])


def test_the_kitchen_page_says_how_it_was_scored_and_plotted(reports):
    page = reports["kitchen"].read_text()
    assert "every 10 frames" in page
    assert "floor plane" in page  # top-down along the floor's normal, not a tilted world axis


def test_a_truth_file_run_is_scored_every_n_frames_and_drawn_in_the_level_frame():
    from semmap_app.report import ReportCollector, _top_down_items
    from semmap_core.classes import class_id
    from semmap_core.truth import RecordingTruth, TruthObject, score_against_truth
    from test_app_logger import _obj, _result

    # A world frame tilted 30 deg about x (truth and map in it): the floor's normal says so.
    a = np.radians(30.0)
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    chair_at, cup_at = np.array([1.0, 2.0, 0.5]), np.array([3.0, 0.0, 0.8])
    truth = RecordingTruth("t.json", (TruthObject("chair-1", "chair", class_id("chair"), tilt @ chair_at),
                                      TruthObject("cup-1", "cup", class_id("cup"), tilt @ cup_at)),
                           ("chair", "cup"), True)
    c = ReportCollector(truth, every=10)
    for i in range(25):
        r = _result(0)
        r.frame = dataclasses.replace(r.frame, index=i, timestamp=i / 30.0)
        pose = np.eye(4)
        pose[:3, :3] = tilt @ np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
        pose[:3, 3] = tilt @ np.array([0.0, 0.0, 1.5])
        r.frame.world_from_camera = pose
        down = pose[:3, :3].T @ (tilt @ np.array([0.0, 0.0, -1.0]))
        r.floor = (down, float(down @ (pose[:3, :3].T @ -pose[:3, 3])))
        chair = _obj(4, "chair")
        chair.position = tilt @ chair_at
        r.objects = [chair] if i >= 12 else []
        r.deleted = []
        c.on_frame(r)
    c.finish()
    assert [s["frame"] for s in c.scores] == [0, 10, 20, 24]
    assert [s["recall"] for s in c.scores] == [0.0, 0.0, 0.5, 0.5]
    # The top-down plot: the map chair on its truth (both in the tilted world), the cup missed,
    # at their level coordinates (the floor plane), not the world's x-y.
    items, plane = _top_down_items(score_against_truth(c.objects, [], truth), c)
    assert "floor plane" in plane
    R, t = c.level
    kinds = {(it["truth"], it["kind"]): it for it in items}
    assert set(kinds) == {(True, "matched"), (True, "missed"), (False, "matched")}
    assert kinds[(False, "matched")]["xy"] == pytest.approx((R @ (tilt @ chair_at) + t)[:2])
    assert kinds[(True, "missed")]["xy"] == pytest.approx((R @ (tilt @ cup_at) + t)[:2])
    assert kinds[(False, "matched")]["to"] == pytest.approx(kinds[(True, "matched")]["xy"])


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (apt-get install chromium)")
@pytest.mark.parametrize("which", ["sim", "kitchen"])
def test_the_report_opens_in_headless_chromium_with_every_plot_loaded(reports, which):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            page.goto(reports[which].as_uri())  # file://: no server
            page.wait_for_load_state("load", timeout=30000)
            sizes = page.eval_on_selector_all(
                "img.plot", "els => els.map(e => [e.id, e.complete, e.naturalWidth, e.naturalHeight])")
            assert sorted(s[0] for s in sizes) == sorted(PLOTS)
            for key, complete, w, h in sizes:
                assert complete and w > 100 and h > 100, (key, w, h)
            for cls in ("summary", "per-class", "timings"):
                assert page.locator(f"table.{cls} tbody tr").count() > 0, cls
        finally:
            browser.close()
