"""Generic robot logs read with the pure-Python ``rosbags`` library (no ROS install): a ROS1
``.bag``, a ROS2 folder (``metadata.yaml`` + ``.db3`` / ``.mcap``), a bare ``.db3`` / ``.mcap``, or a
manifest (``manifest.toml`` / ``*.manifest.toml``) whose ``bag`` key names one of those.

Streams:
- colour: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or ``sensor_msgs/CompressedImage``
  (jpeg, png); an unmodified colour JPEG is passed on as ``Frame.rgb_jpeg``;
- depth: ``sensor_msgs/Image`` (16UC1 / mono16 in mm, 32FC1 in metres) or ``compressedDepth``
  (the ROS ``compressed_depth_image_transport`` PNG: 16UC1 mm, or 32FC1 quantised inverse depth);
  depth must be registered to colour (same size: an ``aligned_depth_to_color`` topic);
- intrinsics: ``sensor_msgs/CameraInfo`` (K; distortion is ignored, with a warning when not zero);
- poses: ``/tf`` + ``/tf_static``, the chain from a fixed frame (``pose_frame``; default ``map``,
  else ``odom``, else the root of the camera's tree) to the colour image's ``header.frame_id``,
  interpolated at the colour stamp; or ``nav_msgs/Odometry`` / ``geometry_msgs/PoseStamped``
  (``pose_topic``), composed with the static chain from its child frame to the camera when /tf has one.

Colour and depth are paired by ``header.stamp`` as TUM's associate does (greedy by smallest
difference within ``sync_tolerance`` s). Frames are numbered 0.. in colour-stamp order; time is
seconds since the first frame's colour stamp. Topics are chosen automatically when there is one
obvious choice (``info()["picked"]`` says which and why) and with the options ``color_topic``,
``depth_topic``, ``info_topic``, ``pose_frame``, ``pose_topic`` otherwise; an ambiguous choice is an
error listing the candidates.

A RealSense-SDK recording (topics under ``/device_N/``) is left to the RealSense reader. A part of
the log the library cannot read (a broken chunk) is stepped over; the frames in it are counted skips.
"""
from __future__ import annotations

from ..base import register
from .files import LOG_SUFFIXES, MANIFEST_KEYS, is_realsense_log, matches
from .messages import classify, decode_color, decode_depth
from .reader import SYNC_TOLERANCE_S, RosbagSource, Unreadable, _open

__all__ = ["LOG_SUFFIXES", "MANIFEST_KEYS", "SYNC_TOLERANCE_S", "RosbagSource", "Unreadable", "classify",
           "decode_color", "decode_depth", "is_realsense_log", "matches"]

register("rosbag", matches, _open,
         "ROS1 .bag, ROS2 folder/.db3/.mcap robot log (sensor_msgs Image/CompressedImage, CameraInfo, /tf)",
         priority=4)
