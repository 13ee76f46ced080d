"""Manifest reader: the IST lab recording (unregistered ASUS depth reprojected into colour, fixed
camera), a folder of NPY depth with a pose file, and broken manifests."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

from semmap_core.errors import RecordingError
from semmap_core.frame import Intrinsics
from semmap_core.recording import open_source
from semmap_core.sources.manifest import ManifestSource
from semmap_core.sources.sevenscenes import SevenScenesSource

# Frames of images1 with a person walking through the middle distance (seen by eye).
PERSON_FRAMES = (30, 48, 60, 78, 96)


def _k(K: np.ndarray) -> str:
    return "\n".join(f"{n} = {float(v)!r}" for n, v in zip(("fx", "fy", "cx", "cy"),
                                                             (K[0, 0], K[1, 1], K[0, 2], K[1, 2])))


def write_ist_manifest(ist: Path, dst: Path) -> Path:
    """The manifest a user would write from cameraparametersAsus.mat (R, T: depth -> rgb, metres)."""
    c = scipy.io.loadmat(ist / "cameraparametersAsus.mat")["cam_params"][0, 0]
    text = f'''# IST lab, ASUS Xtion on a tripod
folder = "{ist / 'images1'}"
color = "images%08d.jpg"
depth = "images%08d.mat"
depth_variable = "depth_array"
depth_scale = 1000.0
frame_rate = 1.0
static_camera = true
[color_intrinsics]
{_k(c["Krgb"])}
[depth_intrinsics]
{_k(c["Kdepth"])}
[depth_to_color]
rotation = {c["R"].tolist()}
translation = {c["T"].ravel().tolist()}
'''
    p = dst / "ist.manifest.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def ist(shared) -> Path:
    return shared / "data" / "ist-lab-people"


def test_ist_reads_with_static_poses(ist, tmp_path):
    src = open_source(write_ist_manifest(ist, tmp_path))
    assert isinstance(src, ManifestSource)
    assert len(src) == 108 and src.pose_source == "static" and not src.registered
    f = src.read(0)
    assert f.index == 1 and np.array_equal(f.world_from_camera, np.eye(4))
    assert f.intrinsics.fx == pytest.approx(534.2856, abs=1e-3)
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    valid = f.depth[f.depth > 0]
    assert 0.3 < valid.min() and valid.max() < 12.0  # metres


def _valid_median(depths: list[np.ndarray]) -> np.ndarray:
    """Per-pixel median of the valid (> 0) readings; 0 where none (np.nanmedian is 10x slower)."""
    st = np.sort(np.where(np.stack(depths) > 0, np.stack(depths), np.inf), axis=0)  # invalid last
    k = np.isfinite(st).sum(0)
    med = np.take_along_axis(st, np.maximum(k - 1, 0)[None] // 2, 0)[0]
    return np.where(k > 0, med, 0.0)


def test_ist_reprojected_person_falls_on_the_person(ist, tmp_path):
    """A fixed camera: the background is known from the other frames. The person is
    what is nearer than the background in depth (by 0.3 m) and what differs from the background
    in colour. The reprojected depth silhouette must lie on the colour silhouette, and better than
    the raw (unregistered) depth does: that is what reprojection is for.

    (R, T) are used as the shared README states them, depth -> rgb. Measured here: the
    reprojected silhouette still sits ~9 px left of the colour silhouette at ~2.2 m (best shift
    by mask overlap and by edge distance); taking (R, T) the other way round (rgb -> depth)
    leaves ~1 px. Either way the depth lands on the person; which is right is the data's owner's
    call, and the manifest can express both."""
    src = open_source(write_ist_manifest(ist, tmp_path))
    sample = list(range(0, len(src), 8)) + [src._numbers.index(n) for n in PERSON_FRAMES]
    frames = {i: src.read(i) for i in sorted(set(sample))}
    raw = {i: scipy.io.loadmat(src._pairs[i][1])["depth_array"].astype(np.float32) / 1000 for i in frames}
    bg_depth = _valid_median([f.depth for f in frames.values()])
    bg_raw = _valid_median(list(raw.values()))
    bg_rgb = np.median(np.stack([f.rgb for f in frames.values()]).astype(np.float32), 0)
    prec_reproj, prec_raw = [], []
    for n in PERSON_FRAMES:
        i = src._numbers.index(n)
        person_rgb = np.linalg.norm(frames[i].rgb.astype(np.float32) - bg_rgb, axis=2) > 40
        person_d = (frames[i].depth > 0) & (frames[i].depth < bg_depth - 0.3)
        person_raw = (raw[i] > 0) & (raw[i] < bg_raw - 0.3)
        assert person_d.sum() > 10000, f"frame {n}: no person in depth"
        prec_reproj.append((person_d & person_rgb).sum() / person_d.sum())
        prec_raw.append((person_raw & person_rgb).sum() / person_raw.sum())
    # measured: reprojected 0.77-0.85 per frame, raw 0.70-0.78. Not 1.0: the colour difference
    # also marks the person's shadow and misses clothes the colour of the wall behind.
    assert min(prec_reproj) > 0.72 and np.mean(prec_reproj) > 0.78
    assert np.mean(prec_reproj) > np.mean(prec_raw) + 0.03


def test_reprojection_geometry():
    """A fronto-parallel wall at 2 m seen by a depth camera 5 cm to the colour camera's right lands
    shifted by f * b / z = 500 * 0.05 / 2 = 12.5 px to the right in colour, still at 2 m."""
    from semmap_core.sources._io import reproject_depth

    K = Intrinsics(64, 48, 500.0, 500.0, 31.5, 23.5)
    depth = np.zeros((48, 64), np.float32)
    depth[:, 10:20] = 2.0
    T = np.eye(4)
    T[0, 3] = 0.05  # p_color = p_depth + (0.05, 0, 0)
    out = reproject_depth(depth, K, K, T)
    cols = np.nonzero(out.max(0) > 0)[0]
    assert cols.min() == 10 + 12 or cols.min() == 10 + 13
    assert np.allclose(out[out > 0], 2.0)


def test_npy_depth_with_pose_file(shared, tmp_path):
    kitchen = SevenScenesSource(str(shared / "data" / "7scenes-redkitchen"), frames=3)
    lines = ["# frame tx ty tz qx qy qz qw"]
    for i in range(3):
        f = kitchen.read(i)
        shutil.copy(kitchen._colors[i], tmp_path / f"c{i}.jpg")
        np.save(tmp_path / f"d{i}.npy", f.depth)
        q = Rotation.from_matrix(f.world_from_camera[:3, :3]).as_quat()
        lines.append(f"{i} " + " ".join(f"{v:.9f}" for v in (*f.world_from_camera[:3, 3], *q)))
    (tmp_path / "poses.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "manifest.toml").write_text('color = "c%d.jpg"\ndepth = "d%d.npy"\ndepth_scale = 1.0\n'
                                            'poses = "poses.txt"\n[color_intrinsics]\nfx = 585\nfy = 585\n'
                                            'cx = 320\ncy = 240\n')
    src = open_source(tmp_path)  # the folder holding manifest.toml
    assert src.pose_source == "file" and src.registered and len(src) == 3
    for f in src:
        r = kitchen.read(f.index)
        assert np.array_equal(f.depth, r.depth) and np.array_equal(f.rgb, r.rgb)
        assert np.allclose(f.world_from_camera, r.world_from_camera, atol=1e-4)
    # a NaN in the pose file names the file and line
    (tmp_path / "poses.txt").write_text("\n".join(lines[:2] + ["1 0 0 nan 0 0 0 1"]) + "\n")
    with pytest.raises(RecordingError, match=r"poses\.txt: line 3: holds NaN"):
        open_source(tmp_path)


BASE = 'color = "c%d.jpg"\ndepth = "d%d.png"\ndepth_scale = 1000.0\n[color_intrinsics]\nfx = 1\nfy = 1\ncx = 1\ncy = 1\n'


@pytest.mark.parametrize("drop,message", [("depth_scale", "missing key 'depth_scale'"),
                                          ("color =", "missing key 'color'"),
                                          ("fy =", "missing key color_intrinsics.fy")])
def test_manifest_with_missing_key(tmp_path, drop, message):
    text = "\n".join(line for line in BASE.splitlines() if not line.startswith(drop))
    p = tmp_path / "manifest.toml"
    p.write_text(text)
    with pytest.raises(RecordingError, match=f"{p}: {message}"):
        open_source(p)


def test_manifest_unregistered_without_extrinsics(tmp_path):
    p = tmp_path / "manifest.toml"
    p.write_text(BASE + "[depth_intrinsics]\nfx = 1\nfy = 1\ncx = 1\ncy = 1\n")
    with pytest.raises(RecordingError, match=r"missing key \[depth_to_color\]"):
        open_source(p)


def test_manifest_that_does_not_parse(tmp_path):
    p = tmp_path / "manifest.toml"
    p.write_text("color = [unclosed\n")
    with pytest.raises(RecordingError, match=f"{p}: manifest does not parse"):
        open_source(p)


def test_glob_patterns_and_png_depth(shared, tmp_path):
    frames = shared / "data" / "7scenes-redkitchen" / "frames"
    for i in range(3):
        shutil.copy(frames / f"frame-{i:06d}.color.jpg", tmp_path / f"a{i}.jpg")
        shutil.copy(frames / f"frame-{i:06d}.depth.png", tmp_path / f"a{i}.png")
    (tmp_path / "x.manifest.toml").write_text('color = "a*.jpg"\ndepth = "a*.png"\ndepth_scale = 1000\ndepth_invalid = 65535\n'
                                              '[color_intrinsics]\nfx = 585\nfy = 585\ncx = 320\ncy = 240\n')
    src = open_source(tmp_path / "x.manifest.toml", poses="recording")
    assert len(src) == 3 and not src.has_poses
    ref = SevenScenesSource(str(frames), frames=3)
    for f in src:
        r = ref.read(f.index)
        assert np.array_equal(f.depth, r.depth)
    (tmp_path / "a9.png").write_bytes(b"")  # one depth file more than colour files
    with pytest.raises(RecordingError, match="3 colour files .* but 4 depth files"):
        open_source(tmp_path / "x.manifest.toml")


# ---- one rule for every path key (issue 36): relative to the manifest file unless absolute ----
def _gen():
    import gen_recordings

    return gen_recordings


def test_folder_is_relative_to_the_manifest_not_the_cwd(tmp_path, monkeypatch):
    p = _gen().manifest(tmp_path / "rec", folder="frames")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    src = open_source("../rec/manifest.toml")
    assert src.folder == (tmp_path / "rec" / "frames").resolve() and len(src) == 6
    p.write_text(p.read_text().replace('folder = "frames"', f'folder = "{tmp_path / "rec" / "frames"}"'))
    assert len(open_source(p)) == 6  # absolute


def test_poses_beside_the_manifest_not_in_the_frames_folder(tmp_path):
    p = _gen().manifest(tmp_path, folder="frames", poses="poses.txt")
    src = open_source(p)
    assert src.pose_source == "file" and src.poses_file == (tmp_path / "poses.txt").resolve()
    assert np.isclose(src.read(3).world_from_camera[0, 3], 0.03)
    # in the frames folder only: the error names the rule and says where the file is
    (tmp_path / "poses.txt").rename(tmp_path / "frames" / "poses.txt")
    with pytest.raises(RecordingError, match="relative to the manifest file's folder unless absolute") as exc:
        open_source(p)
    assert str(tmp_path / "poses.txt") in str(exc.value) and "frames folder" in str(exc.value)
    p.write_text(p.read_text().replace('poses = "poses.txt"', f'poses = "{tmp_path / "frames" / "poses.txt"}"'))
    assert open_source(p).pose_source == "file"  # absolute


@pytest.mark.parametrize("key", ["color", "depth"])
def test_image_patterns_are_relative_to_folder_or_the_manifest(tmp_path, key):
    p = _gen().manifest(tmp_path, folder="frames")
    letter, text = key[0], p.read_text()
    # relative to `folder`, which may hold sub-folders
    (tmp_path / "frames" / "sub").mkdir()
    for f in (tmp_path / "frames").glob(f"{letter}0*"):
        f.rename(tmp_path / "frames" / "sub" / f.name)
    p.write_text(text.replace(f'"{letter}%04d', f'"sub/{letter}%04d'))
    src = open_source(p)
    assert len(src) == 6 and src.read(5).depth.max() == pytest.approx(2.0)
    # an absolute pattern is used as it is, whatever `folder` says
    p.write_text(text.replace(f'"{letter}%04d', f'"{tmp_path / "frames" / "sub"}/{letter}%04d'))
    assert len(open_source(p)) == 6
    # no `folder`: relative to the manifest's own folder
    for f in (tmp_path / "frames" / "sub").iterdir():
        f.rename(tmp_path / "frames" / f.name)
    p.write_text(text.replace('folder = "frames"\n', "").replace('"c%04d', '"frames/c%04d')
                 .replace('"d%04d', '"frames/d%04d'))
    src = open_source(p)
    assert len(src) == 6 and src.folder == tmp_path.resolve()
