"""`semmap run --export-mesh/--export-grid`: the map layers are built and written."""
from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import open3d as o3d


def test_run_exports_obstacle_mesh_and_semantic_grid(tmp_path):
    mesh, grid, map_json = tmp_path / "obstacles.ply", tmp_path / "grid.png", tmp_path / "map.json"
    env = dict(os.environ, SEMMAP_NO_VIEWER="1")
    proc = subprocess.run(
        ["semmap", "run", "sim://warehouse?seed=1&frames=20&size=320x240", "-q",
         "--export-mesh", str(mesh), "--export-grid", str(grid), "--export-map", str(map_json)],
        capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    m = o3d.io.read_triangle_mesh(str(mesh))
    assert len(m.vertices) > 100 and len(m.triangles) > 100
    # The warehouse floor is at z = 0 and racks stand on it: the mesh spans the floor upwards.
    v = np.asarray(m.vertices)
    assert v[:, 2].min() < 0.2 and v[:, 2].max() > 1.0
    legend = json.loads(grid.with_suffix(".json").read_text())
    assert grid.stat().st_size > 0 and legend
    assert (mesh.stat().st_mode & 0o777) == 0o644
    assert json.loads(map_json.read_text())["frames"] == 20
