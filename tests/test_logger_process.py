"""The Rerun logging of file-only runs in a child process (``semmap_app.logger_process``): the
.rrd it writes holds what the in-process logger writes, stays valid when the run is interrupted
(Ctrl-C to the process group, an exception in the pipeline, the parent killed), and a child
that fails is a clear error naming the file, not a hang."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from semmap_app import logger_process as LP
from semmap_app import rerun_logger as L
from semmap_app.session import RunOptions, execute
from semmap_core.errors import SemmapError
from test_app_logger import at_frame, read_rrd, texts, verify

SIM = "sim://office?size=96x72&frames={n}"


@pytest.fixture(autouse=True)
def _strict():
    rr.set_strict_mode(True)
    yield


def _shape(rows: dict) -> Counter:
    """(entity, frame, component names) of every row: what is logged where, not the values."""
    return Counter((e, f, tuple(sorted(c))) for e, rs in rows.items() for f, c in rs)


def test_child_process_rrd_holds_what_the_in_process_logger_writes(tmp_path):
    rrds = {}
    for child in (True, False):
        rrd = tmp_path / f"{'child' if child else 'inproc'}.rrd"
        out = execute(RunOptions(SIM.format(n=24), save=rrd, quiet=True, logger_process=child))
        assert isinstance(out.viewer, LP.LoggerProcess) == child
        if child:
            assert out.viewer.child_frames == 24 and out.viewer.child_cpu_s > 0
        verify(rrd)
        rrds[child] = read_rrd(rrd)
    child, inproc = rrds[True], rrds[False]
    assert set(child) == set(inproc)
    assert _shape(child) == _shape(inproc)
    frames = sorted({f for f, _ in child[L.OBJECTS] if f is not None})
    assert frames == list(range(24))
    # The parent applies the image stride (default 4) and sends no images for the frames it leaves
    # out; the child logs what it gets: the same frames as the in-process logger's own stride.
    assert sorted({f for f, _ in child[L.DEPTH]}) == list(range(0, 24, 4))
    assert len(at_frame(child, L.OBJECTS, "Boxes3D:labels", 23)) >= 3  # a map to compare
    for f in (0, 23):  # same map, same detections (the simulated run is deterministic)
        for entity, comp in ((L.OBJECTS, "Boxes3D:labels"), (L.FUSED, "Boxes2D:labels"),
                             (L.CHOSEN, "Points3D:positions"), (L.CAMERA, "Transform3D:translation")):
            a, b = at_frame(child, entity, comp, f), at_frame(inproc, entity, comp, f)
            assert (np.array_equal(np.asarray(a), np.asarray(b)) if comp.endswith(("positions", "translation"))
                    else a == b), (entity, f)
    assert texts(child, L.EVENTS) == texts(inproc, L.EVENTS)


def test_an_exception_in_the_pipeline_leaves_a_valid_rrd(tmp_path, monkeypatch):
    from semmap_core.pipeline import Pipeline

    process = Pipeline.process

    def failing(self, frame, *a, **k):
        if frame.index == 6:
            raise SemmapError("stage exploded on frame 6")
        return process(self, frame, *a, **k)

    monkeypatch.setattr(Pipeline, "process", failing)
    rrd = tmp_path / "fail.rrd"
    with pytest.raises(SemmapError, match="frame 6"):
        execute(RunOptions(SIM.format(n=40), save=rrd, quiet=True, logger_process=True))
    verify(rrd)
    # The frames before the failure (the runner drops the results still queued when a stage fails).
    logged = sorted({f for f, _ in read_rrd(rrd)[L.OBJECTS] if f is not None})
    assert logged and logged == list(range(len(logged))) and len(logged) <= 6


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(k) for k in (task / "children").read_text().split()]
    return kids


def _gone(pid: int, timeout: float) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("how", ["ctrl-c", "killed"])
def test_interrupted_run_leaves_a_verifiable_rrd(tmp_path, how):
    """Ctrl-C reaches the whole process group (semmap and its logger process): the run stops
    cleanly and the child closes the file when told. A parent killed outright cannot tell it:
    the child closes the file on the broken connection."""
    rrd = tmp_path / f"{how}.rrd"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, "-c", "from semmap_app.cli import main; main()", "run",
                          SIM.format(n=3000), "--save", str(rrd), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                         start_new_session=True)
    try:
        deadline = time.time() + 90
        while time.time() < deadline and (not rrd.exists() or rrd.stat().st_size < 200_000) and p.poll() is None:
            time.sleep(0.1)
        assert p.poll() is None, p.communicate()[0]
        kids = _children(p.pid)
        assert len(kids) == 1  # the logger process
        if how == "ctrl-c":
            os.killpg(p.pid, signal.SIGINT)
            output = p.communicate(timeout=60)[0]
            assert p.returncode == 130, output
        else:
            p.kill()
            p.wait(timeout=10)
        assert _gone(kids[0], 60)
    finally:
        if p.poll() is None:
            p.kill()
    verify(rrd)
    n = len({f for f, _ in read_rrd(rrd)[L.OBJECTS] if f is not None})
    assert 0 < n < 3000


def test_a_failing_child_is_reported_with_the_file(tmp_path, monkeypatch):
    from semmap_core.results import FrameResult
    from semmap_core.recording import open_source

    results = [FrameResult(f, {}, [], [], [], [], [], {"total": 1.0}) for f in open_source(SIM.format(n=3))]
    # An exception inside the child, raised in the parent: 2D points for a 3D layer, an error only
    # in strict mode (else a warning). Strict mode comes from rr.set_strict_mode(True) here (the
    # fixture), not the environment: the child must be told.
    monkeypatch.delenv("RERUN_STRICT", raising=False)
    rrd = tmp_path / "bad.rrd"
    lp = LP.LoggerProcess(rrd)
    lp.open()
    lp.log(results[0])
    lp.text("dropped 2 frame(s) before frame 1", level="WARN", frame=1, time_s=results[1].frame.timestamp)
    results[1].layers = {"obstacles": {"points": np.zeros((3, 2), np.float32)}}
    with pytest.raises(SemmapError, match=f"{rrd}.*logger process failed: ValueError"):
        lp.log(results[1])
        for _ in range(100):  # the child reports it at one of the next frames, or at close
            lp.log(results[2])
            time.sleep(0.02)
        lp.close()
    lp.close()  # reported once, not again
    verify(rrd)  # the child closed what it had logged
    assert texts(read_rrd(rrd), L.WARNINGS) == ["dropped 2 frame(s) before frame 1"]
    # A child that dies without a word.
    lp = LP.LoggerProcess(tmp_path / "killed.rrd")
    lp.open()
    lp._proc.kill()
    with pytest.raises(SemmapError, match="killed.rrd.*killed by a signal"):
        for _ in range(100):
            lp.log(results[2])
        lp.close()
    # A path it cannot write, and a full disk: an error before the run, naming the file; no
    # logger process left behind.
    for bad in (tmp_path / "missing" / "x.rrd", Path("/dev/full")):
        with pytest.raises(SemmapError, match=str(bad)) as err:
            execute(RunOptions(SIM.format(n=3), save=bad, quiet=True, logger_process=True))
        # a missing folder is refused before the logger process opens it (session.check_outputs)
        assert "does not exist" in str(err.value) or "No space left" in str(err.value)
    assert not _children(os.getpid())


def test_switch(monkeypatch):
    monkeypatch.delenv(LP.ENV_SWITCH, raising=False)
    assert LP.enabled(None) and LP.enabled(True) and not LP.enabled(False)
    monkeypatch.setenv(LP.ENV_SWITCH, "0")
    assert not LP.enabled(None) and LP.enabled(True)


def test_slim_without_images_sends_no_colour_or_depth():
    from semmap_core.recording import open_source

    frame = next(iter(open_source(SIM.format(n=1))))
    frame.rgb_jpeg, frame.depth_png = b"jpeg bytes", b"png bytes"
    from semmap_core.results import FrameResult

    result = FrameResult(frame, {}, [], [], [], [], [], {"total": 1.0})
    kept, stripped = LP.slim(result), LP.slim(result, images=False)
    assert kept.frame.rgb_jpeg == b"jpeg bytes" and kept.frame.truth is None
    assert stripped.frame.rgb.size == stripped.frame.depth.size == 0
    assert stripped.frame.rgb_jpeg is None and stripped.frame.depth_png is None
    assert result.frame.rgb.shape == (72, 96, 3) and result.frame.rgb_jpeg == b"jpeg bytes"  # not changed
