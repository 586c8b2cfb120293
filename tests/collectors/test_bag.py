"""``vopdata collect bag``: synthetic bags of all three formats, the shared real bags, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.convert import BagConfig, convert_bags, resample_scans
from vopdata.collectors.bag.testing import cast, trajectory, write_synth_bag
from vopdata.errors import ConfigError, DatasetError, ShardError
from vopdata.schema import ROBOT_VX, ROBOT_VY, ROBOT_X, ROBOT_Y, ROBOT_YAW, beam_angles

BAGS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bags"
needs_shared = pytest.mark.skipif(not BAGS.is_dir(), reason="../shared/data/bags is absent")
T0 = 1_700_000_000_000_000_000


def bag_main(argv: list[str]) -> int:
    """`vopdata collect bag ARGV...` through the real command line."""
    return vopdata_main(["collect", "bag", *argv])


def _bag_path(tmp_path, fmt):
    return tmp_path / ("in.bag" if fmt == "ros1" else f"in_{fmt}")


def _one_line_error(capsys, argv) -> str:
    assert bag_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap"])
def test_synthetic_bag_matches_analytic_truth(tmp_path, fmt):
    from vopdata.cli import main as vopdata_main
    from vopdata.io import load_samples

    # 360 source beams starting at 0 rad: the same grid as the dataset's, rotated by pi, so
    # resampling is a pure re-indexing and the analytic cast at the dataset's angles is exact.
    bag = write_synth_bag(_bag_path(tmp_path, fmt), fmt=fmt, beams=360, angle_min=0.0)
    out = tmp_path / "ds"
    res = convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    assert len(res.written) == 1 and res.samples == len(bag.scan_time_ns)
    s = load_samples(out, cache=False)
    assert np.array_equal(s.time_ns, bag.scan_time_ns)
    x, y, yaw = trajectory((s.time_ns - T0) * 1e-9)
    np.testing.assert_allclose(s.robot[:, ROBOT_X], x, atol=1e-3)
    np.testing.assert_allclose(s.robot[:, ROBOT_Y], y, atol=1e-3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (s.robot[:, ROBOT_YAW] - yaw))), 0, atol=1e-3)
    # Velocities: world frame, about 0.4 m/s along x.
    np.testing.assert_allclose(s.robot[:, ROBOT_VX], 0.4, atol=0.01)
    assert np.abs(s.robot[:, ROBOT_VY]).max() < 0.1
    # Scans against a cast on the dataset's beam grid at the interpolated pose (float32 robot).
    truth = np.stack(
        [cast(r[ROBOT_X], r[ROBOT_Y], r[ROBOT_YAW], beam_angles(360)) for r in s.robot]
    )
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans))
    fin = np.isfinite(truth)
    assert fin.sum() > 1000
    assert np.abs(s.scans[fin] - truth[fin]).max() < 0.01
    assert s.obstacles is None and np.isnan(s.command).all()
    assert s.step[0] == 0 and np.all(np.diff(s.step) == 1)
    assert vopdata_main(["validate", str(out)]) == 0
    man = json.loads((out / "manifest.json").read_text())
    src = man["generator"]["config"]["sources"][0]
    assert man["generator"]["collector"] == "bag" and man["generator"]["seed"] is None
    assert src["scan_topic"] == "/scan" and src["state_topic"] == "/odom"
    assert src["scans"]["used"] == len(bag.scan_time_ns) and len(src["sha256"]) == 64


def test_resample_takes_nearest_range_and_cleans_invalid():
    # 720 source beams over 360 degrees onto 360, offset by a quarter of a source beam so that
    # no source beam is halfway: source beams 2k and 2k + 1 are nearest target beam k.
    src = np.full((1, 720), 5.0, np.float32)
    src[0, 0], src[0, 1] = 3.0, 2.0  # both nearest target beam 0
    src[0, 10], src[0, 11] = np.nan, 4.0  # NaN is "no return", the other beam wins
    src[0, 20:22] = [np.inf, -np.inf]
    src[0, 30:32] = [0.01, 20.0]  # below range_min, above range_max
    inc = 2 * np.pi / 720
    out = resample_scans(src, -np.pi - inc / 2, inc, 0.05, 10.0, 360)
    assert out.shape == (1, 360)
    assert out[0, 0] == 2.0 and out[0, 5] == 4.0
    assert np.isinf(out[0, 10]) and np.isinf(out[0, 15])
    # A coarser source (180 beams) fills every target beam from its nearest source beam.
    coarse = resample_scans(np.arange(180, dtype=np.float32)[None] * 0.01 + 1, -np.pi,
                            2 * np.pi / 180, 0.05, 10.0, 360)  # fmt: skip
    assert np.isfinite(coarse).all()


def test_gap_starts_episode_and_duplicates_are_counted(tmp_path):
    from vopdata.io import load_samples

    bag = write_synth_bag(tmp_path / "g.bag", gap=(2.0, 3.5), duplicates=(5, 6, 7))
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    s = load_samples(out, cache=False)
    assert len(s) == len(bag.scan_time_ns)
    assert len(np.unique(s.episode)) == 2
    second = s.episode == s.episode[-1]
    assert s.step[second][0] == 0 and s.time_ns[second][0] >= T0 + int(3.5e9)
    src = json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]
    assert src["scans"]["dropped"] == {"duplicate stamp": 3}
    assert src["episodes"] == 2


def test_no_odometry_needs_assume_static(tmp_path, capsys):
    from vopdata.io import load_samples

    bag = write_synth_bag(tmp_path / "s.bag", odom=False, static=True)
    err = _one_line_error(capsys, [str(bag.path), "--out", str(tmp_path / "x")])
    assert "--assume-static" in err and str(bag.path) in err
    with pytest.raises(ConfigError):
        convert_bags(BagConfig(paths=(str(bag.path),), out=str(tmp_path / "x")))
    out = tmp_path / "ds"
    assert bag_main([str(bag.path), "--out", str(out), "--assume-static", "--quiet"]) == 0
    s = load_samples(out, cache=False)
    assert np.all(s.robot == 0)
    truth = cast(0.0, 0.0, 0.0, beam_angles(360))
    fin = np.isfinite(truth)
    assert np.abs(s.scans[:, fin] - truth[fin]).max() < 0.01


def test_unknown_scan_topic_and_dry_run(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "d.bag", seconds=1.0)
    err = _one_line_error(capsys, [str(bag.path), "--out", str(tmp_path / "x"),
                                   "--scan-topic", "/nope"])  # fmt: skip
    assert "--scan-topic /nope" in err and "/scan (sensor_msgs/msg/LaserScan)" in err
    assert bag_main([str(bag.path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "scan: /scan" in out and "state: /odom" in out and "WOULD FAIL" not in out
    assert not (tmp_path / "x").exists()


def test_truncated_bag_is_one_line(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "t.bag", seconds=2.0)
    data = bag.path.read_bytes()
    bad = tmp_path / "trunc.bag"
    bad.write_bytes(data[: len(data) // 2])
    err = _one_line_error(capsys, [str(bad), "--out", str(tmp_path / "x")])
    assert str(bad) in err and "not a readable ROS bag" in err
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all" * 10)
    with pytest.raises(ShardError, match="junk.bag"):
        convert_bags(BagConfig(paths=(str(junk),), out=str(tmp_path / "x")))
    # A folder that is no ROS 2 bag (no metadata.yaml): rosbags fails in its constructor.
    folder = tmp_path / "not_a_bag"
    folder.mkdir()
    err = _one_line_error(capsys, [str(folder), "--out", str(tmp_path / "x")])
    assert str(folder) in err and "not a readable ROS bag" in err


# --- the shared real bags --------------------------------------------------------------------


@needs_shared
def test_people_bag_without_odometry_is_refused(tmp_path, capsys):
    # Its conversion with --assume-static is in test_bag_fov.py.
    p = BAGS / "ros1" / "people_walking_scan.bag"
    err = _one_line_error(capsys, [str(p), "--out", str(tmp_path / "x")])
    assert str(p) in err and "--assume-static" in err
    assert not (tmp_path / "x").exists()


@needs_shared
@pytest.mark.parametrize(
    "rel",
    ["ros1/jackal_odom_imu.bag", "ros2/rosbag2_mcap/cdr_test", "ros2/rosbag2_sqlite3/cdr_test"],
)
def test_bags_without_scan(tmp_path, capsys, rel):
    p = BAGS / rel
    with pytest.raises(DatasetError, match="no sensor_msgs/msg/LaserScan topic"):
        convert_bags(BagConfig(paths=(str(p),), out=str(tmp_path / "x")))
    err = _one_line_error(capsys, [str(p), "--out", str(tmp_path / "x")])
    assert str(p) in err
    assert bag_main([str(p), "--dry-run"]) == 0
    assert "no sensor_msgs/msg/LaserScan topic" in capsys.readouterr().out


@needs_shared
def test_old_format_bag_is_one_line(tmp_path, capsys):
    p = BAGS / "ros1" / "old_format_v1.2_scan.bag"
    err = _one_line_error(capsys, [str(p), "--out", str(tmp_path / "x")])
    assert str(p) in err and "V1.2" in err and "rosbag filter" in err


# --- pose topic, record time, shard splitting, several bags ----------------------------------


def _write_bag(
    path,
    *,
    fmt="ros1",
    state="pose",
    seconds=3.0,
    scan_hz=10.0,
    state_hz=50.0,
    scan_record_offset_ns=1_000_000,
    state_record_offset_ns=500_000,
    range_max=10.0,
    odom_shift=None,
):
    """A bag like write_synth_bag's, with the robot state as PoseStamped (``state="pose"``) or
    Odometry (``"odom"``) on /pose or /odom, record times = stamps + the given offsets, and the
    given scan range_max. ``odom_shift``: also write /odom, its x shifted by this many m.
    Returns the scan stamps (ns)."""
    import math

    from rosbags.typesys import Stores, get_typestore

    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    T = store.types
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)

    def header(ns, frame):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        h = T["std_msgs/msg/Header"]
        return h(seq=0, stamp=stamp, frame_id=frame) if ros1 else h(stamp=stamp, frame_id=frame)

    def pose_msg(x, y, yaw):
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
            ),
        )

    beams = 360
    inc = 2.0 * math.pi / beams
    angles = inc * np.arange(beams)
    scan_t = T0 + 13_000_000 + np.arange(int(seconds * scan_hz)) * int(1e9 / scan_hz)
    state_t = T0 + np.arange(int(seconds * state_hz) + 5) * int(1e9 / state_hz)
    msgs = []
    for ns in scan_t.tolist():
        x, y, yaw = trajectory((ns - T0) * 1e-9)
        m = T["sensor_msgs/msg/LaserScan"](
            header=header(ns, "base_link"),
            angle_min=0.0,
            angle_max=inc * (beams - 1),
            angle_increment=inc,
            time_increment=0.0,
            scan_time=1.0 / scan_hz,
            range_min=0.05,
            range_max=range_max,
            ranges=cast(x, y, yaw, angles, range_max=range_max).astype(np.float32),
            intensities=np.zeros(0, np.float32),
        )
        msgs.append((ns + scan_record_offset_ns, "/scan", ser(m, "sensor_msgs/msg/LaserScan")))
    xs, ys, yaws = trajectory((state_t - T0) * 1e-9)
    kinds = [(state, 0.0)] + ([("odom", odom_shift)] if odom_shift is not None else [])
    for kind, shift in kinds:
        for ns, x, y, yaw in zip(state_t.tolist(), xs, ys, yaws, strict=True):
            pose = pose_msg(x + shift, y, yaw)
            if kind == "pose":
                m, topic, typ = (
                    T["geometry_msgs/msg/PoseStamped"](header=header(ns, "map"), pose=pose),
                    "/pose",
                    "geometry_msgs/msg/PoseStamped",
                )
            else:
                v3 = T["geometry_msgs/msg/Vector3"]
                twist = T["geometry_msgs/msg/Twist"](
                    linear=v3(x=0.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)
                )
                m, topic, typ = (
                    T["nav_msgs/msg/Odometry"](
                        header=header(ns, "odom"),
                        child_frame_id="base_link",
                        pose=T["geometry_msgs/msg/PoseWithCovariance"](
                            pose=pose, covariance=np.zeros(36)
                        ),
                        twist=T["geometry_msgs/msg/TwistWithCovariance"](
                            twist=twist, covariance=np.zeros(36)
                        ),
                    ),
                    "/odom",
                    "nav_msgs/msg/Odometry",
                )
            msgs.append((ns + state_record_offset_ns, topic, ser(m, typ)))
    msgs.sort(key=lambda m: m[0])
    types = {
        "/scan": "sensor_msgs/msg/LaserScan",
        "/pose": "geometry_msgs/msg/PoseStamped",
        "/odom": "nav_msgs/msg/Odometry",
    }
    with writer:
        conns = {}
        for _, topic, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, types[topic], typestore=store)
        for t, topic, data in msgs:
            writer.write(conns[topic], t, data)
    return scan_t


def _assert_follows_trajectory(s, t_truth_ns):
    """Poses within 1 mm (yaw 1 mrad) of the trajectory at ``t_truth_ns``; scans within 1 cm of
    a cast at the converted pose."""
    x, y, yaw = trajectory((np.asarray(t_truth_ns) - T0) * 1e-9)
    np.testing.assert_allclose(s.robot[:, ROBOT_X], x, atol=1e-3)
    np.testing.assert_allclose(s.robot[:, ROBOT_Y], y, atol=1e-3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (s.robot[:, ROBOT_YAW] - yaw))), 0, atol=1e-3)
    truth = np.stack(
        [cast(r[ROBOT_X], r[ROBOT_Y], r[ROBOT_YAW], beam_angles(360)) for r in s.robot]
    )
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans))
    fin = np.isfinite(truth)
    assert fin.sum() > 500
    assert np.abs(s.scans[fin] - truth[fin]).max() < 0.01


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_pose_stamped_state(tmp_path, fmt):
    from vopdata.io import load_samples

    path = tmp_path / ("p.bag" if fmt == "ros1" else "p_mcap")
    scan_t = _write_bag(path, fmt=fmt, state="pose")
    out = tmp_path / "ds"
    res = convert_bags(BagConfig(paths=(str(path),), out=str(out)))
    assert res.samples == len(scan_t)
    s = load_samples(out, cache=False)
    assert np.array_equal(s.time_ns, scan_t)
    _assert_follows_trajectory(s, s.time_ns)
    np.testing.assert_allclose(s.robot[:, ROBOT_VX], 0.4, atol=0.01)
    src = res.bags[0]
    assert src["state_topic"] == "/pose" and src["state_type"] == "geometry_msgs/msg/PoseStamped"
    assert src["state"]["used"] == src["state"]["messages"] > 0


def test_pose_topic_flag_overrides_odometry(tmp_path):
    from vopdata.io import load_samples

    path = tmp_path / "both.bag"
    scan_t = _write_bag(path, state="pose", odom_shift=1.0)  # /odom is 1 m off in x
    out = tmp_path / "odom"
    res = convert_bags(BagConfig(paths=(str(path),), out=str(out)))
    assert res.bags[0]["state_topic"] == "/odom"  # odometry first by default
    x, _, _ = trajectory((scan_t - T0) * 1e-9)
    np.testing.assert_allclose(load_samples(out, cache=False).robot[:, ROBOT_X], x + 1.0, atol=1e-3)
    out = tmp_path / "pose"
    res = convert_bags(BagConfig(paths=(str(path),), out=str(out), pose_topic="/pose"))
    assert res.bags[0]["state_topic"] == "/pose"
    _assert_follows_trajectory(load_samples(out, cache=False), scan_t)


def test_record_time(tmp_path):
    from vopdata.io import load_samples

    # Scans recorded 250 ms after their stamp, poses 50 ms after theirs.
    scan_off, state_off = 250_000_000, 50_000_000
    path = tmp_path / "r.bag"
    scan_t = _write_bag(path, scan_record_offset_ns=scan_off, state_record_offset_ns=state_off)
    hdr, rec = tmp_path / "hdr", tmp_path / "rec"
    assert bag_main([str(path), "--out", str(hdr), "--quiet"]) == 0
    assert bag_main([str(path), "--out", str(rec), "--time", "record", "--quiet"]) == 0
    sh, sr = load_samples(hdr, cache=False), load_samples(rec, cache=False)
    assert np.array_equal(sh.time_ns, scan_t)
    _assert_follows_trajectory(sh, sh.time_ns)
    # Record time: a scan's time is its record time; the state is interpolated on the poses'
    # record times too, so the pose at record time t is the trajectory at t - state_off. The scans
    # that fall after the last pose's record time are dropped.
    assert len(sr) > 0.8 * len(scan_t)
    assert np.array_equal(sr.time_ns, scan_t[: len(sr)] + scan_off)
    x, _, _ = trajectory((sr.time_ns - state_off - T0) * 1e-9)
    np.testing.assert_allclose(sr.robot[:, ROBOT_X], x, atol=1e-3)
    src = json.loads((rec / "manifest.json").read_text())["generator"]["config"]["sources"][0]
    assert src["time"] == "record"


def test_shard_samples_split_equals_unsplit(tmp_path):
    from vopdata.io import load_samples, read_manifest

    bag = write_synth_bag(tmp_path / "s.bag", gap=(2.0, 3.5))
    whole, split = tmp_path / "whole", tmp_path / "split"
    assert bag_main([str(bag.path), "--out", str(whole), "--quiet"]) == 0
    n = len(bag.scan_time_ns)
    size = 17  # not a divisor of n: a short last shard; a shard boundary inside an episode
    assert n % size
    assert bag_main([str(bag.path), "--out", str(split), "--shard-samples", str(size),
                     "--quiet"]) == 0  # fmt: skip
    man = read_manifest(split)
    counts = [sh["samples"] for sh in man["shards"]]
    assert len(counts) == -(-n // size) > 1
    assert counts == [size] * (len(counts) - 1) + [n - size * (len(counts) - 1)]
    assert read_manifest(whole)["samples"] == man["samples"] == n
    a, b = load_samples(whole, cache=False), load_samples(split, cache=False)
    assert len(np.unique(b.shard)) == len(counts)
    for k in ("time_ns", "episode", "step", "scans", "robot", "termination", "collision"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert len(np.unique(b.episode)) == 2
    assert int(np.count_nonzero(b.termination)) == 2  # one TIMEOUT per episode, not per shard


def test_two_bags_two_shards_and_range_refusal(tmp_path, capsys):
    import hashlib

    from vopdata.io import load_samples, read_manifest

    a = write_synth_bag(tmp_path / "a.bag", seconds=2.0)
    b = write_synth_bag(tmp_path / "b.bag", seconds=3.0, t0_ns=T0 + 100 * 10**9)
    out = tmp_path / "ds"
    assert bag_main([str(a.path), str(b.path), "--out", str(out), "--quiet"]) == 0
    man = read_manifest(out)
    assert [sh["samples"] for sh in man["shards"]] == [len(a.scan_time_ns), len(b.scan_time_ns)]
    sources = man["generator"]["config"]["sources"]
    assert [src["path"] for src in sources] == [str(a.path), str(b.path)]
    for src, p in zip(sources, (a.path, b.path), strict=True):
        assert src["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
        assert src["size"] == p.stat().st_size
    assert sources[0]["sha256"] != sources[1]["sha256"]
    s = load_samples(out, cache=False)
    assert sorted(s.scenario_names) == ["bag:a", "bag:b"]
    np.testing.assert_array_equal(s.time_ns, np.r_[a.scan_time_ns, b.scan_time_ns])
    # Different range limits: refused in one line, nothing written.
    c = tmp_path / "c.bag"
    _write_bag(c, state="odom", range_max=8.0)
    bad = tmp_path / "bad"
    err = _one_line_error(capsys, [str(a.path), str(c), "--out", str(bad)])
    assert str(a.path) in err and str(c) in err and "different range limits" in err
    assert "0.05 to 10 m" in err and "0.05 to 8 m" in err  # values, not a list repr
    assert not list(bad.glob("*.mcap")) and not (bad / "manifest.json").exists()
    with pytest.raises(DatasetError, match="different range limits"):
        convert_bags(BagConfig(paths=(str(c), str(a.path)), out=str(bad)))
