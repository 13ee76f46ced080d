"""Dense obstacle layer: every frame's depth integrated with its pose into a TSDF.

The main paper keeps a dense obstacle map beside the object map (it used RTAB-Map). Here it is an
Open3D ``o3d.t.geometry.VoxelBlockGrid`` (the legacy ``ScalableTSDFVolume`` returns empty
meshes in open3d 0.20). Pixels of dynamic objects can be left out so that walking people do
not smear into the map: inside the box of each dynamic tracked detection, the pixels whose
depth lies within the depth range of its segment's points (the whole box when it has no
segment) are dropped before integration. Depth is integrated every ``stride``-th pixel, a wider
camera's at a larger stride (``working_width``): the cost per frame does not grow with the camera.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ObstaclesConfig
from ..errors import SemmapError
from ..frame import Detection, Frame, Segment
from ..geometry import pixel_bounds

# 8^3 voxels per block: 16^3 blocks reserve ~80 kB each, gigabytes for a few 10^4 blocks
_BLOCK_RES = 8
_SEGMENT_MARGIN = 0.15  # m beyond a dynamic segment's depth range that is still masked


def dynamic_mask(frame: Frame, tracked: list[Detection], segments: list[Segment]) -> np.ndarray:
    """(H, W) bool: pixels of the frame's dynamic objects."""
    h, w = frame.depth.shape
    mask = np.zeros((h, w), bool)
    seg_of = {id(s.detection): s for s in segments}
    seg_by_box = {tuple(np.round(s.detection.box, 3)): s for s in segments}
    for det in tracked:
        if not det.dynamic:
            continue
        x0, y0, x1, y1 = (int(c) for c in pixel_bounds(det.box, w, h))
        if x1 <= x0 or y1 <= y0:
            continue
        seg = seg_of.get(id(det)) or seg_by_box.get(tuple(np.round(det.box, 3)))
        if seg is None or len(seg.points) == 0:
            mask[y0:y1, x0:x1] = True
            continue
        z0 = float(seg.points[:, 2].min()) - _SEGMENT_MARGIN
        z1 = float(seg.points[:, 2].max()) + _SEGMENT_MARGIN
        sub = frame.depth[y0:y1, x0:x1]
        mask[y0:y1, x0:x1] |= (sub >= z0) & (sub <= z1)
    return mask


class ObstacleLayer:
    """TSDF obstacle map. ``integrate`` per frame; ``points()``/``mesh()`` extract; ``export``."""

    def __init__(self, cfg: ObstaclesConfig):
        import open3d as o3d
        import open3d.core as o3c

        self.cfg = cfg
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=float(cfg.voxel_size), block_resolution=_BLOCK_RES,
            block_count=int(cfg.block_count), device=o3c.Device("CPU:0"))
        self.frames = 0
        self.masked_pixels = 0
        self.skipped = 0  # frames without a pose

    def __deepcopy__(self, memo):
        """Snapshots for replay: the voxel grid is copied through its own npz format."""
        import copy
        import tempfile

        import open3d as o3d

        new = copy.copy(self)
        with tempfile.TemporaryDirectory() as tmp:
            f = str(Path(tmp) / "vbg.npz")
            self.vbg.save(f)
            new.vbg = o3d.t.geometry.VoxelBlockGrid.load(f)
        return new

    def stride_for(self, width: int) -> int:
        """The pixel stride for an image ``width`` px wide: ``stride``, larger when the image is
        wider than ``working_width`` (so an HD camera costs what a VGA one does)."""
        s, ww = int(self.cfg.stride), int(self.cfg.working_width)
        return max(s, -(-int(width) // ww)) if ww > 0 else s

    def integrate(self, frame: Frame, exclude: np.ndarray | None = None) -> bool:
        """Integrate one frame; False (and counted) when it has no pose."""
        if frame.world_from_camera is None:
            self.skipped += 1
            return False
        import open3d as o3d
        import open3d.core as o3c

        c = self.cfg
        s = self.stride_for(frame.depth.shape[1])
        depth = frame.depth
        if exclude is not None and exclude.any():
            depth = depth.copy()
            depth[exclude] = 0.0
            self.masked_pixels += int(exclude.sum())
        d = np.ascontiguousarray(depth[::s, ::s], dtype=np.float32)
        rgb = np.ascontiguousarray(frame.rgb[::s, ::s], dtype=np.float32) / 255.0
        intr = frame.intrinsics
        # Sampling every s-th pixel from pixel 0 scales the pinhole exactly by 1/s.
        K = o3c.Tensor(np.array([[intr.fx / s, 0, intr.cx / s], [0, intr.fy / s, intr.cy / s], [0, 0, 1]]))
        E = o3c.Tensor(np.linalg.inv(frame.world_from_camera).astype(np.float64))
        dimg, cimg = o3d.t.geometry.Image(o3c.Tensor(d)), o3d.t.geometry.Image(o3c.Tensor(rgb))
        trunc = max(c.truncation / c.voxel_size, 1.0)
        blocks = self.vbg.compute_unique_block_coordinates(dimg, K, E, 1.0, float(c.max_depth), trunc)
        self.vbg.integrate(blocks, dimg, cimg, K, K, E, 1.0, float(c.max_depth), trunc)
        self.frames += 1
        return True

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface points (N, 3) float32 and colours (N, 3) uint8 of the TSDF zero crossing."""
        if self.frames == 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
        pc = self.vbg.extract_point_cloud(weight_threshold=1.0)
        if "positions" not in pc.point or len(pc.point.positions) == 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
        pts = pc.point.positions.numpy().astype(np.float32)
        col = (np.clip(pc.point.colors.numpy(), 0, 1) * 255).astype(np.uint8) if "colors" in pc.point else \
            np.full((len(pts), 3), 200, np.uint8)
        return pts, col

    def mesh(self):
        """Legacy ``o3d.geometry.TriangleMesh`` of the TSDF (empty before any frame)."""
        import open3d as o3d

        if self.frames == 0:
            return o3d.geometry.TriangleMesh()
        return self.vbg.extract_triangle_mesh(weight_threshold=1.0).to_legacy()

    def export(self, path: str | Path) -> Path:
        """Write the mesh as PLY (atomically: a temporary file renamed)."""
        p = Path(path)
        if p.suffix.lower() != ".ply":
            raise SemmapError(f"{p}: the obstacle mesh is written as .ply")
        p.parent.mkdir(parents=True, exist_ok=True)
        import open3d as o3d

        tmp = p.with_name(p.stem + ".tmp.ply")
        if not o3d.io.write_triangle_mesh(str(tmp), self.mesh()):
            raise SemmapError(f"{p}: cannot write the obstacle mesh")
        tmp.replace(p)
        return p
