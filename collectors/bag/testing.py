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

__all__ = [
    "SynthBag", "cast", "cloud_points", "tilt", "trajectory", "write_cloud_bag", "write_synth_bag",
]  # fmt: skip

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


# People walking past (x0 m, y0 m, vx m/s, vy m/s, radius m), world frame.
PEOPLE = ((2.0, 1.5, -0.3, -0.2, 0.25), (-1.0, 2.2, 0.5, -0.4, 0.25))


def people_at(t_s: float) -> tuple[tuple[float, float, float], ...]:
    """The people's circles (x, y, radius) at time ``t_s`` (s), world frame."""
    return tuple((x0 + vx * t_s, y0 + vy * t_s, r) for x0, y0, vx, vy, r in PEOPLE)


def _track_messages(store, ns: int, t_s: float, ros1: bool, kind: str, frame: str,
                    stamp_ns: int | None = None):  # fmt: skip
    """(topic, type, message) of the people's tracks at ``t_s``, in ``frame``; their header
    stamp ``stamp_ns`` (None: ``ns``)."""
    T = store.types
    pts = []
    x, y, yaw = trajectory(t_s)
    c, s = math.cos(yaw), math.sin(yaw)
    for x0, y0, vx, vy, _ in PEOPLE:
        px, py = x0 + vx * t_s, y0 + vy * t_s
        if frame == "base_link":  # world -> robot frame at the robot's true pose
            dx, dy = px - x, py - y
            px, py = c * dx + s * dy, -s * dx + c * dy
            vx, vy = c * vx + s * vy, -s * vx + c * vy  # the robot's own motion left out
        pts.append((px, py, vx, vy))
    h = _header(store, ns if stamp_ns is None else stamp_ns, frame, ros1)
    point, quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def pose(px, py):
        return T["geometry_msgs/msg/Pose"](position=point(x=px, y=py, z=0.0),
                                           orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0))  # fmt: skip

    if kind == "pose_array":
        return [("/people_poses", "geometry_msgs/msg/PoseArray",
                 T["geometry_msgs/msg/PoseArray"](header=h, poses=[pose(*p[:2]) for p in pts]))]  # fmt: skip
    if kind == "people":
        person = T["people_msgs/msg/Person"]
        people = [person(name=f"p{k}", position=point(x=p[0], y=p[1], z=0.0),
                         velocity=point(x=p[2], y=p[3], z=0.0), reliability=1.0, tagnames=[],
                         tags=[]) for k, p in enumerate(pts)]  # fmt: skip
        return [("/people", "people_msgs/msg/People", T["people_msgs/msg/People"](header=h,
                                                                                people=people))]  # fmt: skip
    return [(f"/person_{k}/pose", "geometry_msgs/msg/PoseStamped",
             T["geometry_msgs/msg/PoseStamped"](header=h, pose=pose(*p[:2])))
            for k, p in enumerate(pts)]  # fmt: skip


DEPTH_F = 40.0  # px: the synthetic depth camera's focal length (64 x 48 image)


def depth_image() -> np.ndarray:
    """(48, 64) float32 z-depth, m: a ramp 2 m + 2 cm per column, with a 5 x 6 hole (NaN)."""
    z = (2.0 + 0.02 * np.arange(64, dtype=np.float32))[None, :].repeat(48, axis=0)
    z[20:25, 30:36] = np.nan
    return z


def _tf_messages(store, ros1: bool, mount, kind: str, scan_t):
    """(record ns, topic, type, message) recording the laser's mount on base_link."""
    T = store.types
    v3, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]

    def tr(ns, parent, child, x, y, z, yaw):
        return T["geometry_msgs/msg/TransformStamped"](
            header=_header(store, ns, parent, ros1), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=v3(x=x, y=y, z=z),
                rotation=quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
        )  # fmt: skip

    from rosbags.typesys import get_types_from_msg

    x, y, yaw = mount
    t0 = int(scan_t[0]) - 5_000_000
    name = "tf2_msgs/msg/TFMessage" if kind == "tf_static" else "tf/msg/tfMessage"
    if name not in T:  # the legacy type, and tf2_msgs where the store lacks it, from text
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", name))
    if kind == "tf_static":
        m = T["tf2_msgs/msg/TFMessage"](transforms=[tr(t0, "base_link", "laser", x, y, 0.3, yaw)])
        return [(t0, "/tf_static", "tf2_msgs/msg/TFMessage", m)]
    out = []
    for ns in range(t0, int(scan_t[-1]), 100_000_000):  # base_link -> mast -> laser, at 10 Hz
        edges = [tr(ns, "base_link", "mast", x / 2, 0.0, 0.2, 0.0),
                 tr(ns, "mast", "laser", x / 2, y, 0.1, yaw)]  # fmt: skip
        out.append((ns, "/tf", "tf/msg/tfMessage", T["tf/msg/tfMessage"](transforms=edges)))
    return out


def _open_writer(path: Path, fmt: str):
    """A rosbags writer of ``fmt`` at ``path``, its typestore and serialiser."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        return Writer1(path), store, ser
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=9, storage_plugin=plugin), store, ser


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
    tracks: str | None = None,
    tracks_frame: str = "odom",
    tracks_stamp_ns: int | None = None,
    mount: tuple[float, float, float] | None = None,
    tf: str = "tf_static",
    depth: str | None = None,
) -> SynthBag:
    """Write a bag with ``/scan`` (LaserScan) and ``/odom`` (Odometry), maybe with people.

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
        tracks: with people walking (:func:`people_at`, seen in the scan), their tracks at 10 Hz
            as ``"pose_array"`` (``/people_poses``), ``"people"`` (``people_msgs/People`` on
            ``/people``) or ``"pose_stamped"`` (``/person_K/pose``); None: no people.
        tracks_frame: the tracks' frame: ``"odom"`` (world) or ``"base_link"`` (robot).
        tracks_stamp_ns: every track message's header stamp (None: its true time; 0: unset,
            as a leg tracker that leaves its PoseArray headers empty records them).
        mount: (x m, y m, yaw rad) of the scanner (frame ``laser``) on ``base_link``; its scans
            are cast from there. None: the scan frame is ``base_link``.
        tf: how the mount is recorded: ``"tf_static"`` (one tf2_msgs/TFMessage on /tf_static)
            or ``"tf_legacy"`` (tf/tfMessage on /tf at 10 Hz, through a ``mast`` frame).
        depth: ``"16UC1"`` or ``"32FC1"``: 15 Hz depth images (:func:`depth_image`) on
            ``/camera/depth/image_raw`` with a CameraInfo beside them; None: no depth.
    """
    path = Path(path)
    ros1 = fmt == "ros1"
    writer, store, ser = _open_writer(path, fmt)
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
        t_s = (ns - t0_ns) * 1e-9
        if mount is not None:  # the laser's own world pose
            x += math.cos(yaw) * mount[0] - math.sin(yaw) * mount[1]
            y += math.sin(yaw) * mount[0] + math.cos(yaw) * mount[1]
            yaw += mount[2]
        r = cast(x, y, yaw, angles, posts=POSTS + (people_at(t_s) if tracks else ())).astype(
            np.float32
        )
        frame = "base_link" if mount is None else "laser"
        m = T["sensor_msgs/msg/LaserScan"](
            header=_header(store, ns, frame, ros1), angle_min=angle_min,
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
            # ROS quaternion order x, y, z, w: a rotation about +z by yaw
            q = (0.0, 0.0, math.sin(yaw[k] / 2), math.cos(yaw[k] / 2))
            m = _odometry(T, store, ns, ros1, x[k], y[k], q)
            msgs.append((ns + 500_000, "/odom", ser(m, "nav_msgs/msg/Odometry")))
    types = {"/scan": "sensor_msgs/msg/LaserScan"}
    if odom:
        types["/odom"] = "nav_msgs/msg/Odometry"
    if tracks:
        from vopdata.collectors.bag.tracks import PEOPLE_MSGS

        if tracks == "people":
            from rosbags.typesys import get_types_from_msg

            for name, text in PEOPLE_MSGS.items():
                store.register(get_types_from_msg(text, name))
        track_t = t0_ns + 7_000_000 + np.arange(int(seconds * 10) + 1) * 100_000_000
        for ns in track_t.tolist():
            for topic, typ, m in _track_messages(store, ns, (ns - t0_ns) * 1e-9, ros1, tracks,
                                                 tracks_frame, tracks_stamp_ns):  # fmt: skip
                types[topic] = typ
                msgs.append((ns + 300_000, topic, ser(m, typ)))
    if depth:
        info = T["sensor_msgs/msg/CameraInfo"]
        kmat = np.array([DEPTH_F, 0, 31.5, 0, DEPTH_F, 23.5, 0, 0, 1], np.float64)
        kw = {"K": kmat, "D": np.zeros(0), "R": np.eye(3).ravel(), "P": np.zeros(12)} if ros1 else {
            "k": kmat, "d": np.zeros(0), "r": np.eye(3).ravel(), "p": np.zeros(12)}  # fmt: skip
        cam = info(header=_header(store, t0_ns, "camera", ros1), height=48, width=64,
                   distortion_model="plumb_bob", binning_x=0, binning_y=0,
                   roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                              width=0, do_rectify=False), **kw)  # fmt: skip
        types["/camera/depth/camera_info"] = "sensor_msgs/msg/CameraInfo"
        msgs.append((t0_ns, "/camera/depth/camera_info", ser(cam, "sensor_msgs/msg/CameraInfo")))
        types["/camera/depth/image_raw"] = "sensor_msgs/msg/Image"
        for ns in range(t0_ns + 3_000_000, int(scan_t[-1]) + 70_000_000, 66_666_667):
            z = depth_image()
            if depth == "16UC1":
                data = np.where(np.isnan(z), 0, np.rint(z * 1000)).astype("<u2")
            else:
                data = z.astype("<f4")
            img = T["sensor_msgs/msg/Image"](
                header=_header(store, ns, "camera", ros1), height=48, width=64, encoding=depth,
                is_bigendian=0, step=64 * data.itemsize,
                data=np.frombuffer(data.tobytes(), np.uint8))  # fmt: skip
            msgs.append((ns + 500_000, "/camera/depth/image_raw",
                         ser(img, "sensor_msgs/msg/Image")))  # fmt: skip
    if mount is not None:
        for t_rec, topic, typ, m in _tf_messages(store, ros1, mount, tf, scan_t):
            types[topic] = typ
            msgs.append((t_rec, topic, ser(m, typ)))
    msgs.sort(key=lambda m: m[0])
    with writer:
        conns = {t: writer.add_connection(t, ty, typestore=store) for t, ty in types.items()}
        for t, topic, data in msgs:
            writer.write(conns[topic], t, data)
    return SynthBag(path, scan_t, odom_t, beams, angle_min)


# --- point clouds ----------------------------------------------------------------------------

SENSOR_HEIGHT = 0.4  # m above the floor: rays below the horizon meet the floor


def tilt(t_s):
    """True roll and pitch (rad) of the robot at times ``t_s`` (s): a slow rocking."""
    t = np.asarray(t_s, dtype=np.float64)
    return 0.05 * np.cos(0.3 * t), 0.08 * np.sin(0.5 * t)


def quaternion_zyx(yaw, pitch, roll):
    """ROS quaternion (x, y, z, w) of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=-1)  # fmt: skip


def _rot_tilt(roll: float, pitch: float) -> np.ndarray:
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return ry @ rx


def cloud_points(x, y, yaw, roll, pitch, azimuths, elevations, range_max=10.0):
    """Points (P, 3) of the tilted sensor (its own frame) seeing the posts and the floor.

    Rays are chosen level: azimuth ``azimuths`` (robot frame, rad) and elevation ``elevations``
    (rad) after the tilt is undone, so a levelled point at elevation 0 lies exactly on the
    azimuth of its ray. Posts are infinitely tall; a ray below the horizon meets the floor
    ``SENSOR_HEIGHT`` below, unless a post is nearer. Rays that meet nothing within
    ``range_max`` (horizontally) return no point.
    """
    az = np.asarray(azimuths, dtype=np.float64)
    pts = []
    t_h = cast(x, y, yaw, az, range_max=range_max)  # (A,) horizontal distance to a post
    for e in elevations:
        h = t_h.copy()
        if e < 0:
            h = np.minimum(h, SENSOR_HEIGHT / math.tan(-e))  # the floor is nearer
        ok = np.isfinite(h) & (h <= range_max)
        r = h[ok] / math.cos(e)  # along the ray
        d = np.stack([math.cos(e) * np.cos(az[ok]), math.cos(e) * np.sin(az[ok]),
                      np.full(ok.sum(), math.sin(e))], axis=1)  # fmt: skip
        pts.append(r[:, None] * d)  # (a, 3) levelled frame
    level = np.concatenate(pts)
    return level @ _rot_tilt(roll, pitch)  # p_sensor = R_tilt.T @ p_level, row-wise


def write_cloud_bag(
    path: str | Path,
    *,
    fmt: str = "ros1",
    seconds: float = 3.0,
    cloud_hz: float = 10.0,
    odom_hz: float = 100.0,
    azimuths: int = 360,
    elevations_deg: tuple[float, ...] = (-30.0, -2.0, 0.0, 2.0, 15.0),
    imu: bool = False,
    float64: bool = False,
    big_endian: bool = False,
    nonfinite: int = 0,
    empty: tuple[int, ...] = (),
    t0_ns: int = 1_700_000_000_000_000_000,
    livox: bool = False,
) -> SynthBag:
    """Write a bag with ``/points`` (PointCloud2), ``/odom`` (Odometry) and maybe ``/imu``.

    The robot drives :func:`trajectory` and rocks by :func:`tilt`. Without ``imu`` the odometry
    orientation carries the tilt; with it the odometry is level (yaw only) and ``/imu`` (200 Hz)
    carries the tilt, its yaw 0.7 rad off the odometry's (an IMU's own heading reference).

    Args:
        azimuths: rays per elevation ring, at ``-pi + k * 2*pi / azimuths`` (levelled).
        elevations_deg: elevation rings (levelled), degrees.
        float64: x, y, z as FLOAT64 (else FLOAT32); an intensity and a ring field follow them.
        big_endian: encode the points big-endian (``is_bigendian``).
        nonfinite: NaN points appended to every cloud (then ``is_dense`` is false).
        empty: indices of clouds written with no points.
        livox: write the clouds as ``livox_ros_driver2/msg/CustomMsg`` on ``/livox/lidar``
            (registered from its text) instead.
    """
    from vopdata.schema import beam_angles

    path = Path(path)
    ros1 = fmt == "ros1"
    writer, store, ser = _open_writer(path, fmt)
    if livox:
        from rosbags.typesys import get_types_from_msg

        from vopdata.collectors.bag.cloud import LIVOX_MSGS

        for name, text in LIVOX_MSGS.items():
            store.register(get_types_from_msg(text, name))
    T = store.types
    order = ">" if big_endian else "<"
    f, size = ("f8", 8) if float64 else ("f4", 4)
    point_dt = np.dtype({"names": ["x", "y", "z", "intensity", "ring"],
                         "formats": [order + f] * 3 + [order + "f4", order + "u2"],
                         "offsets": [0, size, 2 * size, 3 * size + 4, 3 * size + 8],
                         "itemsize": 3 * size + 12})  # fmt: skip
    pf = T["sensor_msgs/msg/PointField"]
    datatype = 8 if float64 else 7
    fields = [pf(name="x", offset=0, datatype=datatype, count=1),
              pf(name="y", offset=size, datatype=datatype, count=1),
              pf(name="z", offset=2 * size, datatype=datatype, count=1),
              pf(name="intensity", offset=3 * size + 4, datatype=7, count=1),
              pf(name="ring", offset=3 * size + 8, datatype=4, count=1)]  # fmt: skip
    az = beam_angles(azimuths)
    elev = np.radians(elevations_deg)
    cloud_t = t0_ns + 13_000_000 + np.arange(int(seconds * cloud_hz)) * int(1e9 / cloud_hz)
    odom_t = t0_ns + np.arange(int(seconds * odom_hz) + 5) * int(1e9 / odom_hz)
    msgs = []
    for i, ns in enumerate(cloud_t.tolist()):
        ts = (ns - t0_ns) * 1e-9
        (x, y, yaw), (roll, pitch) = trajectory(ts), tilt(ts)
        p = np.zeros((0, 3)) if i in empty else cloud_points(x, y, yaw, roll, pitch, az, elev)
        if nonfinite and i not in empty:
            p = np.concatenate([p, np.full((nonfinite, 3), np.nan)])
        rec = np.zeros(len(p), dtype=point_dt)
        rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
        rec["intensity"], rec["ring"] = 100.0, 7
        if livox:
            msgs.append((ns + 1_000_000, "/livox/lidar", ser(_livox(store, ns, ros1, p),
                                                             LIVOX)))  # fmt: skip
            continue
        m = T["sensor_msgs/msg/PointCloud2"](
            header=_header(store, ns, "base_link", ros1), height=1, width=len(p), fields=fields,
            is_bigendian=big_endian, point_step=point_dt.itemsize,
            row_step=point_dt.itemsize * len(p),
            data=np.frombuffer(rec.tobytes(), np.uint8), is_dense=not nonfinite,
        )  # fmt: skip
        msgs.append((ns + 1_000_000, "/points", ser(m, "sensor_msgs/msg/PointCloud2")))
    ox, oy, oyaw = trajectory((odom_t - t0_ns) * 1e-9)
    oroll, opitch = tilt((odom_t - t0_ns) * 1e-9)
    q = quaternion_zyx(oyaw, 0 * opitch, 0 * oroll) if imu else quaternion_zyx(oyaw, opitch, oroll)
    for k, ns in enumerate(odom_t.tolist()):
        msgs.append((ns + 500_000, "/odom", ser(_odometry(T, store, ns, ros1, ox[k], oy[k], q[k]),
                                                "nav_msgs/msg/Odometry")))  # fmt: skip
    if imu:
        imu_t = t0_ns + np.arange(int(seconds * 200) + 10) * 5_000_000
        imu_s = (imu_t - t0_ns) * 1e-9
        iroll, ipitch = tilt(imu_s)
        iq = quaternion_zyx(trajectory(imu_s)[2] + 0.7, ipitch, iroll)
        v3 = T["geometry_msgs/msg/Vector3"]
        for k, ns in enumerate(imu_t.tolist()):
            m = T["sensor_msgs/msg/Imu"](
                header=_header(store, ns, "imu_link", ros1),
                orientation=T["geometry_msgs/msg/Quaternion"](x=iq[k, 0], y=iq[k, 1],
                                                              z=iq[k, 2], w=iq[k, 3]),
                orientation_covariance=np.zeros(9), angular_velocity=v3(x=0.0, y=0.0, z=0.0),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=v3(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9),
            )  # fmt: skip
            msgs.append((ns + 200_000, "/imu", ser(m, "sensor_msgs/msg/Imu")))
    msgs.sort(key=lambda m: m[0])
    types = {"/odom": "nav_msgs/msg/Odometry", "/imu": "sensor_msgs/msg/Imu"}
    types.update({"/livox/lidar": LIVOX} if livox else {"/points": "sensor_msgs/msg/PointCloud2"})
    with writer:
        conns = {t: writer.add_connection(t, ty, typestore=store) for t, ty in types.items()
                 if t != "/imu" or imu}  # fmt: skip
        for t, topic, data in msgs:
            writer.write(conns[topic], t, data)
    return SynthBag(path, cloud_t, odom_t, azimuths, -math.pi)


LIVOX = "livox_ros_driver2/msg/CustomMsg"


def _livox(store, ns: int, ros1: bool, p: np.ndarray):
    """A Livox CustomMsg of points ``p`` (P, 3), m, one offset_time per point."""
    T = store.types
    point = T["livox_ros_driver2/msg/CustomPoint"]
    pts = [point(offset_time=k, x=float(a), y=float(b), z=float(c), reflectivity=100, tag=0,
                 line=k % 4) for k, (a, b, c) in enumerate(p.tolist())]  # fmt: skip
    return T[LIVOX](header=_header(store, ns, "base_link", ros1), timebase=ns,
                    point_num=len(pts), lidar_id=0, rsvd=np.zeros(3, np.uint8), points=pts)  # fmt: skip


def _odometry(T, store, ns: int, ros1: bool, x: float, y: float, q) -> object:
    """A nav_msgs/Odometry at pose (x, y) with ROS quaternion ``q`` (x, y, z, w), zero twist."""
    v3 = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return T["nav_msgs/msg/Odometry"](
        header=_header(store, ns, "odom", ros1), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=v3(x=0.0, y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)),
    )  # fmt: skip
