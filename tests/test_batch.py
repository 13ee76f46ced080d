"""``semmap batch`` / ``semmap sweep`` on a real local Ray (one session for the module, 2 CPUs):
2 recordings x 3 parameter values give 6 rows, a bad recording's rows say why, a re-run skips the
finished rows; Ray Tune finds the better of two values. Short sim:// recordings keep it quick."""
from __future__ import annotations

import json

import pandas as pd
import pytest

ray = pytest.importorskip("ray")

from semmap_app import batch as b  # noqa: E402
from conftest import run_main  # noqa: E402

SIM = "sim://office?seed=1&frames=20&size=160x120"


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def semmap(monkeypatch, capsys, *args) -> tuple[int, str]:
    code, out, err = run_main(monkeypatch, capsys, args, columns=300)
    return code, " ".join((out + err).split())


def test_batch_writes_a_row_per_run_survives_a_bad_recording_and_resumes(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"not a bag at all")
    out = tmp_path / "out"
    args = ["batch", SIM, bad, "--sweep", "segmentation.voxel_size=0.03,0.05,0.1", "--out", out]
    code, text = semmap(monkeypatch, capsys, *args)
    assert code == 0 and "6 runs (6 run now, 0 finished before)" in text and "3 runs failed" in text
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 6 and len(pd.read_csv(out / "results.csv")) == 6
    assert sorted(df["param:segmentation.voxel_size"]) == [0.03, 0.03, 0.05, 0.05, 0.1, 0.1]
    good, failed = df[df.recording == SIM], df[df.recording == str(bad)]
    assert list(good.status) == ["ok"] * 3 and good.f1.notna().all() and (good.frames == 20).all()
    assert (good.fps > 0).all() and (good.wall_s > 0).all() and good.host.notna().all()
    assert list(failed.status) == ["error"] * 3
    assert all(str(bad) in e and "RecordingError" in e for e in failed.error)  # its row says why
    for _, row in good.iterrows():  # each map written, with the run's parameter in its config (it reached the run)
        m = json.loads((out / row["map"]).read_text())
        assert m["frames"] == 20 and m["config"]["segmentation"]["voxel_size"] == row["param:segmentation.voxel_size"]
    assert {p.name for p in (out / "plots").iterdir()} >= {"f1_vs_segmentation.voxel_size.png",
                                                           "recall_vs_segmentation.voxel_size.png"}
    finished = {r: json.loads((out / "rows" / f"{r}.json").read_text())["finished"] for r in good.run_id}

    code, text = semmap(monkeypatch, capsys, *args)  # again: only the failed runs run
    assert code == 0 and "6 runs (3 run now, 3 finished before)" in text
    df2 = pd.read_parquet(out / "results.parquet")
    assert len(df2) == 6 and list(df2.run_id) == list(df.run_id)
    assert {r: json.loads((out / "rows" / f"{r}.json").read_text())["finished"] for r in good.run_id} == finished


def test_a_bad_sweep_stops_before_any_run(tmp_path, monkeypatch, capsys):
    for sweep, words in (("segmentation.nope=1,2", "unknown config field 'segmentation.nope'"),
                         ("segmentation.voxel_size=-1", "segmentation.voxel_size = -1"),
                         ("voxel_size", "expected NAME=V1,V2")):
        code, text = semmap(monkeypatch, capsys, "batch", SIM, "--sweep", sweep, "--out", tmp_path / "o")
        assert code == 2 and words in text, text
    assert not (tmp_path / "o").exists()


def test_parameter_sets_are_the_product_of_the_sweeps():
    sweeps = [b.parse_sweep("tracking.min_hits=1,3"), b.parse_sweep("fusion.iou_threshold=0.3,0.5,0.7")]
    sets = b.parameter_sets(sweeps)
    assert len(sets) == 6 and {"tracking.min_hits": 3, "fusion.iou_threshold": 0.7} in sets
    assert b.parameter_sets([]) == [{}]
    assert b.parse_sweep("detectors.sim.model=calibrated,independent")[1] == ["calibrated", "independent"]


def test_sweep_finds_the_better_value_with_ray_tune(tmp_path, monkeypatch, capsys):
    out = tmp_path / "sweep"
    code, text = semmap(monkeypatch, capsys, "sweep", SIM, "--param", "segmentation.voxel_size=0.03,0.1",
                        "--samples", "1", "--out", out)
    assert code == 0, text
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 2 and trials.f1.notna().all()
    best = trials.loc[trials.f1.idxmax(), "config/segmentation.voxel_size"]
    from semmap_core.config import PipelineConfig

    assert PipelineConfig.load(out / "best.toml").segmentation.voxel_size == best
    assert f"best mean F1 {trials.f1.max():.3f}" in text


def test_batch_passes_the_robot_log_options(tmp_path, monkeypatch, capsys):
    gr = pytest.importorskip("gen_rosbags")
    log = gr.write(tmp_path / "two.bag", "ros1", gr.Log(extra=[("/camera/left/image_raw/compressed", "color")]))
    out = tmp_path / "out"
    code, text = semmap(monkeypatch, capsys, "batch", log, "--detectors", "motion", "--out", out)
    assert code == 0 and "--color-topic" in text and "1 runs failed" in text  # two colour topics: which one?
    code, text = semmap(monkeypatch, capsys, "batch", log, "--detectors", "motion", "--out", out,
                        "--color-topic", "/camera/left/image_raw/compressed")
    df = pd.read_csv(out / "results.csv")
    assert code == 0 and list(df.status) == ["ok"] and list(df.frames) == [6] and "f1" not in df  # no truth: no scores


def test_a_local_ray_started_by_connect_listens_on_loopback_only():
    """A fresh process (this module's session is already up): the instance connect() starts has
    its node on 127.0.0.1 and no Ray process of it listens on another address."""
    import shutil
    import subprocess
    import sys
    import textwrap

    if not (shutil.which("ss") and shutil.which("pgrep")):
        pytest.skip("needs ss and pgrep to list the listening sockets")
    code = textwrap.dedent("""
        import os, subprocess
        import ray
        from semmap_app.batch import connect
        assert connect(None, 1)
        print("node", ray.nodes()[0]["NodeManagerAddress"])
        out = subprocess.run(["ss", "-ltnp"], capture_output=True, text=True).stdout
        pids = set(subprocess.run(["pgrep", "-g", str(os.getpgrp())], capture_output=True, text=True).stdout.split())
        for line in out.splitlines()[1:]:
            if any(f"pid={p}," in line for p in pids):
                print("listen", line.split()[3].rsplit(":", 1)[0])
        ray.shutdown()
    """)
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("RAY_")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                         start_new_session=True)
    lines = res.stdout.split("\n")
    assert "node 127.0.0.1" in lines, res.stdout + res.stderr
    listens = {ln.split()[1] for ln in lines if ln.startswith("listen")}
    assert listens and listens <= {"127.0.0.1", "[::ffff:127.0.0.1]"}, listens
