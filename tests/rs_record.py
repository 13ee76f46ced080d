"""Writing RealSense recordings in tests: frames pushed through an rs.software_device into
rs.recorder. pyrealsense2 is imported on use, so importing this module never skips a test file."""
from __future__ import annotations

import gc
import time


def intrinsics(w, h, fx, fy, cx, cy):
    """rs.intrinsics of a pinhole camera without distortion."""
    import pyrealsense2 as rs

    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = w, h, fx, fy, cx, cy
    i.model, i.coeffs = rs.distortion.none, [0.0] * 5
    return i


def push(sensor, profile, arr, bpp, i):
    """Frame i of a C-ordered image (width arr.shape[1]) to a software sensor, stamped at 30 fps."""
    import pyrealsense2 as rs

    f = rs.software_video_frame()
    f.pixels, f.stride, f.bpp = arr, arr.shape[1] * bpp, bpp
    f.timestamp, f.domain, f.frame_number = i * 1000 / 30, rs.timestamp_domain.hardware_clock, i
    f.profile = profile.as_video_stream_profile()
    sensor.on_video_frame(f)


def record(path, device, n, push_frame, pause=0.02, settle=0.3, sensors=None):
    """Record push_frame(i) for i < n from device to path; sensors: only the first so many."""
    import pyrealsense2 as rs

    rec = rs.recorder(str(path), device)
    rec_sensors = rec.query_sensors()[:sensors]
    for s in rec_sensors:
        s.open(s.get_stream_profiles())
        s.start(lambda f: None)
    for i in range(n):
        push_frame(i)
        time.sleep(pause)  # the recorder's queue drops frames pushed back to back
    time.sleep(settle)
    for s in rec_sensors:
        s.stop()
        s.close()
    del rec, rec_sensors
    gc.collect()  # the recorder writes the file when released
