"""Point clouds to planar scans, as the paper turns its Mid-360 into a LiDAR scan.

A ``sensor_msgs/msg/PointCloud2`` is decoded by its own field table (offsets, datatypes,
``point_step``, ``row_step``, endianness; with ``is_dense`` false its non-finite points are
dropped and counted). Its points (the cloud's frame, moved into the base frame by /tf and
/tf_static where they relate the two) are levelled: rotated by the robot's roll and pitch at the cloud's stamp (from the IMU or the
odometry orientation, ROS quaternions x, y, z, w), so that z is vertical; the points within
``+-h`` of the horizontal plane at sensor height (|z| <= h) are binned by azimuth onto the
dataset's beams (``-pi + j * 2*pi / beams``) and the nearest per beam is its range. A beam no
point falls into is "no return" (+inf), like points nearer than range_min or beyond range_max.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

from vopdata.errors import DatasetError

__all__ = [
    "Attitude", "CloudDecoder", "level_rotations", "slice_columns",
    "slice_to_scan",
]  # fmt: skip

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
# The Livox driver's own point cloud (the Mid-360 the paper mounts), registered from its text;
# livox_ros_driver (v1) has the same layout.
LIVOX_TYPES = ("livox_ros_driver2/msg/CustomMsg", "livox_ros_driver/msg/CustomMsg")
LIVOX_MSGS = {
    f"{pkg}/msg/{name}": text
    for pkg in ("livox_ros_driver2", "livox_ros_driver")
    for name, text in (
        ("CustomPoint", "uint32 offset_time\nfloat32 x\nfloat32 y\nfloat32 z\n"
                        "uint8 reflectivity\nuint8 tag\nuint8 line\n"),
        ("CustomMsg", "std_msgs/Header header\nuint64 timebase\nuint32 point_num\n"
                      "uint8 lidar_id\nuint8[3] rsvd\nCustomPoint[] points\n"),
    )
}  # fmt: skip

# sensor_msgs/PointField datatypes -> numpy kinds
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_AXES = ("x", "y", "z")


def livox_raw(data, ros2: bool) -> tuple[int, tuple[np.ndarray, ...] | None, str | None]:
    """A serialised Livox CustomMsg's header stamp (int ns) and x, y, z columns, unparsed.

    Deserialising its points one object each costs about 60 ms a 20,000-point cloud, so the
    point array is viewed in place: ROS 1 packs each CustomPoint in 19 bytes; ROS 2 CDR aligns
    each to 4 (a 20-byte stride, ``offset_time`` first) after a 4-byte encapsulation header whose
    second byte gives the byte order.

    Returns:
        ``(stamp_ns, (x, y, z) or None, why)``: why is ``"empty cloud"`` or ``"truncated data"``.
    """
    import struct

    buf = bytes(data)
    try:
        if ros2:
            e = "<" if buf[1] == 1 else ">"
            sec, nsec, flen = struct.unpack_from(e + "iII", buf, 4)
            pos = 16 + flen
            pos = 4 + -(-(pos - 4) // 8) * 8 + 8 + 4 + 1 + 3  # align 8; timebase, point_num, ids
            pos = 4 + -(-(pos - 4) // 4) * 4  # the sequence length aligns to 4
            stride, first = 20, 4  # offset_time, then x, y, z
        else:
            e = "<"
            _, sec, nsec, flen = struct.unpack_from("<IIII", buf, 0)
            pos = 16 + flen + 8 + 4 + 1 + 3
            stride, first = 19, 4
        (n,) = struct.unpack_from(e + "I", buf, pos)
    except (struct.error, IndexError):
        return 0, None, "truncated data"
    stamp = int(sec) * 1_000_000_000 + int(nsec)
    pos += 4
    if n == 0:
        return stamp, None, "empty cloud"
    if len(buf) < pos + (n - 1) * stride + 19:
        return stamp, None, "truncated data"
    body = buf[pos : pos + n * stride]
    if len(body) < n * stride:  # the last ROS 2 point carries no padding
        body += b"\0" * (n * stride - len(body))
    dt = np.dtype({"names": list(_AXES), "formats": [e + "f4"] * 3,
                   "offsets": [first, first + 4, first + 8], "itemsize": stride})  # fmt: skip
    pts = np.frombuffer(body, dtype=dt, count=n)
    cols = tuple(pts[a] if pts[a].dtype.isnative else pts[a].astype("=f4") for a in _AXES)
    return stamp, cols, None


class CloudDecoder:
    """Decodes the x, y, z of PointCloud2 messages of one topic, by each message's field table.

    Args:
        where: what to name in errors (``BAG: topic T``).
    """

    def __init__(self, where: str) -> None:
        self.where = where
        self._dtypes: dict[tuple, np.dtype] = {}

    def count(self, msg) -> int:
        """The points a cloud message holds (valid or not)."""
        return len(msg.points) if not hasattr(msg, "fields") else int(msg.width) * int(msg.height)

    def dtype(self, msg) -> np.dtype:
        """The structured dtype of one point (x, y, z only, at their offsets, point_step long).

        Raises:
            DatasetError: a field table without x, y, z, with an unknown datatype, or wider than
                ``point_step``.
        """
        table = tuple((f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields)
        key = (table, int(msg.point_step), bool(msg.is_bigendian))
        dt = self._dtypes.get(key)
        if dt is not None:
            return dt
        by_name = {name: (off, typ, cnt) for name, off, typ, cnt in table}
        missing = [a for a in _AXES if a not in by_name]
        if missing:
            have = ", ".join(name for name, *_ in table) or "no fields"
            raise DatasetError(f"{self.where}: PointCloud2 without field {', '.join(missing)} "
                               f"(it has {have}); give a cloud of x, y, z points")  # fmt: skip
        order = ">" if msg.is_bigendian else "<"
        names, formats, offsets = [], [], []
        for a in _AXES:
            off, typ, _ = by_name[a]
            if typ not in _DATATYPES:
                raise DatasetError(f"{self.where}: PointCloud2 field {a} has datatype {typ}, "
                                   "not a sensor_msgs/PointField datatype (1..8)")  # fmt: skip
            size = np.dtype(_DATATYPES[typ]).itemsize
            if off + size > msg.point_step:
                raise DatasetError(f"{self.where}: PointCloud2 field {a} (offset {off}, "
                                   f"{size} bytes) lies beyond point_step {msg.point_step}")  # fmt: skip
            names.append(a)
            formats.append(order + _DATATYPES[typ])
            offsets.append(off)
        dt = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
        )
        self._dtypes[key] = dt
        return dt

    def columns(self, msg) -> tuple[tuple[np.ndarray, ...] | None, str | None]:
        """The x, y, z columns (P,) of a cloud (strided views where the byte order is native),
        or None and why the cloud is unusable: ``"empty cloud"`` or ``"truncated data"``."""
        n = int(msg.width) * int(msg.height)
        if n == 0:
            return None, "empty cloud"
        dt = self.dtype(msg)
        data = np.asarray(msg.data, dtype=np.uint8)
        row = int(msg.width) * int(msg.point_step)
        if int(msg.row_step) < row or len(data) < int(msg.row_step) * (int(msg.height) - 1) + row:
            return None, "truncated data"
        if int(msg.row_step) != row:  # padded rows: cut each row to its points
            data = data[: int(msg.row_step) * int(msg.height)].reshape(int(msg.height), -1)
            data = np.ascontiguousarray(data[:, :row]).reshape(-1)
        pts = np.frombuffer(data, dtype=dt, count=n)  # no copy: data is the message's buffer
        cols = tuple(pts[a] for a in _AXES)
        if not cols[0].dtype.isnative:  # the kernel reads native floats only
            cols = tuple(c.astype(c.dtype.newbyteorder("=")) for c in cols)
        return cols, None

    def points(self, msg) -> tuple[np.ndarray, str | None]:
        """(P, 3) float64 x, y, z (m, the cloud's frame) and why the cloud is unusable, if it is.

        Non-finite points are dropped (a dense cloud should have none; a sparse one marks its
        invalid points so).
        """
        cols, why = self.columns(msg)
        if cols is None:
            return np.zeros((0, 3)), why
        xyz = np.stack([c.astype(np.float64) for c in cols], axis=1)  # (P, 3)
        ok = np.isfinite(xyz).all(axis=1)
        return (xyz if ok.all() else xyz[ok]), None


class Attitude:
    """Timed orientations (ROS quaternions x, y, z, w), interpolated: normalised linear.

    Consecutive quaternions are sign-aligned once (q and -q are one rotation); stamps outside
    the messages' span take the nearest one. With no messages every stamp is level.
    """

    def __init__(self, att_time_ns, quat_xyzw) -> None:
        q = np.array(quat_xyzw, dtype=np.float64).reshape(-1, 4)
        flip = np.cumsum(np.r_[False, np.einsum("ij,ij->i", q[1:], q[:-1]) < 0]) % 2 == 1
        q[flip] *= -1.0
        self.q = np.ascontiguousarray(q.T)  # (4, K)
        self.t0 = int(att_time_ns[0]) if len(q) else 0
        self.ts = (np.asarray(att_time_ns, np.int64) - self.t0).astype(np.float64)

    def at(self, time_ns) -> np.ndarray:
        """(S, 4) unit quaternions at int ns stamps ``time_ns``."""
        t = (np.asarray(time_ns, np.int64) - self.t0).astype(np.float64)
        if self.q.shape[1] == 0:
            return np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
        out = np.stack([np.interp(t, self.ts, self.q[k]) for k in range(4)], axis=1)
        return out / np.linalg.norm(out, axis=1, keepdims=True)


def level_rotations(quat_xyzw: np.ndarray) -> np.ndarray:
    """(S, 3, 3) rotations that level robot-frame points: roll and pitch removed, yaw kept 0.

    ``R(q) = Rz(yaw) @ R_tilt``; the levelling rotation is ``R_tilt = Rz(yaw).T @ R(q)``, so a
    point p of the tilted robot frame becomes ``R_tilt @ p`` in a frame with z up and x along
    the robot's heading.
    """
    r = quaternion_matrices(quat_xyzw)
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    rz_t = np.zeros_like(r)  # Rz(yaw).T
    rz_t[:, 0, 0], rz_t[:, 0, 1], rz_t[:, 1, 0], rz_t[:, 1, 1] = c, s, -s, c
    rz_t[:, 2, 2] = 1.0
    return rz_t @ r


def quaternion_matrices(quat_xyzw: ArrayLike) -> np.ndarray:
    """(S, 3, 3) rotation matrices of (S, 4) ROS quaternions (x, y, z, w)."""
    quat_xyzw = np.asarray(quat_xyzw, np.float64).reshape(-1, 4)
    x, y, z, w = (quat_xyzw[:, k] for k in range(4))
    r = np.empty((len(x), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def slice_to_scan(
    points, rotation, half_height, beams, range_min, range_max, offset=(0.0, 0.0)
) -> np.ndarray:
    """One planar scan (beams,) float32 from a cloud's points.

    Args:
        points: (P, 3) x, y, z, m, robot frame (tilted).
        rotation: (3, 3) levelling rotation (:func:`level_rotations`).
        half_height: h, m: points with |z| <= h after levelling are kept.
        beams: beams of the dataset's layout, beam j at ``-pi + j * 2*pi / beams``.
        range_min, range_max: m; horizontal ranges outside them are no return.
        offset: (2,) m added to the levelled x, y: the sensor's position on the robot (levelled),
            so that ranges are measured from the robot's origin; the slice stays at sensor height.

    Returns:
        (beams,) float32, m: the nearest kept point per beam, +inf where none.
    """
    p = np.asarray(points, dtype=np.float64)
    out = np.empty(beams, np.float32)
    _slice_kernel(p[:, 0], p[:, 1], p[:, 2], np.ascontiguousarray(rotation, np.float64),
                  float(offset[0]), float(offset[1]), float(half_height), float(range_min),
                  float(range_max), out)  # fmt: skip
    return out


@numba.njit(cache=True, nogil=True)
def _slice_kernel(x, y, z, rot, ox, oy, half_height, range_min, range_max, out):
    """Level, slice and bin one cloud's points into ``out`` (beams,); returns the non-finite
    points skipped. The compiled path of :func:`slice_to_scan` (its dense NumPy reference is
    ``tests/collectors/test_bag_cloud.py``)."""
    beams = out.shape[0]
    step = 2.0 * np.pi / beams
    out[:] = np.inf
    bad = 0
    for i in range(x.shape[0]):
        px, py, pz = float(x[i]), float(y[i]), float(z[i])
        if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(pz)):
            bad += 1
            continue
        lz = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz  # levelled: z up
        if abs(lz) > half_height:
            continue
        lx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz + ox
        ly = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz + oy
        r = np.hypot(lx, ly)  # horizontal range
        if r < range_min or r > range_max:
            continue
        j = int(np.rint((np.arctan2(ly, lx) + np.pi) / step)) % beams
        if r < out[j]:
            out[j] = r
    return bad


def slice_columns(cols, rotation, half_height, beams, range_min, range_max, offset=(0.0, 0.0)):
    """:func:`slice_to_scan` on a cloud's x, y, z columns (:meth:`CloudDecoder.columns`).

    Returns:
        ``(scan, nonfinite)``: the (beams,) float32 scan and the non-finite points skipped.
    """
    out = np.empty(beams, np.float32)
    bad = _slice_kernel(*cols, np.ascontiguousarray(rotation, np.float64), float(offset[0]),
                        float(offset[1]), float(half_height), float(range_min), float(range_max),
                        out)  # fmt: skip
    return out, int(bad)
