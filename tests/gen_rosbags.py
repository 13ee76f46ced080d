"""Small robot logs written with rosbags' own writers (ROS1 .bag, ROS2 .db3 / .mcap folders, a
bare .mcap) for the robot-log reader's tests: the frames of gen_recordings (a box before a wall)
on topics a robot records, with every stream's encoding and the poses chosen per test."""
from __future__ import annotations

import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore

import gen_recordings as g

T0 = 1_700_000_000  # s, the first stamp
RATE = 30.0
CAM = "camera_color_optical_frame"
COLOR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
INFO = "/camera/color/camera_info"


def cam_pose(i: int) -> np.ndarray:
    """world_from_camera of frame i: moves along x and turns slowly about the optical axis."""
    a = 0.02 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.01 * i, 0.2, 0.1]
    return T


def quat(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    return tuple(float(v) for v in Rotation.from_matrix(R).as_quat())  # x, y, z, w


@dataclass
class Log:
    """What to write; every field a test may change."""

    n: int = 6
    color: str = "jpeg"  # jpeg, png, rgb8, bgr8, mono8, yuv422 (unsupported)
    depth: str = "16UC1"  # 16UC1, 32FC1, compressedDepth, or a size "WxH" of 16UC1 depth
    info: bool = True
    # tf (odom -> base_link dynamic, base_link -> camera static), odometry (of the camera), odometry-base
    # (of base_link, with the static /tf), posestamped, none
    poses: str = "tf"
    depth_offset_s: float = 0.002  # depth stamps lag colour by this
    # Real frames instead of the generated ones: (BGR, uint16 mm depth, world_from_camera, JPEG bytes
    # or None) each, with their intrinsics (fx, fy, cx, cy); n is then their number.
    frames: list | None = None
    K: tuple | None = None
    chunk_bytes: int | None = None  # ROS1: bz2 chunks of about this size (default: 1 MiB, uncompressed)
    extra: list[tuple[str, str]] = field(default_factory=list)  # more (topic, kind) image topics: color
    # (the colour's encoding), another colour encoding (jpeg, ...), or depth (16UC1)


def _write_ros1(path: Path, items: list, chunk_bytes: int | None = None) -> None:
    from rosbags.rosbag1 import Writer

    ts = typestore(True)
    w = Writer(path)
    if chunk_bytes:  # small bz2 chunks: a corrupt byte breaks exactly one (bz2 checks a CRC)
        w.chunk_threshold = chunk_bytes
        w.set_compression(Writer.CompressionFormat.BZ2)
    with w:
        conns = {}
        for topic, typ, t_ns, msg in items:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t_ns, ts.serialize_ros1(msg, typ))


def _write_ros2(path: Path, items: list, storage: str) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore(False)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, typ, t_ns, msg in items:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t_ns, ts.serialize_cdr(msg, typ))


def typestore(ros1: bool):
    """The ROS1 store has no tf2_msgs: TFMessage is added from its message definition."""
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def messages(spec: Log, ros1: bool) -> list:
    ts = typestore(ros1)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]

    def header(t: float, frame: str = CAM):
        sec = int(t)
        stamp = Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame) if ros1 else \
            T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def image(t, arr, enc, frame=CAM):
        h, w = arr.shape[:2]
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return T["sensor_msgs/msg/Image"](header=header(t, frame), height=h, width=w, encoding=enc, is_bigendian=0,
                                          step=data.size // h, data=data)

    def compressed(t, data: bytes, fmt, frame=CAM):
        return T["sensor_msgs/msg/CompressedImage"](header=header(t, frame), format=fmt,
                                                    data=np.frombuffer(data, np.uint8).copy())

    def color_msg(t, bgr, kind):
        if kind == "jpeg":
            return "sensor_msgs/msg/CompressedImage", compressed(t, g.jpeg(bgr), "jpeg")
        if kind == "png":
            return "sensor_msgs/msg/CompressedImage", compressed(t, g.png(bgr), "bgr8; png compressed bgr8")
        if kind == "rgb8":
            return "sensor_msgs/msg/Image", image(t, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), "rgb8")
        if kind == "bgr8":
            return "sensor_msgs/msg/Image", image(t, bgr, "bgr8")
        if kind == "mono8":
            return "sensor_msgs/msg/Image", image(t, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), "mono8")
        return "sensor_msgs/msg/Image", image(t, bgr[:, :, :2].copy(), kind)  # e.g. yuv422: 2 bytes a pixel

    def depth_msg(t, mm, kind):
        if kind == "32FC1":
            return "sensor_msgs/msg/Image", image(t, mm.astype(np.float32) / 1000.0, "32FC1")
        if kind == "compressedDepth32":  # 32FC1: quantised inverse depth v = qa / z + qb in a 16-bit PNG
            qa, qb = 100.0 * 101.0, 1.0 - 100.0 * 101.0 / 10.0  # depth_quantization 100, depth_max 10 m
            z = mm.astype(np.float64) / 1000.0
            v = np.where(z > 0, np.round(qa / np.where(z > 0, z, 1.0) + qb), 0).astype(np.uint16)
            data = struct.pack("<iff", 0, qa, qb) + g.png(v)
            return "sensor_msgs/msg/CompressedImage", compressed(t, data, "32FC1; compressedDepth png")
        if kind == "compressedDepth":  # compressed_depth_image_transport: 12-byte header, then the PNG
            data = struct.pack("<iff", 0, 0.0, 0.0) + g.png(mm)
            return "sensor_msgs/msg/CompressedImage", compressed(t, data, "16UC1; compressedDepth png")
        if "x" in kind:
            w, h = (int(v) for v in kind.split("x"))
            return "sensor_msgs/msg/Image", image(t, cv2.resize(mm, (w, h), interpolation=cv2.INTER_NEAREST), "16UC1")
        return "sensor_msgs/msg/Image", image(t, mm, "16UC1")

    def transform(t, parent, child, M):
        q = quat(M[:3, :3])
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
        return T["geometry_msgs/msg/TransformStamped"](header=header(t, parent), child_frame_id=child, transform=tr)

    def pose(M):
        q = quat(M[:3, :3])
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
                                           orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))

    base_from_cam = np.eye(4)
    base_from_cam[:3, 3] = [0.1, 0.0, 0.3]
    fx, fy, cx, cy = spec.K or g.K
    n = len(spec.frames) if spec.frames is not None else spec.n

    def frame(i: int):
        if spec.frames is not None:
            return spec.frames[i]
        bgr, mm = g.image_pair(i)
        return bgr, mm, cam_pose(i), None
    items = []
    tf = "tf2_msgs/msg/TFMessage"
    if spec.poses in ("tf", "odometry-base"):
        items.append(("/tf_static", tf, T0 * 10**9, T[tf](transforms=[transform(T0, "base_link", CAM, base_from_cam)])))
    for i in range(n):
        t = T0 + i / RATE
        t_ns = int(round(t * 1e9))
        bgr, mm, world_from_cam, jpeg = frame(i)
        if jpeg is not None and spec.color == "jpeg":
            typ, msg = "sensor_msgs/msg/CompressedImage", compressed(t, jpeg, "jpeg")
        else:
            typ, msg = color_msg(t, bgr, spec.color)
        items.append((COLOR + ("/compressed" if typ.endswith("CompressedImage") else ""), typ, t_ns, msg))
        for topic, kind in spec.extra:
            typ2, msg2 = depth_msg(t, mm, "16UC1") if kind == "depth" else \
                color_msg(t, bgr, spec.color if kind == "color" else kind)
            items.append((topic, typ2, t_ns, msg2))
        td = t + spec.depth_offset_s
        typ, msg = depth_msg(td, mm, spec.depth)
        items.append((DEPTH + ("/compressedDepth" if spec.depth.startswith("compressedDepth") else ""), typ,
                      int(round(td * 1e9)), msg))
        if spec.info:
            K = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float)
            kw = dict(D=np.zeros(5), K=K, R=np.eye(3).ravel(), P=np.zeros(12)) if ros1 else \
                dict(d=np.zeros(5), k=K, r=np.eye(3).ravel(), p=np.zeros(12))
            info = T["sensor_msgs/msg/CameraInfo"](header=header(t), height=bgr.shape[0], width=bgr.shape[1], distortion_model="plumb_bob",
                                                   binning_x=0, binning_y=0,
                                                   roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                                                            width=0, do_rectify=False),
                                                   **kw)
            items.append((INFO, "sensor_msgs/msg/CameraInfo", t_ns, info))
        world_from_base = world_from_cam @ np.linalg.inv(base_from_cam)
        if spec.poses == "tf":
            items.append(("/tf", tf, t_ns, T[tf](transforms=[transform(t, "odom", "base_link", world_from_base)])))
        elif spec.poses in ("odometry", "odometry-base"):  # of the camera, or of base_link (+ /tf_static)
            cov = np.zeros(36)
            twist = T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                                   angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0)), covariance=cov)
            base = spec.poses == "odometry-base"
            msg = T["nav_msgs/msg/Odometry"](header=header(t, "odom"), child_frame_id="base_link" if base else CAM,
                                             pose=T["geometry_msgs/msg/PoseWithCovariance"](
                                                 pose=pose(world_from_base if base else world_from_cam), covariance=cov),
                                             twist=twist)
            items.append(("/odom", "nav_msgs/msg/Odometry", t_ns, msg))
        elif spec.poses == "posestamped":
            items.append(("/camera_pose", "geometry_msgs/msg/PoseStamped", t_ns,
                          T["geometry_msgs/msg/PoseStamped"](header=header(t, "map"), pose=pose(world_from_cam))))
    items.sort(key=lambda x: x[2])
    return items


def write(path: Path, kind: str, spec: Log | None = None) -> Path:
    """Write a log: ``kind`` "ros1" (``path`` a .bag), "db3" / "mcap" (``path`` a rosbag2 folder) or
    "bare-mcap" (``path`` a .mcap file). Returns what to open."""
    spec = spec or Log()
    if kind == "ros1":
        _write_ros1(path, messages(spec, ros1=True), spec.chunk_bytes)
        return path
    if kind == "bare-mcap":
        folder = path.with_suffix("")
        _write_ros2(folder, messages(spec, ros1=False), "mcap")
        shutil.move(str(next(folder.glob("*.mcap"))), path)
        shutil.rmtree(folder)
        return path
    _write_ros2(path, messages(spec, ros1=False), kind)
    return path


def break_chunk(bag: Path, frame: int) -> None:
    """Overwrite 16 bytes in the middle of the ROS1 chunk that holds frame ``frame``'s colour."""
    from rosbags.rosbag1 import Reader

    t = int(round((T0 + frame / RATE) * 1e9))
    with Reader(bag) as r:
        pos = next(c.pos for c in r.chunk_infos if c.start_time <= t <= c.end_time)
        chunk = r.chunks[pos]
    data = bytearray(bag.read_bytes())
    mid = chunk.datapos + chunk.datasize // 2
    data[mid:mid + 16] = bytes(16)
    bag.write_bytes(bytes(data))
