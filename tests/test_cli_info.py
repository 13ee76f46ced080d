"""``semmap info``: table and JSON output, and bad input as a message with exit code 2."""
from __future__ import annotations

import json
import sys

import pytest

from semmap_app.cli import main


def run(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["semmap", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    out, err = capsys.readouterr()
    return exc.value.code or 0, out, err


def test_info_json_on_7scenes(shared, monkeypatch, capsys):
    code, out, _ = run(monkeypatch, capsys, "info", str(shared / "data" / "7scenes-redkitchen"), "--json")
    assert code == 0
    data = json.loads(out)
    assert data["frames"] == 400 and (data["width"], data["height"]) == (640, 480)
    assert data["frame_rate"] == 30 and data["duration_s"] == pytest.approx(400 / 30)
    assert data["intrinsics"]["fx"] == 585 and data["pose_source"] == "file" and data["poses"] is True
    assert 3.4 < data["depth_max_m"] < 3.6 and data["depth_min_m"] > 0.3
    assert any("depth" in s for s in data["streams"])


def test_info_table_on_the_bag(shared, monkeypatch, capsys):
    code, out, _ = run(monkeypatch, capsys, "info", str(shared / "data" / "realsense" / "redkitchen-30f-pose.bag"))
    assert code == 0
    assert "pose stream" in out and "RealSense" in out and "30" in out


def test_info_without_poses_says_odometry(shared, tmp_path, monkeypatch, capsys):
    import shutil

    for ext in ("color.jpg", "depth.png"):
        shutil.copy(shared / "data" / "7scenes-redkitchen" / "frames" / f"frame-000000.{ext}", tmp_path)
    code, out, _ = run(monkeypatch, capsys, "info", str(tmp_path), "--json")
    assert code == 0 and "odometry" in json.loads(out)["pose_source"]


@pytest.mark.parametrize("name,content,message", [
    ("missing", None, "no such file or folder"),
    ("other.bag", b"#ROSBAG V2.0\n" + bytes(64), "not a RealSense recording"),
    ("manifest.toml", b'color = "c%d.jpg"\n', "missing key 'depth'"),
])
def test_bad_input_is_a_message_not_a_traceback(tmp_path, monkeypatch, capsys, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    code, out, err = run(monkeypatch, capsys, "info", str(path))
    assert code == 2
    text = " ".join(err.split())  # rich wraps long lines
    assert str(path) in text.replace(" ", "") or str(path) in text
    assert message in text and "Traceback" not in err + out


def test_skipped_frame_is_reported(shared, tmp_path, monkeypatch, capsys):
    import shutil

    for i in range(3):
        for ext in ("color.jpg", "depth.png"):
            shutil.copy(shared / "data" / "7scenes-redkitchen" / "frames" / f"frame-{i:06d}.{ext}", tmp_path)
    (tmp_path / "frame-000002.depth.png").write_bytes(b"broken")
    code, out, _ = run(monkeypatch, capsys, "info", str(tmp_path), "--json")
    assert code == 0
    skipped = json.loads(out)["skipped"]
    assert skipped and skipped[0]["frame"] == 2 and skipped[0]["path"].endswith("frame-000002.depth.png")
