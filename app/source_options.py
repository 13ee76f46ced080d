"""The robot-log reader's options shared by ``semmap run``, ``info`` and ``eval`` (topics and the
pose frame, see ``semmap_core/sources/rosbag/``); other readers ignore them."""
from __future__ import annotations

from typing import Optional

import typer

PANEL = "Robot logs (ROS .bag / .db3 / .mcap)"


def color_topic_option() -> Optional[str]:
    return typer.Option(None, "--color-topic", help="Colour image topic (Image or CompressedImage)", rich_help_panel=PANEL)


def depth_topic_option() -> Optional[str]:
    return typer.Option(None, "--depth-topic", help="Depth image topic registered to colour (16UC1 mm, 32FC1 m, "
                                                    "compressedDepth)", rich_help_panel=PANEL)


def info_topic_option() -> Optional[str]:
    return typer.Option(None, "--info-topic", help="CameraInfo topic of the colour camera", rich_help_panel=PANEL)


def pose_frame_option() -> Optional[str]:
    return typer.Option(None, "--pose-frame", help="Fixed /tf frame the camera pose is taken in (map, odom, ...) "
                                                   "or an Odometry / PoseStamped topic", rich_help_panel=PANEL)


def source_options(color_topic: str | None, depth_topic: str | None, info_topic: str | None,
                   pose_frame: str | None) -> dict:
    """``open_source`` keyword arguments of the options given (none: every choice automatic)."""
    given = {"color_topic": color_topic, "depth_topic": depth_topic, "info_topic": info_topic, "pose_frame": pose_frame}
    return {k: v for k, v in given.items() if v}
