"""Detection segmentation (main paper, section 3.4): box -> depth points -> voxel grid -> euclidean
clusters -> the cluster with the best score of eq. 1 -> centre + axis-aligned box, camera frame.

``core`` is the paper's box segmentation (PCL voxel grid and clusters, eq. 1), ``planes`` the floor
(RANSAC a frame, tracked in the map frame), ``steps`` the rules beyond the paper that survived the
step audit, ``segmenter`` the stage (``Segmenter``) that runs them in order.
"""
from __future__ import annotations

from .core import euclidean_clusters, oriented_extent, voxel_downsample
from .planes import fit_ground_plane
from .segmenter import Dropped, Segmenter, segment

__all__ = ["voxel_downsample", "euclidean_clusters", "fit_ground_plane", "oriented_extent", "Segmenter", "Dropped",
           "segment"]
