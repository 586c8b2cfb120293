"""Synthetic bags for the bag collector's tests and benchmark.

A robot drives past circular posts; its 360-degree LaserScan is cast analytically from the true
pose and the posts, and its Odometry is the true pose at a higher rate. Written with rosbags'
own writers (ROS 1 ``.bag``, ROS 2 sqlite3 or mcap folders).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SynthBag", "cast", "trajectory", "write_synth_bag"]

POSTS = ((1.0, 1.2, 0.25), (2.5, -1.0, 0.4), (-1.5, -1.3, 0.3), (0.5, -2.5, 0.2))


def trajectory(t_s):
    """True world-frame pose (x m, y m, yaw rad) at times ``t_s`` (s): a gentle S curve."""
    t = np.asarray(t_s, dtype=np.float64)
    x = -2.0 + 0.4 * t
    y = 0.3 * np.sin(0.3 * t)
    yaw = np.arctan2(0.09 * np.cos(0.3 * t), 0.4)  # the heading of the path
    return x, y, yaw


def cast(x, y, yaw, angles, posts=POSTS, range_max=10.0):
    """Ranges (m) of beams at robot-frame ``angles`` (rad) from pose (x, y, yaw) to the posts.

    +inf where no post lies within ``range_max``.
    """
    a = yaw + np.asarray(angles, dtype=np.float64)  # world-frame beam directions
    dx, dy = np.cos(a), np.sin(a)
    best = np.full(a.shape, np.inf)
    for px, py, r in posts:
        ox, oy = x - px, y - py
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - r * r
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        hit = (disc >= 0) & (t > 0)
        best = np.where(hit & (t < best), t, best)
    return np.where(best <= range_max, best, np.inf)


@dataclass
class SynthBag:
    """What :func:`write_synth_bag` wrote: the path and the true scan stamps (ns)."""

    path: Path
    scan_time_ns: np.ndarray
    odom_time_ns: np.ndarray
    beams: int
    angle_min: float
    extra: dict = field(default_factory=dict)


def _time(store, ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(store, ns: int, frame: str, ros1: bool):
    h = store.types["std_msgs/msg/Header"]
    return (
        h(seq=0, stamp=_time(store, ns), frame_id=frame)
        if ros1
        else h(stamp=_time(store, ns), frame_id=frame)
    )


def write_synth_bag(
    path: str | Path,
    *,
    fmt: str = "ros1",
    seconds: float = 6.0,
    scan_hz: float = 10.0,
    odom_hz: float = 100.0,
    beams: int = 360,
    angle_min: float = 0.0,
    odom: bool = True,
    gap: tuple[float, float] | None = None,
    duplicates: tuple[int, ...] = (),
    t0_ns: int = 1_700_000_000_000_000_000,
    static: bool = False,
    fov: float = 2.0 * math.pi,
) -> SynthBag:
    """Write a bag with ``/scan`` (LaserScan) and ``/odom`` (Odometry).

    Args:
        path: ``.bag`` file (fmt ``ros1``) or ROS 2 folder (fmt ``sqlite3`` / ``mcap``).
        fmt: ``ros1``, ``sqlite3`` or ``mcap``.
        seconds: duration, s.
        scan_hz: scan rate, Hz (scan stamps are offset from the odometry by 13 ms, so that the
            state is interpolated).
        odom_hz: odometry rate, Hz.
        beams: source beams over ``fov``, beam i at ``angle_min + i * fov / beams``.
        angle_min: rad, robot frame.
        odom: write the odometry topic.
        gap: (start, end) s without scans.
        duplicates: indices of scans written twice with the same header stamp.
        t0_ns: stamp of the first odometry message.
        static: the robot stands at the origin (for the no-odometry case).
        fov: field of view, rad (2*pi: a 360-degree scan).
    """
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    inc = fov / beams
    angles = angle_min + inc * np.arange(beams)
    scan_t = t0_ns + 13_000_000 + np.arange(int(seconds * scan_hz)) * int(1e9 / scan_hz)
    if gap is not None:
        rel = (scan_t - t0_ns) * 1e-9
        scan_t = scan_t[(rel < gap[0]) | (rel >= gap[1])]
    odom_t = t0_ns + np.arange(int(seconds * odom_hz) + 5) * int(1e9 / odom_hz)
    T = store.types
    msgs = []  # (record time ns, topic, bytes)
    for i, ns in enumerate(scan_t.tolist()):
        x, y, yaw = (0.0, 0.0, 0.0) if static else trajectory((ns - t0_ns) * 1e-9)
        r = cast(x, y, yaw, angles).astype(np.float32)
        m = T["sensor_msgs/msg/LaserScan"](
            header=_header(store, ns, "base_link", ros1), angle_min=angle_min,
            angle_max=angle_min + inc * (beams - 1), angle_increment=inc, time_increment=0.0,
            scan_time=1.0 / scan_hz, range_min=0.05, range_max=10.0, ranges=r,
            intensities=np.zeros(0, np.float32),
        )  # fmt: skip
        data = ser(m, "sensor_msgs/msg/LaserScan")
        msgs.append((ns + 1_000_000, "/scan", data))  # recorded 1 ms after the stamp
        if i in duplicates:
            msgs.append((ns + 2_000_000, "/scan", data))
    if odom:
        x, y, yaw = trajectory((odom_t - t0_ns) * 1e-9)
        for k, ns in enumerate(odom_t.tolist()):
            q = T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(yaw[k] / 2), w=math.cos(yaw[k] / 2)
            )  # ROS quaternion order x, y, z, w: a rotation about +z by yaw
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(x[k]), y=float(y[k]), z=0.0),
                orientation=q,
            )
            v3 = T["geometry_msgs/msg/Vector3"]
            m = T["nav_msgs/msg/Odometry"](
                header=_header(store, ns, "odom", ros1), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=v3(x=0.0, y=0.0, z=0.0),
                                                       angular=v3(x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)),
            )  # fmt: skip
            msgs.append((ns + 500_000, "/odom", ser(m, "nav_msgs/msg/Odometry")))
    msgs.sort(key=lambda m: m[0])
    with writer:
        conns = {"/scan": writer.add_connection("/scan", "sensor_msgs/msg/LaserScan",
                                                typestore=store)}  # fmt: skip
        if odom:
            conns["/odom"] = writer.add_connection(
                "/odom", "nav_msgs/msg/Odometry", typestore=store
            )
        for t, topic, data in msgs:
            writer.write(conns[topic], t, data)
    return SynthBag(path, scan_t, odom_t, beams, angle_min)
