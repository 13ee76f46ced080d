"""Issue 33's eight cases: bad inputs that crashed, outputs checked before the first frame and a
run's map never lost, no orphaned web viewer, frame ranges checked, a quiet tuning panel port,
assumed intrinsics said, and a summary line after every Ctrl-C."""
from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import gen_recordings as g
from conftest import run_main
from semmap_core.errors import RecordingError, SemmapError
from semmap_core.recording import open_source


def semmap(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    """The CLI in-process through its real entry point (exit codes as a user sees them)."""
    return run_main(monkeypatch, capsys, args, columns=400)


def one_line(text: str) -> str:
    return " ".join(text.split())


def _children_serving_web() -> list[int]:
    """This process's children running ``rerun --serve-web`` (a web viewer a run started)."""
    me, found = os.getpid(), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == me and b"--serve-web" in cmd:
            found.append(int(d.name))
    return found


# ---- 1: zero-byte images ---------------------------------------------------------------------
@pytest.mark.parametrize("ext", ["color.jpg", "depth.png"])
def test_zero_byte_image_is_skipped_and_named(tmp_path, monkeypatch, capsys, ext):
    rec = g.sevenscenes(tmp_path / "rec", n=5)
    bad = g.seven_file(rec, 2, ext)
    bad.write_bytes(b"")
    src = open_source(rec)
    assert [f.index for f in src] == [0, 1, 3, 4]
    (skip,) = src.skipped
    assert skip.frame == 2 and skip.path == str(bad) and "empty file" in skip.reason
    code, out, err = semmap(monkeypatch, capsys, "info", rec, "--json")
    assert code == 0, err
    assert [s["frame"] for s in json.loads(out)["skipped"]] == [2]


def test_all_images_empty_is_an_error_naming_the_file(tmp_path, monkeypatch, capsys):
    rec = g.sevenscenes(tmp_path / "rec", n=3)
    for i in range(3):
        g.seven_file(rec, i, "color.jpg").write_bytes(b"")
    code, out, err = semmap(monkeypatch, capsys, "info", rec)
    assert code == 2 and "Traceback" not in out + err
    assert "frame-000000.color.jpg" in one_line(err).replace(" ", "") and "empty file" in one_line(err)


# ---- 2: --export-map checked first, the map never lost ---------------------------------------
def _bad_map_paths(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    return {"is a directory": tmp_path / "adir", "not a folder": tmp_path / "afile" / "map.json"}


@pytest.mark.parametrize("what", ["is a directory", "not a folder"])
def test_export_map_path_is_checked_before_the_first_frame(tmp_path, monkeypatch, capsys, what):
    rec = g.sevenscenes(tmp_path / "rec", n=3)
    path = _bad_map_paths(tmp_path)[what]
    code, out, err = semmap(monkeypatch, capsys, "run", rec, "-d", "motion", "--export-map", path)
    text = one_line(out + err)
    assert code == 2 and "Traceback" not in text
    assert "--export-map" in text and str(path) in text.replace(" ", "") and what in text
    assert "frames in" not in text  # refused before running


def _run_breaking(tmp_path: Path, path: Path, break_it, export: str = "export_map"):
    """execute() on a small recording; ``break_it`` runs once the runner exists (after the
    path check) and makes the path unwritable."""
    from rich.console import Console

    from semmap_app.session import RunOptions, execute

    rec = g.sevenscenes(tmp_path / "rec", n=4)
    console = Console(record=True, width=400)
    with pytest.raises(SemmapError) as exc:
        execute(RunOptions(str(rec), detectors="motion", quiet=False, **{export: path}), console=console,
                on_start=lambda runner: break_it())
    return str(exc.value), console.export_text()


def test_map_that_cannot_be_written_at_the_end_goes_beside_it(tmp_path):
    path = tmp_path / "out" / "map.json"
    path.parent.mkdir()
    message, printed = _run_breaking(tmp_path, path, lambda: path.mkdir())
    beside = [p for p in path.parent.iterdir() if p.name != "map.json"]
    assert len(beside) == 1 and json.loads(beside[0].read_text())["frames"] == 4
    assert str(path) in message and str(beside[0]) in message
    assert "frames in" in one_line(printed)  # the summary was still printed


def test_map_goes_to_the_cache_when_its_folder_is_gone(tmp_path, monkeypatch):
    monkeypatch.setenv("SEMMAP_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "out"
    folder.mkdir()
    path = folder / "map.json"

    def replace_folder_by_a_file():
        folder.rmdir()
        folder.write_text("not a folder any more")

    message, _ = _run_breaking(tmp_path, path, replace_folder_by_a_file)
    (saved,) = (tmp_path / "cache" / "maps").iterdir()
    assert json.loads(saved.read_text())["frames"] == 4
    assert str(path) in message and str(saved) in message


# ---- 3: manifest values validated by type ----------------------------------------------------
@pytest.mark.parametrize("key,value", [
    ("depth_scale", '"abc"'), ("depth_scale", "true"), ("depth_scale", "-1.0"), ("frame_rate", '"fast"'),
    ("frame_rate", "0"), ("folder", "3"), ("poses", "5"), ("first", '"x"'), ("last", "2.5"),
    ("static_camera", '"false"'), ("static_camera", "1"), ("depth_invalid", '"none"'), ("color", "3"),
    ("depth", "[1, 2]"), ("color_intrinsics", "3"),
])
def test_manifest_value_of_the_wrong_type_names_manifest_and_key(tmp_path, monkeypatch, capsys, key, value):
    p = g.manifest(tmp_path, keys={key: value}, poses=None if key == "static_camera" else "poses.txt")
    if key == "color_intrinsics":  # the table comes after the keys: replace it
        p.write_text(p.read_text().split("[color_intrinsics]")[0])
    with pytest.raises(RecordingError) as exc:
        open_source(p)
    assert str(exc.value).startswith(f"{p}: ") and key in str(exc.value)
    code, out, err = semmap(monkeypatch, capsys, "info", p)
    assert code == 2 and "Traceback" not in out + err and key in err


def test_static_camera_false_is_false(tmp_path):
    p = g.manifest(tmp_path, poses=None, keys={"static_camera": "false"})
    assert open_source(p, poses="recording").pose_source == "none"
    p = g.manifest(tmp_path, poses=None, keys={"static_camera": "true"})
    assert open_source(p).pose_source == "static"


# ---- 4: --save to a folder it cannot write, with in-process logging --------------------------
@pytest.mark.parametrize("how", ["serve", "tune", "no logger process"])
def test_save_into_a_missing_folder_is_exit_2(tmp_path, monkeypatch, capsys, how):
    rec = g.sevenscenes(tmp_path / "rec", n=3)
    bad = tmp_path / "missing" / "run.rrd"
    extra = {"serve": ["--serve"], "tune": ["--tune", "--port", "0"], "no logger process": []}[how]
    if how == "no logger process":
        monkeypatch.setenv("SEMMAP_LOGGER_PROCESS", "0")
    code, out, err = semmap(monkeypatch, capsys, "run", rec, "-d", "motion", "--save", bad, *extra)
    text = one_line(out + err)
    assert code == 2 and "Traceback" not in text, text
    assert "--save" in text and str(bad) in text.replace(" ", "") and "does not exist" in text
    assert not _children_serving_web()


# ---- 5: no orphaned web viewer ---------------------------------------------------------------
def test_failed_start_leaves_no_web_viewer(tmp_path, monkeypatch, capsys):
    from semmap_app.rerun_logger import Viewer

    with pytest.raises(SemmapError, match="no Rerun viewer listening"):
        Viewer(serve=True, connect="127.0.0.1:1")
    assert not _children_serving_web()
    code, out, err = semmap(monkeypatch, capsys, "run", "sim://office?size=80x60&frames=2", "--serve",
                            "--connect", "127.0.0.1:1", "--quiet")
    assert code == 2 and "no Rerun viewer listening" in one_line(err)
    assert not _children_serving_web()


def test_viewer_stops_its_web_viewer_when_a_sink_fails(tmp_path, monkeypatch):
    import rerun as rr

    from semmap_app import rerun_logger

    def failing_sinks(self, *sinks, **kw):
        raise RuntimeError("sink refused")

    monkeypatch.setattr(rr.RecordingStream, "set_sinks", failing_sinks)
    with pytest.raises(SemmapError, match="sink refused"):
        rerun_logger.Viewer(serve=True)
    assert not _children_serving_web()


# ---- 6: --frames outside the recording ------------------------------------------------------
@pytest.mark.parametrize("frames", ["0:100", "5000:6000", "7"])
def test_frames_outside_the_recording_is_exit_2_and_keeps_the_map(tmp_path, monkeypatch, capsys, frames):
    rec = g.sevenscenes(tmp_path / "rec", n=6, first=400)
    good = tmp_path / "map.json"
    good.write_text('{"objects": [], "good": true}')
    code, out, err = semmap(monkeypatch, capsys, "run", rec, "-d", "motion", "--frames", frames,
                            "--export-map", good)
    text = one_line(out + err)
    assert code == 2 and "Traceback" not in text
    assert "400" in text and "405" in text and f"--frames {frames}" in text
    assert json.loads(good.read_text())["good"] is True


def test_info_shows_first_and_last_frame(tmp_path, monkeypatch, capsys):
    rec = g.sevenscenes(tmp_path / "rec", n=6, first=400)
    code, out, _ = semmap(monkeypatch, capsys, "info", rec, "--json")
    data = json.loads(out)
    assert code == 0 and (data["first_frame"], data["last_frame"]) == (400, 405)
    code, out, _ = semmap(monkeypatch, capsys, "info", "sim://office?frames=9")
    assert "first_frame" in out and "last_frame" in out


def test_a_range_whose_frames_are_all_bad_keeps_the_earlier_map(tmp_path, monkeypatch, capsys):
    rec = g.sevenscenes(tmp_path / "rec", n=6, first=400)
    for i in (402, 403):
        g.seven_file(rec, i, "color.jpg").write_bytes(b"broken")
    good = tmp_path / "map.json"
    good.write_text('{"objects": [], "good": true}')
    code, out, err = semmap(monkeypatch, capsys, "run", rec, "-d", "motion", "--frames", "402:404",
                            "--export-map", good)
    text = one_line(out + err)
    assert code == 0 and "0 frames in" in text and "not written" in text
    assert json.loads(good.read_text())["good"] is True


# ---- 7: garbage on the tuning panel's port ---------------------------------------------------
def test_garbage_on_the_panel_port_is_one_debug_line_each(caplog, capfd):
    from semmap_app.param_store import ParamStore
    from semmap_app.tuning_panel import TuningPanel

    caplog.set_level(logging.DEBUG)
    panel = TuningPanel(ParamStore(), port=0)
    try:
        port, half_open = panel.port, []
        for _ in range(4):  # half-open: a request line, then nothing
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
            half_open.append(s)
        for _ in range(3):  # not HTTP at all
            with socket.create_connection(("127.0.0.1", port)) as s:
                s.sendall(b"\x00\xffgarbage\r\n\r\n")
        time.sleep(0.5)
        for s in half_open:
            s.close()
        deadline = time.time() + 10
        while time.time() < deadline and len([r for r in caplog.records if r.name == "semmap.panel"]) < 7:
            time.sleep(0.1)
    finally:
        panel.close()
    ours = [r for r in caplog.records if r.name == "semmap.panel" and "connection" in r.getMessage()]
    assert len(ours) == 7 and all(r.levelno == logging.DEBUG and not r.exc_info for r in ours)
    assert not [r for r in caplog.records if r.name.startswith("websockets") and r.levelno >= logging.WARNING]
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err


# ---- 8: assumed intrinsics, the summary after every Ctrl-C -----------------------------------
def test_7scenes_without_intrinsics_warns_and_info_says_assumed(tmp_path, monkeypatch, capsys, caplog):
    rec = g.sevenscenes(tmp_path / "rec", n=3, intrinsics=False)
    with caplog.at_level(logging.WARNING):
        src = open_source(rec)
    assert src.intrinsics.fx == 585 and "assumed" in src.info()["intrinsics_file"]
    assert any("camera-intrinsics.txt" in r.getMessage() and "585" in r.getMessage() for r in caplog.records)
    code, out, _ = semmap(monkeypatch, capsys, "info", rec)
    assert code == 0 and "assumed" in out


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _maps(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/maps").read_bytes()
    except OSError:
        return b""


@pytest.mark.parametrize("when", ["while importing", "while starting", "while mapping"])
def test_sigint_with_output_to_a_file_ends_with_the_summary(tmp_path, when):
    out, rrd = tmp_path / "out.txt", tmp_path / "run.rrd"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    script = Path(sys.executable).parent / "semmap"  # the console script itself (not a shell shim)
    if when == "while importing" and not script.is_file():
        pytest.skip("no semmap console script beside the interpreter")
    cmd = [str(script)] if when == "while importing" else [sys.executable, "-c",
                                                            "from semmap_app.cli import main; main()"]
    with open(out, "w") as fh:
        p = subprocess.Popen([*cmd, "run", "sim://office?size=80x60&frames=3000", "--save", str(rrd)],
                             stdout=fh, stderr=subprocess.STDOUT, env=env)
        try:
            if when == "while importing":  # numpy loads during semmap_app.cli's imports, before main()
                deadline = time.time() + 60
                while time.time() < deadline and b"multiarray" not in _maps(p.pid):
                    time.sleep(0.005)
            deadline = time.time() + 120 if when != "while importing" else 0
            # starting: the logger process exists (execute() has begun); mapping: frames in the .rrd
            while time.time() < deadline and p.poll() is None:
                if when == "while starting" and _children(p.pid):
                    break
                if when == "while mapping" and rrd.exists() and rrd.stat().st_size > 50_000:
                    break
                time.sleep(0.02)
            p.send_signal(signal.SIGINT)
            rc = p.wait(timeout=120)
        finally:
            p.kill()
    text = one_line(out.read_text())
    assert rc == 130 and "interrupted:" in text and "frames in" in text, text[-2000:]
    assert "Traceback" not in text


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_web_viewer_goes_when_semmap_is_killed(tmp_path):
    """SIGKILL leaves no Python cleanup to run: the web viewer (in its own session, so that
    Ctrl-C reaches semmap only) must notice by itself that semmap is gone."""
    import re

    p = subprocess.Popen([sys.executable, "-c", "from semmap_app.cli import main; main()", "run",
                          "sim://office?size=80x60&frames=2", "--serve", "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="300"))
    try:
        url, deadline = None, time.time() + 120
        while url is None and time.time() < deadline and p.poll() is None:
            m = re.search(r"http://127\.0\.0\.1:(\d+)/\?url=", p.stdout.readline())
            url = m and int(m.group(1))
        assert url, "no web viewer URL printed"
        deadline = time.time() + 30
        while not _listening(url) and time.time() < deadline:
            time.sleep(0.2)
        assert _listening(url)
    finally:
        p.kill()
        p.wait()
    deadline = time.time() + 15
    while _listening(url) and time.time() < deadline:
        time.sleep(0.2)
    assert not _listening(url), "the web viewer outlived a killed semmap"


def test_export_mesh_that_is_no_ply_is_refused_before_the_first_frame(tmp_path, monkeypatch, capsys):
    rec = g.sevenscenes(tmp_path / "rec", n=3)
    code, out, err = semmap(monkeypatch, capsys, "run", rec, "-d", "motion", "--export-mesh", tmp_path / "m.obj")
    text = one_line(out + err)
    assert code == 2 and "--export-mesh" in text and ".ply" in text and "frames in" not in text


def test_layer_export_failing_at_the_end_is_a_message(tmp_path):
    path = tmp_path / "out" / "mesh.ply"
    path.parent.mkdir()

    def break_it():
        path.mkdir()  # a directory where the mesh goes: its rename fails at the end

    message, printed = _run_breaking(tmp_path, path, break_it, export="export_mesh")
    assert "--export-mesh" in message and str(path) in message
    assert "frames in" in one_line(printed)
