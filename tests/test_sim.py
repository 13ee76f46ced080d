"""Simulator: determinism, consistency of depth / instance / truth, scene requirements."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.classes import class_id
from semmap_core.errors import RecordingError
from semmap_core.geometry import backproject, is_rigid, transform_points
from semmap_core.sim import FPS, Simulator
from semmap_core.sim.render import NOISE_A, NOISE_B
from semmap_core.recording import open_source

SMALL = dict(width=160, height=120)


@pytest.fixture(scope="module")
def office():
    # The original office: its content and events are what these tests check (the varied
    # layout's are in test_sim_realism.py).
    return Simulator("office", seed=3, frames=900, layout="fixed")


def test_same_seed_same_frames_different_seed_differs(office):
    again = Simulator("office", seed=3, frames=900, layout="fixed")
    for i in (0, 417):
        a, b = office.render(i), again.render(i)
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.truth.instance, b.truth.instance)
        assert np.array_equal(a.world_from_camera, b.world_from_camera)
    other = Simulator("office", seed=4, frames=900, layout="fixed").render(417)
    assert not np.array_equal(other.depth, office.render(417).depth)
    assert not np.allclose(other.truth.centers[:5], office.render(417).truth.centers[:5])


def test_frame_format(office):
    f = office.render(10)
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and f.truth.instance.dtype == np.int32
    assert f.timestamp == pytest.approx(10 / 30.0) and office.intrinsics.width == 640
    assert 0.0 < (f.depth == 0).mean() < 0.2  # holes exist, most pixels valid
    assert f.depth.max() <= office.scene.max_range


@pytest.mark.parametrize("index", [0, 150, 400, 650, 880])
def test_depth_of_each_instance_lies_in_its_true_box(office, index):
    f = office.render(index)
    tr = f.truth
    pts, pix = backproject(f.depth, f.intrinsics)
    world = transform_points(f.world_from_camera, pts)
    inst = tr.instance.ravel()[pix]
    checked = 0
    for o in tr.objects:
        sel = inst == o.id
        if sel.sum() < 20:
            continue
        z = pts[sel, 2]
        margin = 0.01 + 4 * (NOISE_A + NOISE_B * (z - 0.4) ** 2)[:, None]
        inside = np.all((world[sel] >= o.box_min - margin) & (world[sel] <= o.box_max + margin), axis=1)
        assert inside.mean() > 0.999, (o.class_name, o.id, inside.mean())
        checked += 1
    assert checked >= 3


def test_instance_image_agrees_with_visible_flags_and_alive(office):
    for i in (0, 300, 899):
        tr = office.render(i).truth
        in_image = set(np.unique(tr.instance).tolist()) - {0}
        assert in_image == {o.id for o in tr.objects if o.visible}
        assert all(o.alive for o in tr.objects if o.visible)
        for oid in in_image:
            assert tr.object(oid).pixels == int((tr.instance == oid).sum())


def test_poses_are_rigid_and_the_path_is_long_with_yaw_sweeps(office):
    poses = [office.pose(i) for i in range(0, 900, 3)]
    assert all(is_rigid(T) for T in poses)
    pos = np.array([T[:3, 3] for T in poses])
    assert np.linalg.norm(np.diff(pos, axis=0), axis=1).sum() >= 10.0
    fwd = np.array([T[:3, 2] for T in poses])
    yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    turn = np.diff(yaw)
    assert (turn > 0).any() and (turn < 0).any()  # sweeps both ways


def test_office_content_and_events(office):
    sc = office.scene
    static = [o for o in sc.objects if not o.dynamic]
    assert len(static) >= 15 and all(o.class_id < 80 for o in static)
    names = {o.class_id for o in static}
    for n in ("chair", "dining table", "couch", "tv", "laptop", "bottle", "potted plant", "book", "refrigerator"):
        assert class_id(n) in names
    persons = [o for o in sc.objects if o.dynamic]
    assert 1 <= len(persons) <= 3 and all(o.class_id == class_id("person") for o in persons)
    removed = [o for o in sc.objects if o.removed_at is not None]
    moved = [o for o in sc.objects if o.moved_at is not None]
    assert len(removed) == 1 and len(moved) == 1
    assert 0 < removed[0].removed_at < office.duration and 0 < moved[0].moved_at < office.duration
    t0, t1 = office.render(0).truth, office.render(899).truth
    assert t0.object(removed[0].id).alive and not t1.object(removed[0].id).alive
    assert np.linalg.norm(t1.object(moved[0].id).center - t0.object(moved[0].id).center) > 1.0


def test_objects_leave_and_reenter_view_and_persons_enter_and_leave():
    sim = Simulator("office", seed=3, frames=900, noise=False, layout="fixed", **SMALL)
    vis, alive = [], []
    for i in range(0, 900, 9):
        tr = sim.render(i).truth
        vis.append(tr.visible.copy())
        alive.append(tr.alive.copy())
    vis, alive = np.array(vis), np.array(alive)
    reentered = 0
    for k in range(vis.shape[1]):
        v = vis[:, k].astype(int)
        changes = np.flatnonzero(np.diff(v))
        if len(changes) >= 2 and v[changes[0] + 1] == 0:  # visible, gone, back
            reentered += 1
        elif len(changes) >= 3:
            reentered += 1
    assert reentered >= 5
    for k, o in enumerate(sim.scene.objects):
        if o.dynamic:
            a = alive[:, k]
            assert a.any() and not a.all()  # enters and leaves the room
            assert vis[:, k].any()


def test_person_paths_are_smooth():
    sim = Simulator("office", seed=5, frames=900)
    for o in sim.scene.objects:
        if not o.dynamic:
            continue
        for trip in o.trips:
            ts = np.arange(trip.t_start, trip.t_end, 1 / FPS)
            p = np.array([o.position_at(t) for t in ts])[:, :2]
            v = np.diff(p, axis=0) * FPS
            speed = np.linalg.norm(v, axis=1)
            assert speed.max() < 2.0
            acc = np.linalg.norm(np.diff(v, axis=0), axis=1) * FPS
            assert np.percentile(acc, 99) < 6.0  # no jumps or sharp corners


def test_depth_noise_grows_with_range():
    clean = Simulator("office", seed=3, frames=900, noise=False).render(100)
    noisy = Simulator("office", seed=3, frames=900).render(100)
    ok = (clean.depth > 0) & (noisy.depth > 0) & (clean.truth.instance == noisy.truth.instance)
    err = (noisy.depth - clean.depth)[ok]
    z = clean.depth[ok]
    near, far = err[(z > 1.0) & (z < 2.0)], err[(z > 4.0) & (z < 6.0)]
    assert np.std(far) > 3 * np.std(near)
    zf = z[(z > 4.0) & (z < 6.0)]
    assert np.std(far) == pytest.approx(np.sqrt(np.mean((NOISE_A + NOISE_B * (zf - 0.4) ** 2) ** 2)), rel=0.2)


def test_parts_mode_links_parts_and_leaves_a_gap():
    sim = Simulator("office", seed=3, frames=900, parts=True, layout="fixed")
    tr = sim.render(200).truth
    made = [o for o in tr.objects if o.has_parts]
    assert len(made) >= 6
    parts = tr.parts
    assert {p.parent for p in parts} == {o.id for o in made}
    for o in made:
        ps = [p for p in parts if p.parent == o.id]
        assert len(ps) == 2 and all(p.class_id == o.class_id for p in ps)
        a, b = ps
        gap = np.max(np.maximum(a.box_min - b.box_max, b.box_min - a.box_max))
        assert gap > 0.1  # wider than the default cluster tolerance
    normal = Simulator("office", seed=3, frames=900, layout="fixed").render(200).truth
    assert not normal.has_parts.any() and normal.parts == []


def test_warehouse_scene():
    sim = Simulator("warehouse", seed=1, frames=900, **SMALL)
    objs = sim.scene.objects
    assert len(objs) >= 200
    names = {o.class_id for o in objs}
    for n in ("pallet", "rack", "gate", "forklift", "cardboard box", "person"):
        assert class_id(n) in names
    heights = [sim.pose(i)[2, 3] for i in range(0, 900, 30)]
    assert 0.5 <= min(heights) and max(heights) <= 1.2
    f = sim.render(100)
    fwd = f.world_from_camera[:3, 2]
    assert abs(np.degrees(np.arcsin(fwd[2]))) < 15  # roughly horizontal
    # the ground is visible in the lower image half
    pts, pix = backproject(f.depth, f.intrinsics)
    world = transform_points(f.world_from_camera, pts)
    low = pix // f.intrinsics.width > f.intrinsics.height * 0.6
    assert (np.abs(world[low, 2]) < 0.05).mean() > 0.3


def test_warehouse_grid_labels():
    sim = Simulator("warehouse", seed=2, frames=300, **SMALL)
    tr = sim.render(0).truth
    labels = tr.grid_labels(0.1)
    assert len(labels) > 1000
    assert set(labels.values()) <= {o.class_id for o in sim.scene.objects if not o.dynamic}
    rack = next(o for o in sim.scene.objects if o.class_id == class_id("rack"))
    c = rack.position
    assert labels[(int(np.floor(c[0] / 0.1)), int(np.floor((c[1] + 0.5) / 0.1)))] == class_id("rack")
    assert (int(np.floor(c[0] / 0.1)), int(np.floor((c[1] + 1.5) / 0.1))) not in labels  # the aisle is free
    with_people = tr.grid_labels(0.1, include_dynamic=True)
    assert len(with_people) >= len(labels)


def test_stress_scene_has_5000_objects_and_renders():
    sim = Simulator("stress", seed=0, frames=300, **SMALL)
    assert len(sim.scene.objects) >= 5000
    f = sim.render(50)
    assert f.truth.visible.sum() > 10


def test_sim_uri_options_and_errors():
    src = open_source("sim://office?seed=2&frames=12&size=80x60&parts=1")
    assert len(src) == 12 and src.intrinsics.width == 80 and src.info()["objects_with_parts"] > 0
    frames = list(src)
    assert len(frames) == 12 and frames[0].truth is not None
    assert len(open_source("sim://warehouse?frames=3")) == 3
    for bad in ("sim://moon", "sim://office?colour=1", "sim://office?frames=0", "sim://office?size=big"):
        with pytest.raises(RecordingError, match="sim://"):
            open_source(bad)


def test_recordings_catalogue():
    import semmap_recordings as rec

    cat = rec.catalogue()
    assert rec.DEFAULT == "sim://office" and rec.lookup("office")["uri"] == rec.DEFAULT
    for name in ("fr3_walking_xyz", "fr3_walking_static", "fr3_walking_halfsphere", "fr3_walking_rpy"):
        e = rec.lookup(name)
        assert e["url"].startswith("https://cvg.cit.tum.de/rgbd/dataset/freiburg3/") and e["url"].endswith(".tgz")
        assert e["depth_scale"] == 5000
    for e in cat["builtin"].values():
        assert len(open_source(e["uri"] + "?frames=1&size=32x24")) == 1
    with pytest.raises(KeyError, match="known"):
        rec.lookup("nope")


def test_sim_benchmark_runs():
    from semmap_app.benchmarks import run_area

    figs = run_area("sim", quick=True)
    names = {f.name for f in figs}
    assert {"office render 640x480 median", "warehouse render 640x480 median"} <= names  # stress: full run only
    assert all(f.value > 0 for f in figs)
