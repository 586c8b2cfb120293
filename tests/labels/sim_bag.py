"""A ROS 1 bag made from a sim episode: its scans, the robot's odometry and the people's true
positions as a ``geometry_msgs/PoseArray`` (``/people_poses``, world frame ``odom``), as a bag
with annotated people would carry them. For measuring hindsight tracks against annotations."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vopdata.collectors.bag.testing import _header, _odometry, _open_writer
from vopdata.schema import OBS_DYNAMIC, OBS_X, OBS_Y, ROBOT_X, ROBOT_Y, ROBOT_YAW


def write_episode_bag(path: Path, time_ns, scans, robot, obstacles, range_max: float) -> Path:
    """Write one episode (rows in time order) as ``path`` (.bag): ``/scan`` (beam ``j`` at
    ``-pi + j * 2*pi/N``, the shard's layout), ``/odom`` and ``/people_poses`` (the dynamic
    obstacles present at each scan), all stamped with the sample's time."""
    writer, store, ser = _open_writer(Path(path), "ros1")
    T = store.types
    n_beams = scans.shape[1]
    inc = 2.0 * math.pi / n_beams
    msgs = []
    for i, ns in enumerate(np.asarray(time_ns, np.int64).tolist()):
        r = np.where(np.isfinite(scans[i]), scans[i], np.inf).astype(np.float32)
        m = T["sensor_msgs/msg/LaserScan"](
            header=_header(store, ns, "base_link", True), angle_min=-math.pi,
            angle_max=-math.pi + inc * (n_beams - 1), angle_increment=inc, time_increment=0.0,
            scan_time=0.02, range_min=0.05, range_max=float(range_max), ranges=r,
            intensities=np.zeros(0, np.float32),
        )  # fmt: skip
        msgs.append((ns + 1_000_000, "/scan", ser(m, "sensor_msgs/msg/LaserScan")))
        x, y, yaw = (float(robot[i, k]) for k in (ROBOT_X, ROBOT_Y, ROBOT_YAW))
        q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))  # ROS xyzw, about +z
        msgs.append((ns + 500_000, "/odom", ser(_odometry(T, store, ns, True, x, y, q),
                                                "nav_msgs/msg/Odometry")))  # fmt: skip
        ob = obstacles[i]
        people = ob[(ob[:, OBS_DYNAMIC] == 1) & ~np.isnan(ob[:, OBS_X])]
        point, quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
        poses = [T["geometry_msgs/msg/Pose"](position=point(x=float(p[OBS_X]), y=float(p[OBS_Y]),
                                                            z=0.0),
                                             orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0))
                 for p in people]  # fmt: skip
        pa = T["geometry_msgs/msg/PoseArray"](header=_header(store, ns, "odom", True), poses=poses)
        msgs.append((ns + 300_000, "/people_poses", ser(pa, "geometry_msgs/msg/PoseArray")))
    types = {"/scan": "sensor_msgs/msg/LaserScan", "/odom": "nav_msgs/msg/Odometry",
             "/people_poses": "geometry_msgs/msg/PoseArray"}  # fmt: skip
    msgs.sort(key=lambda m: m[0])
    with writer:
        conns = {t: writer.add_connection(t, ty, typestore=store) for t, ty in types.items()}
        for t, topic, data in msgs:
            writer.write(conns[topic], t, data)
    return Path(path)


def distances_to_annotations(estimates, annotated, robot, near: float = 3.0):
    """Per annotated person within ``near`` m of the robot, the distance (m) to the nearest
    hindsight track of that sample (inf if it has none). ``estimates`` (n, K, F) rows,
    ``annotated`` (n, A, 2) x, y, ``robot`` (n, ROBOT_FIELDS); world frame."""
    ax, ay = annotated[..., 0], annotated[..., 1]  # (n, A)
    ex, ey = estimates[..., OBS_X], estimates[..., OBS_Y]  # (n, K)
    d = np.hypot(ax[:, :, None] - ex[:, None, :], ay[:, :, None] - ey[:, None, :])  # (n, A, K)
    d = np.where(np.isnan(d), np.inf, d).min(axis=2, initial=np.inf)  # (n, A)
    rx, ry = robot[:, ROBOT_X : ROBOT_X + 1], robot[:, ROBOT_Y : ROBOT_Y + 1]
    close = ~np.isnan(ax) & (np.hypot(ax - rx, ay - ry) < near)
    return d[close]


def read_annotations(path: Path, time_ns) -> np.ndarray:
    """The bag's ``/people_poses`` read back by rosbags, as (n, A, 2) world-frame x, y (NaN
    padded) at the samples ``time_ns`` (their header stamps)."""
    from rosbags.highlevel import AnyReader

    by_stamp = {}
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic == "/people_poses"]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            by_stamp[ns] = [(p.position.x, p.position.y) for p in m.poses]
    t = np.asarray(time_ns, np.int64).tolist()
    a = max((len(by_stamp.get(ns, ())) for ns in t), default=0)
    out = np.full((len(t), max(a, 1), 2), np.nan)
    for i, ns in enumerate(t):
        pts = by_stamp.get(ns, ())
        if pts:
            out[i, : len(pts)] = pts
    return out
