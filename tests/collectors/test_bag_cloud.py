"""``vopdata collect bag`` on PointCloud2 bags: decoded by the field table, levelled, sliced.

The bags are built with rosbags' writers: a robot driving and rocking past posts, its cloud
cast analytically (rings above and below the horizon; the lower ones meet the floor), the tilt
in the odometry orientation or in an IMU.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.cloud import CloudDecoder, level_rotations, slice_to_scan
from vopdata.collectors.bag.convert import BagConfig, convert_bags
from vopdata.collectors.bag.testing import (
    cast,
    cloud_points,
    quaternion_zyx,
    tilt,
    trajectory,
    write_cloud_bag,
)
from vopdata.errors import DatasetError
from vopdata.io import load_samples
from vopdata.io.validate import validate
from vopdata.schema import ROBOT_X, ROBOT_Y, beam_angles

T0 = 1_700_000_000_000_000_000


def _truth(time_ns, range_min=0.1, range_max=10.0):
    """(S, 360) the posts' horizontal distance at the dataset's beams, +inf for no return."""
    out = []
    for t in np.asarray(time_ns):
        x, y, yaw = trajectory((t - T0) * 1e-9)
        r = cast(x, y, yaw, beam_angles(360), range_max=np.inf)
        out.append(np.where((r >= range_min) & (r <= range_max), r, np.inf))
    return np.stack(out)


def _sources(out):
    return json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]


@pytest.mark.parametrize(
    "fmt, float64, big_endian",
    [("ros1", False, False), ("sqlite3", True, False), ("mcap", False, True)],
)
def test_cloud_matches_analytic_truth(tmp_path, fmt, float64, big_endian):
    path = tmp_path / ("in.bag" if fmt == "ros1" else f"in_{fmt}")
    bag = write_cloud_bag(path, fmt=fmt, float64=float64, big_endian=big_endian, nonfinite=3)
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    s = load_samples(out, cache=False)
    assert np.array_equal(s.time_ns, bag.scan_time_ns) and s.scan_valid is None
    truth = _truth(s.time_ns)
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans))  # floor points were cut
    fin = np.isfinite(truth)
    assert fin.sum() > 1000 and np.abs(s.scans[fin] - truth[fin]).max() < 0.01
    x, y, _ = trajectory((s.time_ns - T0) * 1e-9)
    np.testing.assert_allclose(s.robot[:, ROBOT_X], x, atol=1e-3)
    np.testing.assert_allclose(s.robot[:, ROBOT_Y], y, atol=1e-3)
    src = _sources(out)
    assert src["cloud"]["nonfinite_points_dropped"] == 3 * len(bag.scan_time_ns)
    assert src["cloud"]["attitude"] == "nav_msgs/msg/Odometry orientation (/odom)"
    assert src["scan_layout"]["is_bigendian"] is big_endian
    assert s.sample_period_ns == 100_000_000 and validate(str(out)) == []


def test_imu_levels_the_cloud_and_levelling_matters(tmp_path):
    bag = write_cloud_bag(tmp_path / "in.bag", imu=True, seconds=2.0)
    out = tmp_path / "ds"
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(out), "--quiet"]) == 0
    s = load_samples(out, cache=False)
    truth = _truth(s.time_ns)
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans))
    fin = np.isfinite(truth)
    assert np.abs(s.scans[fin] - truth[fin]).max() < 0.01
    assert _sources(out)["cloud"]["attitude"] == "IMU orientation (/imu)"
    # The same cloud sliced without levelling misses the truth (the tilt reaches 0.08 rad).
    t = 1.3
    (x, y, yaw), (roll, pitch) = trajectory(t), tilt(t)
    pts = cloud_points(x, y, yaw, roll, pitch, beam_angles(360), np.radians([-30, -2, 0, 2, 15]))
    truth1 = _truth([T0 + int(t * 1e9)])[0]
    level = level_rotations(quaternion_zyx(np.array([yaw]), np.array([pitch]), np.array([roll])))[0]
    good = slice_to_scan(pts, level, 0.1, 360, 0.1, 10.0)
    bad = slice_to_scan(pts, np.eye(3), 0.1, 360, 0.1, 10.0)
    assert np.array_equal(np.isinf(good), np.isinf(truth1))
    assert not np.array_equal(np.isinf(bad), np.isinf(truth1))


def test_empty_clouds_are_counted_and_end_the_episode(tmp_path, capsys):
    bag = write_cloud_bag(tmp_path / "in.bag", seconds=2.0, empty=(5,))
    out = tmp_path / "ds"
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(out)]) == 0
    assert "19/20 scans used (1 empty cloud), 2 episodes" in capsys.readouterr().out
    s = load_samples(out, cache=False)
    assert s.step.tolist() == list(range(5)) + list(range(14))
    assert validate(str(out)) == []
    allempty = write_cloud_bag(tmp_path / "empty.bag", seconds=0.5, empty=tuple(range(5)))
    assert vopdata_main(["collect", "bag", str(allempty.path), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(allempty.path) in err
    assert err.endswith(
        "no scan left to convert (5 empty cloud); record or name a cloud topic "
        "with points (--cloud-topic)"
    )


def test_dry_run_names_the_cloud_and_the_imu(tmp_path, capsys):
    bag = write_cloud_bag(tmp_path / "in.bag", seconds=0.5, imu=True)
    assert vopdata_main(["collect", "bag", str(bag.path), "--dry-run"]) == 0
    line = capsys.readouterr().out.strip()
    assert "scan: /points (the only sensor_msgs/msg/PointCloud2 topic, sliced at +-0.1 m)" in line
    assert line.endswith("imu: /imu (the only sensor_msgs/msg/Imu topic)")


class _Field:
    def __init__(self, name, offset, datatype):
        self.name, self.offset, self.datatype, self.count = name, offset, datatype, 1


class _Cloud:
    """A PointCloud2 stand-in: only the fields the decoder reads."""

    def __init__(self, fields, data, width, height=1, point_step=16, row_step=None, big=False):
        self.fields, self.width, self.height = fields, width, height
        self.point_step, self.is_bigendian = point_step, big
        self.row_step = width * point_step if row_step is None else row_step
        self.data = np.frombuffer(data, np.uint8)


XYZ = [_Field("x", 0, 7), _Field("y", 4, 7), _Field("z", 8, 7)]


def test_decoder_reads_padded_rows_and_refuses_bad_tables():
    rows = np.arange(2 * 3 * 4, dtype="<f4").reshape(2, 3, 4)  # 2 rows x 3 points x 16 bytes
    data = b"".join(r.tobytes() + b"\0" * 8 for r in rows)  # row_step 56: 8 bytes of padding
    pts, why = CloudDecoder("b").points(_Cloud(XYZ, data, 3, 2, row_step=56))
    assert why is None and np.array_equal(pts, rows.reshape(-1, 4)[:, :3])
    _, why = CloudDecoder("b").points(_Cloud(XYZ, data[:100], 3, 2, row_step=56))
    assert why == "truncated data"
    assert CloudDecoder("b").points(_Cloud(XYZ, b"", 0))[1] == "empty cloud"
    with pytest.raises(DatasetError, match=r"^b: PointCloud2 without field z \(it has x, y\)"):
        CloudDecoder("b").points(_Cloud(XYZ[:2], data, 3))
    bad_type = [*XYZ[:2], _Field("z", 8, 9)]
    with pytest.raises(DatasetError, match="field z has datatype 9"):
        CloudDecoder("b").points(_Cloud(bad_type, data, 3))
    with pytest.raises(DatasetError, match="beyond point_step 8"):
        CloudDecoder("b").points(_Cloud(XYZ, data, 3, point_step=8))


def test_cloud_topic_without_xyz_is_one_line(tmp_path, capsys):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    T = store.types
    m = T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](
            sec=1, nanosec=0), frame_id="base_link"), height=1, width=1,
        fields=[T["sensor_msgs/msg/PointField"](name="rgb", offset=0, datatype=7, count=1)],
        is_bigendian=False, point_step=4, row_step=4, data=np.zeros(4, np.uint8), is_dense=True,
    )  # fmt: skip
    path = tmp_path / "rgb.bag"
    with Writer(path) as w:
        c = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        w.write(c, 1_000_000_000, store.serialize_ros1(m, "sensor_msgs/msg/PointCloud2"))
    assert vopdata_main(["collect", "bag", str(path), "--out", str(tmp_path / "x"),
                         "--assume-static"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.endswith(
        f"{path}: topic /points: PointCloud2 without field x, y, z (it has rgb); give a cloud "
        "of x, y, z points"
    )
    assert "\n" not in err and "Traceback" not in err


def _dense_slice(points, rotation, h, beams, range_min, range_max):
    """The dense NumPy reference of the compiled slice kernel."""
    p = points[np.isfinite(points).all(axis=1)]
    lv = p @ rotation.T  # (P, 3) levelled
    r = np.hypot(lv[:, 0], lv[:, 1])
    keep = (np.abs(lv[:, 2]) <= h) & (r >= range_min) & (r <= range_max)
    lv, r = lv[keep], r[keep]
    j = np.rint((np.arctan2(lv[:, 1], lv[:, 0]) + np.pi) / (2 * np.pi / beams)).astype(int)
    out = np.full(beams, np.inf)
    np.minimum.at(out, j % beams, r)
    return out.astype(np.float32)


def test_slice_kernel_matches_the_dense_reference():
    from vopdata.collectors.bag.cloud import slice_columns

    rng = np.random.default_rng(3)
    pts = rng.uniform(-12, 12, (20_000, 3)) * [1, 1, 0.05]
    pts[::97] = np.nan  # non-finite points, skipped and counted
    pts[:50, 1] = 0.0
    pts[:50, 0] = -rng.uniform(1, 5, 50)  # straight behind: beam 0, across the +-pi seam
    rot = level_rotations(quaternion_zyx(np.array([0.3]), np.array([0.05]), np.array([-0.04])))[0]
    for beams in (360, 37):
        ref = _dense_slice(pts, rot, 0.3, beams, 0.1, 10.0)
        out = slice_to_scan(pts, rot, 0.3, beams, 0.1, 10.0)
        np.testing.assert_array_equal(out, ref)
        cols = tuple(np.ascontiguousarray(pts[:, k]).astype(np.float32) for k in range(3))
        out32, bad = slice_columns(cols, rot, 0.3, beams, 0.1, 10.0)
        assert bad == len(pts[::97]) and np.isfinite(ref).sum() > beams // 2
        np.testing.assert_allclose(out32, ref, rtol=1e-6)
        assert np.array_equal(np.isinf(out32), np.isinf(ref))


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_livox_custom_msg_matches_analytic_truth(tmp_path, fmt, capsys):
    path = tmp_path / ("in.bag" if fmt == "ros1" else "in_mcap")
    bag = write_cloud_bag(path, fmt=fmt, seconds=1.0, livox=True, nonfinite=2, empty=(4,))
    out = tmp_path / "ds"
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(out)]) == 0
    assert "9/10 scans used (1 empty cloud), 2 episodes" in capsys.readouterr().out
    s = load_samples(out, cache=False)
    truth = _truth(s.time_ns)
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans))
    fin = np.isfinite(truth)
    assert fin.sum() > 300 and np.abs(s.scans[fin] - truth[fin]).max() < 0.01
    src = _sources(out)
    assert src["scan_layout"]["cloud_type"] == "livox_ros_driver2/msg/CustomMsg"
    assert src["cloud"]["nonfinite_points_dropped"] == 2 * 9


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3"])
def test_livox_raw_view_equals_rosbags_deserialisation(tmp_path, fmt):
    from rosbags.highlevel import AnyReader

    from vopdata.collectors.bag.cloud import livox_raw
    from vopdata.collectors.bag.tracks import bag_typestore

    path = tmp_path / ("in.bag" if fmt == "ros1" else "in_sqlite3")
    write_cloud_bag(path, fmt=fmt, seconds=0.3, livox=True)
    with AnyReader([path], default_typestore=bag_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == "/livox/lidar"]
        n = 0
        for conn, _, data in reader.messages(connections=conns):
            msg = reader.deserialize(data, conn.msgtype)
            stamp, cols, why = livox_raw(data, reader.is2)
            want = np.array([(p.x, p.y, p.z) for p in msg.points], np.float32)
            assert why is None and stamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            np.testing.assert_array_equal(np.stack(cols, axis=1), want)
            assert livox_raw(bytes(data)[:-30], reader.is2)[2] == "truncated data"
            n += 1
    assert n == 3
