"""Convert recorded ROS bags into a vopdata dataset folder.

Rules (the contract of ``vopdata collect bag``):

* **Inputs**: ROS 1 ``.bag`` files, ROS 2 bag folders (sqlite3 or mcap storage) and bare
  ``.mcap`` files, read with ``rosbags.highlevel.AnyReader``. ROS 1 bags carry their own message
  definitions; ROS 2 bags fall back to the ROS 2 Humble typestore of :func:`vopdata.schema.typestore`.
* **Topics**: by flag, else by message type (``sensor_msgs/msg/LaserScan``,
  ``nav_msgs/msg/Odometry``, ``geometry_msgs/msg/PoseStamped``; the one with most messages when a
  bag has several). Without odometry and pose, the robot is assumed static at the world origin
  only with ``assume_static``.
* **Scans** are resampled onto ``beams`` beams at ``-pi + j * 2*pi / beams``
  (robot frame: the laser frame is moved into the base frame by /tf and /tf_static where they
  relate the two, see :mod:`vopdata.collectors.bag.tf`) by nearest beam; when
  several source beams fall into one target beam the nearest range wins. NaN, +-inf, ranges below
  ``range_min`` or above ``range_max`` become +inf (no return). A scan narrower than 360 degrees
  leaves the beams outside its sector (each source beam covers half an increment either side)
  NaN, and the shard records the sector in its ``scan_fov`` metadata (schema 1.2.0).
* **Rate**: samples at the native scan rate, or on a ``rate`` grid per episode, each grid stamp
  taking the nearest scan; the shard's ``sample_period_ns`` metadata records the period.
* **Robot state** (world frame = the odometry/pose frame): x, y linear and yaw (unwrapped) linear
  between state messages, at each scan stamp; velocities (world frame, m/s and rad/s) are central
  differences of the interpolated pose over +-``VELOCITY_HALF_WINDOW_NS``. Scans outside the
  state messages' time span are dropped (never extrapolated). The command and goal columns are
  NaN: a bag records no command or goal that vopdata could trust.
* **Time**: ``header.stamp`` by default, or the record time (``time="record"``), int ns.
* **Clouds** (``sensor_msgs/msg/PointCloud2``, by flag or when there is no LaserScan) are sliced
  into scans on the dataset's beams by :mod:`vopdata.collectors.bag.cloud`, levelled by the IMU
  orientation, else the odometry or pose orientation; empty and truncated clouds are dropped
  (counted) and end the episode.
* **Episodes**: scans with a stamp not after the previous kept one are dropped (duplicate or
  non-monotonic, counted); a jump of more than ``GAP_PERIODS`` median scan periods, or a dropped
  cloud, ends an episode and the next scan starts a new one at step 0. An episode's last sample has
  termination TIMEOUT (the recording stopped, nothing terminal happened); all others NONE.
* **Output**: one shard per bag (or per ``shard_samples`` samples), scenario ``bag:<stem>``, env 0,
  obstacles None (no ground truth), curriculum level 0; the manifest's generator config records
  per bag its path, size, sha256, topics used and message counts used / dropped / interpolated.
"""

from __future__ import annotations

import json
import math
import time as _time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vopdata.collectors.bag.cloud import CLOUD_TYPE, LIVOX_TYPES
from vopdata.collectors.bag.stamps import stamp_ns as _stamp_ns
from vopdata.collectors.bag.tracks import MAX_TRACK_SPEED, bag_typestore
from vopdata.errors import ConfigError, DatasetError, ShardError, VopdataError

if TYPE_CHECKING:
    from vopdata.collectors.bag.tf import Mount
    from vopdata.records import DepthGeometry

__all__ = [
    "BagConfig",
    "BagData",
    "ConvertResult",
    "convert_bags",
    "read_bag",
    "resample_scans",
    "interpolate_state",
    "quaternion_yaw",
]

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_TYPE = "sensor_msgs/msg/Image"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
GAP_PERIODS = 3.0  # a stamp jump above this many median scan periods ends an episode
VELOCITY_HALF_WINDOW_NS = 50_000_000  # central-difference half window (smooths odometry jitter)
FULL_CIRCLE = 2.0 * math.pi


@dataclass(frozen=True)
class BagConfig:
    """What ``vopdata collect bag`` was asked to do (recorded in the manifest).

    Attributes:
        paths: bag files or ROS 2 bag folders, one shard each.
        out: dataset folder to write.
        scan_topic: LaserScan topic, or None to find it by message type.
        odom_topic: Odometry topic, or None to find it by message type.
        pose_topic: PoseStamped topic, or None to find it by message type (used without odometry).
        assume_static: without odometry or pose, put the robot at the world origin, standing still.
        beams: beams of the dataset's scan layout.
        time: ``"header"`` (header.stamp) or ``"record"`` (the bag's record time).
        shard_samples: split a bag's samples into shards of at most this many (None: one shard).
        dry_run: report what would be used, write nothing.
        rate: output rate, Hz (None: the native scan rate); see :func:`rate_grid`.
        cloud_topic: PointCloud2 topic to slice into scans (None: by type, used without a
            LaserScan topic).
        imu_topic: sensor_msgs/Imu topic whose orientation levels the clouds (None: by type;
            without one, the odometry or pose orientation).
        slice_height: h, m: cloud points within +-h of the horizontal plane at sensor height.
        cloud_range_min: m, nearer cloud points are no return.
        cloud_range_max: m, farther cloud points are no return (the shard's range_max).
        tracks_topics: obstacle track topics (PoseArray, People, or one PoseStamped per person);
            empty: every PoseArray and People topic (see :mod:`vopdata.collectors.bag.tracks`).
        track_radius: m, the circle radius of a tracked obstacle.
        max_track_speed: m/s, track observations faster than this are implausible: dropped
            and counted (see :func:`vopdata.collectors.bag.tracks.screen_tracks`).
        static_obstacles: ``"points"`` (scan returns no track explains become static point
            obstacles) or ``"none"``; only where there are tracks.
        base_frame: the robot's base frame, to which /tf and /tf_static relate the scan's frame
            (None: the odometry's child_frame_id, else ``base_link``).
        depth_topic: a 16UC1/32FC1 ``sensor_msgs/Image`` topic for the depth images (None:
            none; see :mod:`vopdata.collectors.bag.depth`).
        depth_mount_height: m, the depth camera's height above the floor.
        depth_pitch_deg: degrees, the depth camera's downward tilt.
    """

    paths: tuple[str, ...]
    out: str | None = None
    scan_topic: str | None = None
    odom_topic: str | None = None
    pose_topic: str | None = None
    assume_static: bool = False
    beams: int = 360
    time: str = "header"
    shard_samples: int | None = None
    dry_run: bool = False
    rate: float | None = None
    cloud_topic: str | None = None
    imu_topic: str | None = None
    slice_height: float = 0.1
    cloud_range_min: float = 0.1
    cloud_range_max: float = 10.0
    tracks_topics: tuple[str, ...] = ()
    track_radius: float = 0.3
    max_track_speed: float = MAX_TRACK_SPEED
    static_obstacles: str = "points"
    base_frame: str | None = None
    depth_topic: str | None = None
    depth_mount_height: float = 0.5
    depth_pitch_deg: float = 0.0

    def check(self) -> None:
        """Raise ConfigError for a value outside its range."""
        if not self.paths:
            raise ConfigError("PATH: give at least one bag file or ROS 2 bag folder")
        if self.beams < 8:
            raise ConfigError(f"--beams {self.beams}: must be at least 8")
        if self.time not in ("header", "record"):
            raise ConfigError(f"--time {self.time!r}: must be 'header' or 'record'")
        if self.rate is not None and not (0 < self.rate <= 1000):
            raise ConfigError(f"--rate {self.rate}: must be above 0 and at most 1000 Hz")
        if not self.track_radius > 0:
            raise ConfigError(f"--track-radius {self.track_radius}: must be above 0 m")
        if not self.max_track_speed > 0:
            raise ConfigError(f"--max-track-speed {self.max_track_speed}: must be above 0 m/s")
        if self.static_obstacles not in ("points", "none"):
            raise ConfigError(f"--static-obstacles {self.static_obstacles!r}: 'points' or 'none'")
        if not self.slice_height > 0:
            raise ConfigError(f"--slice-height {self.slice_height}: must be above 0 m")
        if not 0 <= self.cloud_range_min < self.cloud_range_max:
            raise ConfigError(f"--cloud-range-min {self.cloud_range_min} / --cloud-range-max "
                              f"{self.cloud_range_max}: need 0 <= min < max")  # fmt: skip
        if self.shard_samples is not None and self.shard_samples < 1:
            raise ConfigError(f"--shard-samples {self.shard_samples}: must be at least 1")
        if not self.dry_run and not self.out:
            raise ConfigError("--out: give the dataset folder to write")


@dataclass
class BagData:
    """The scans and robot states of one bag, converted (robot frame scans, world frame state).

    Attributes:
        path: the bag.
        time_ns: (S,) int64 scan stamps kept.
        ranges: (S, beams) float32 resampled ranges, m; +inf = no return.
        robot: (S, 6) float64 ROBOT_* rows, world frame.
        episode: (S,) int64 episode index within the bag.
        step: (S,) int64 step within the episode.
        range_min: m, of the source scans.
        range_max: m, of the source scans.
        info: JSON-able provenance (topics, counts, reasons), for the manifest.
    """

    path: str
    time_ns: np.ndarray
    ranges: np.ndarray
    robot: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    range_min: float
    range_max: float
    info: dict = field(default_factory=dict)
    obstacles: list[np.ndarray] | None = None  # per sample (M_i, OBSTACLE_FIELDS); None: untracked
    depth: np.ndarray | None = None  # (S, rows, cols) float32 z-depth, m
    depth_geometry: DepthGeometry | None = None


@dataclass
class ConvertResult:
    """What :func:`convert_bags` did."""

    out: str | None
    written: list[str]
    samples: int
    seconds: float
    bags: list[dict]
    report: list[str]
    resumed: int = 0  # bags whose shards an earlier, killed run had written


# --- reading ---------------------------------------------------------------------------------


def _bag_error(path: Path, exc: BaseException) -> ShardError:
    """One line naming the bag, why it cannot be read and what to do."""
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    head = b""
    if path.is_file():
        with open(path, "rb") as f:
            head = f.read(16)
    if head.startswith(b"#ROSRECORD V1.") and not head.startswith(b"#ROSRECORD V2.0"):
        version = head[len(b"#ROSRECORD V") :].split(b"\n")[0].decode(errors="replace")
        return ShardError(
            f"{path}: ROS 1 bag format V{version} is obsolete and cannot be read; rewrite it in "
            "format 2.0 with ROS 1's rosbag, which reads it (`rosbag filter OLD.bag NEW.bag True`), "
            "and convert that"
        )
    return ShardError(
        f"{path}: not a readable ROS bag ({type(exc).__name__}: {reason}); give an intact ROS 1 "
        ".bag, ROS 2 bag folder or .mcap file (a truncated ROS 1 bag may be repaired with "
        "`rosbag reindex`)"
    )


def _open_reader(path: Path):
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise ShardError(f"{path}: no such bag file or folder")
    try:  # a folder without metadata.yaml fails in the constructor already
        reader = AnyReader([path], default_typestore=bag_typestore())
        reader.open()
    except VopdataError:
        raise
    except Exception as exc:  # rosbags raises assorted errors (and AssertionError) on bad files
        raise _bag_error(path, exc) from None
    return reader


def _pick(conns, msgtype, flag: str | None, flag_name: str, path: Path, found: dict):
    """The connections of one topic: the flag's, else the busiest topic of ``msgtype`` (a type
    or a tuple of types, the first preferred)."""
    types = (msgtype,) if isinstance(msgtype, str) else tuple(msgtype)
    key = types[0] if len(types) == 1 else "clouds/msg/" + "|".join(t.split("/")[-1] for t in types)
    by_topic: dict[str, list] = {}
    for c in conns:
        by_topic.setdefault(c.topic, []).append(c)
    if flag is not None:
        if flag not in by_topic:
            have = ", ".join(f"{t} ({cs[0].msgtype})" for t, cs in sorted(by_topic.items()))
            raise ConfigError(f"{flag_name} {flag}: no such topic in {path}; it has: {have}")
        if by_topic[flag][0].msgtype not in types:
            raise ConfigError(
                f"{flag_name} {flag}: in {path} it is {by_topic[flag][0].msgtype}, not "
                f"{' or '.join(types)}"
            )
        return flag, by_topic[flag], f"given by {flag_name}"
    counts = {t: sum(c.msgcount for c in cs) for t, cs in sorted(by_topic.items())}
    found[key] = {t: n for t, n in counts.items() if by_topic[t][0].msgtype in types}
    for typ in types:  # the first type with a topic wins
        cands = {t: cs for t, cs in by_topic.items() if cs[0].msgtype == typ}
        if cands:
            topic = max(sorted(cands), key=lambda t: counts[t])
            why = "the only " if len(cands) == 1 else f"the busiest of {len(cands)} "
            return topic, cands[topic], why + f"{typ} topic"
    return None, [], f"no {' or '.join(types)} topic"


def quaternion_yaw(qx, qy, qz, qw):
    """Yaw (rad, about +z, counter-clockwise) of ROS quaternions, which are ordered x, y, z, w."""
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _scan_layout(msg) -> tuple[float, float, int, float, float]:
    return (
        float(msg.angle_min),
        float(msg.angle_increment),
        len(msg.ranges),
        float(msg.range_min),
        float(msg.range_max),
    )


def read_bag(path: str | Path, cfg: BagConfig) -> tuple[dict, dict]:
    """Read the topics of one bag that a conversion uses.

    Returns:
        ``(plan, raw)``: ``plan`` is JSON-able (topics found, used and why); ``raw`` holds the
        scan stamps and ranges as recorded and the state stamps, x, y, yaw (world frame).

    Raises:
        ShardError: the bag cannot be read.
        ConfigError: a topic flag names no topic of the right type, or no state without
            ``assume_static``.
        DatasetError: no scan topic, or a scan narrower than 360 degrees.
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        return _read(reader, path, cfg)
    except VopdataError:
        raise
    except Exception as exc:  # a corrupt message, chunk or index met while reading
        raise _bag_error(path, exc) from None
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a broken reader must not hide the real error
            pass


def _read(reader, path: Path, cfg: BagConfig) -> tuple[dict, dict]:
    conns = list(reader.connections)
    found: dict = {}
    track_c = _track_conns(conns, cfg, path, found)
    scan_t, scan_c, scan_why = _pick(conns, SCAN_TYPE, cfg.scan_topic, "--scan-topic", path, found)
    odom_t, odom_c, odom_why = _pick(conns, ODOM_TYPE, cfg.odom_topic, "--odom-topic", path, found)
    untracked = [c for c in conns if c.topic not in track_c]  # a person's pose is no robot pose
    pose_t, pose_c, pose_why = _pick(untracked, POSE_TYPE, cfg.pose_topic, "--pose-topic", path,
                                     found)  # fmt: skip
    cloud_t, cloud_c, cloud_why = _pick(conns, (CLOUD_TYPE, *LIVOX_TYPES), cfg.cloud_topic,
                                        "--cloud-topic", path, found)  # fmt: skip
    if cloud_t is not None and (cfg.cloud_topic is not None or scan_t is None):
        # A cloud is sliced only when asked for, or when the bag has no LaserScan.
        scan_t, scan_c = cloud_t, cloud_c
        scan_why = f"{cloud_why}, sliced at +-{cfg.slice_height:g} m"
    plan = {
        "path": str(path),
        "topics": {c.topic: c.msgtype for c in conns},
        "found": found,
        "scan_topic": scan_t,
        "scan_why": scan_why,
        "track_topics": sorted(track_c),
    }
    if odom_t is not None and (cfg.pose_topic is None or cfg.odom_topic is not None):
        plan.update(state_topic=odom_t, state_type=ODOM_TYPE, state_why=odom_why)
        state_c = odom_c
    elif pose_t is not None:
        plan.update(state_topic=pose_t, state_type=POSE_TYPE, state_why=pose_why)
        state_c = pose_c
    else:
        plan.update(state_topic=None, state_type=None, state_why="no odometry and no pose topic")
        state_c = []
    if scan_t is None:
        plan["problem"] = (
            f"{path}: no {SCAN_TYPE} topic and no {CLOUD_TYPE} (or Livox CustomMsg) topic (it has: "
            + (", ".join(f"{t} ({m})" for t, m in sorted(plan["topics"].items())) or "no topics")
            + "); record the scan or name it with --scan-topic or --cloud-topic"
        )
        return plan, {}
    cloud = scan_c[0].msgtype in (CLOUD_TYPE, *LIVOX_TYPES)
    it = reader.messages(connections=scan_c)
    first = next(it, None)
    if first is None:
        plan["problem"] = f"{path}: {'cloud' if cloud else 'scan'} topic {scan_t} has no messages"
        return plan, {}
    msg = reader.deserialize(first[2], first[0].msgtype)
    if cloud:
        from vopdata.collectors.bag.cloud import CloudDecoder

        decoder = CloudDecoder(f"{path}: topic {scan_t}")
        imu_t, imu_c, imu_why = _pick(conns, IMU_TYPE, cfg.imu_topic, "--imu-topic", path, found)
        plan.update(imu_topic=imu_t, imu_why=imu_why)
        plan["scan_layout"] = {
            "cloud_type": scan_c[0].msgtype, "points": decoder.count(msg),
            "slice_height": cfg.slice_height, "range_min": cfg.cloud_range_min,
            "range_max": cfg.cloud_range_max, "fov_deg": 360.0,
        }  # fmt: skip
        if hasattr(msg, "fields"):  # PointCloud2: refuse a table without x, y, z before reading
            decoder.dtype(msg)
            plan["scan_layout"].update(
                cloud_fields=[f.name for f in msg.fields], point_step=int(msg.point_step),
                is_bigendian=bool(msg.is_bigendian),
            )  # fmt: skip
    else:
        a_min, inc, n, r_min, r_max = _scan_layout(msg)
        plan["scan_layout"] = {"angle_min": a_min, "angle_increment": inc, "beams": n,
                               "range_min": r_min, "range_max": r_max,
                               "fov_deg": round(math.degrees(min(abs(inc) * n, FULL_CIRCLE)), 3)}  # fmt: skip
    if not state_c and not cfg.assume_static:
        plan["problem"] = (
            f"{path}: no {ODOM_TYPE} or {POSE_TYPE} topic; name one with --odom-topic/"
            "--pose-topic, or pass --assume-static if the robot stood still at the origin"
        )
        return plan, {}
    if cfg.dry_run:
        return plan, {}
    state = _read_state(reader, state_c, plan["state_type"], cfg)
    mount = _mount(reader, conns, path, cfg, msg.header.frame_id.lstrip("/"),
                   state.pop("base_frame", None), plan)  # fmt: skip
    if cloud:
        attitude = _attitude(reader, imu_c, state, cfg, plan)
        raw = _read_clouds(reader, scan_c, decoder, attitude, cfg, mount)
    else:
        raw = _read_scans(reader, scan_c, msg, cfg)
    raw.update(state, mount=mount)
    if cfg.depth_topic:
        raw.update(_read_depth(reader, conns, path, cfg))
    if track_c:
        from vopdata.collectors.bag.tracks import read_tracks

        raw["tracks"] = [read_tracks(reader, cs, cs[0].msgtype, msg.header.frame_id,
                                     cfg.time == "header") for cs in track_c.values()]  # fmt: skip
        raw["scan_frame"] = msg.header.frame_id
    return plan, raw


def _read_depth(reader, conns, path: Path, cfg: BagConfig) -> dict:
    """The depth images, filled and downsampled as they are read, and their camera."""
    from vopdata.collectors.bag.depth import decode_depth, fill_and_downsample, fov_from_camera_info
    from vopdata.records import DepthGeometry

    topic = cfg.depth_topic
    assert topic is not None  # read only with --depth-topic
    image_c = [c for c in conns if c.topic == topic]
    if not image_c or image_c[0].msgtype != IMAGE_TYPE:
        what = f"is {image_c[0].msgtype}" if image_c else "does not exist"
        raise ConfigError(f"--depth-topic {topic}: in {path} it {what}; name a {IMAGE_TYPE} "
                          "topic of 16UC1 or 32FC1 depth")  # fmt: skip
    g = DepthGeometry(mount_height=cfg.depth_mount_height, pitch_deg=cfg.depth_pitch_deg)
    info_c = [c for c in conns if c.msgtype == CAMERA_INFO_TYPE
              and c.topic.rsplit("/", 1)[0] == topic.rsplit("/", 1)[0]]  # fmt: skip
    fov_source = "DepthGeometry defaults (no CameraInfo beside the image topic)"
    for conn, _, data in reader.messages(connections=info_c):
        hfov, vfov = fov_from_camera_info(reader.deserialize(data, conn.msgtype))
        g = DepthGeometry(hfov_deg=hfov, vfov_deg=vfov, mount_height=cfg.depth_mount_height,
                          pitch_deg=cfg.depth_pitch_deg)  # fmt: skip
        fov_source = f"CameraInfo {conn.topic}"
        break
    times, images = [], []
    dropped: dict[str, int] = {}
    for conn, t_rec, data in reader.messages(connections=image_c):
        msg = reader.deserialize(data, conn.msgtype)
        z, why = decode_depth(msg)
        if why:
            dropped[why] = dropped.get(why, 0) + 1
            continue
        assert z is not None  # decode_depth gives an image or a reason
        times.append(_stamp_ns(msg.header.stamp) if cfg.time == "header" else int(t_rec))
        images.append(fill_and_downsample(z, g.rows, g.cols, g.range_max))
    if not images:
        raise DatasetError(f"{path}: depth topic {topic} has no usable image "
                           f"({_describe(dropped) or 'no messages'}); give 16UC1 or 32FC1 depth")  # fmt: skip
    order = np.argsort(np.asarray(times), kind="stable")
    return {"depth_time_ns": np.asarray(times, np.int64)[order],
            "depth_images": np.stack(images)[order], "depth_geometry": g,
            "depth_info": {"topic": topic, "messages": len(images) + sum(dropped.values()),
                           "dropped": dropped, "fov": fov_source}}  # fmt: skip


def _nearest_depth(raw: dict, times: np.ndarray) -> tuple[np.ndarray, dict]:
    """Each sample's nearest depth image (S, rows, cols) and the offsets' summary."""
    dt = raw["depth_time_ns"]
    right = np.minimum(np.searchsorted(dt, times), len(dt) - 1)
    left = np.maximum(right - 1, 0)
    pick = np.where(np.abs(times - dt[left]) <= np.abs(dt[right] - times), left, right)
    off = np.abs(dt[pick] - times)
    info = {**raw["depth_info"], "used": int(len(np.unique(pick))),
            "max_offset_ns": int(off.max()) if len(off) else 0}  # fmt: skip
    return raw["depth_images"][pick], info


def _track_conns(conns, cfg: BagConfig, path: Path, found: dict) -> dict[str, list]:
    """Track topic -> connections: the flags' (each checked), else every topic of a track type."""
    from vopdata.collectors.bag.tracks import TRACK_TYPES

    by_topic: dict[str, list] = {}
    for c in conns:
        by_topic.setdefault(c.topic, []).append(c)
    if cfg.tracks_topics:
        ok = (*TRACK_TYPES, POSE_TYPE)
        for t in cfg.tracks_topics:
            if t not in by_topic:
                raise ConfigError(f"--tracks-topic {t}: no such topic in {path}")
            if by_topic[t][0].msgtype not in ok:
                raise ConfigError(f"--tracks-topic {t}: in {path} it is {by_topic[t][0].msgtype}, "
                                  f"not one of {', '.join(ok)}")  # fmt: skip
        return {t: by_topic[t] for t in cfg.tracks_topics}
    out = {t: cs for t, cs in sorted(by_topic.items()) if cs[0].msgtype in TRACK_TYPES}
    found["tracks"] = {t: sum(c.msgcount for c in cs) for t, cs in out.items()}
    return out


def _attitude(reader, imu_c, state: dict, cfg: BagConfig, plan: dict):
    """Stamps (K,) and ROS quaternions (K, 4) x, y, z, w that level the clouds, and their source.

    The IMU's orientation when it has one (REP 145: orientation_covariance[0] = -1 says it has
    none), else the odometry or pose orientation, else none (the clouds are taken as level).
    """
    use_header = cfg.time == "header"
    if imu_c:
        times, rows = [], []
        for conn, t_rec, data in reader.messages(connections=imu_c):
            m = reader.deserialize(data, conn.msgtype)
            if m.orientation_covariance[0] == -1.0:
                continue
            q = m.orientation
            times.append(_stamp_ns(m.header.stamp) if use_header else int(t_rec))
            rows.append((q.x, q.y, q.z, q.w))
        if rows:
            keep, _, _ = _monotonic(np.asarray(times, np.int64))
            plan["attitude"] = f"IMU orientation ({plan['imu_topic']})"
            return np.asarray(times, np.int64)[keep], np.asarray(rows)[keep]
        plan["attitude_note"] = f"{plan['imu_topic']} has no orientation (REP 145)"
    if len(state["state_time_ns"]):
        keep, _, _ = _monotonic(state["state_time_ns"])
        plan["attitude"] = f"{plan['state_type']} orientation ({plan['state_topic']})"
        return state["state_time_ns"][keep], state["state_xyq"][keep, 2:6]
    plan["attitude"] = "none: the clouds are taken as level"
    return np.zeros(0, np.int64), np.zeros((0, 4))


def _read_clouds(reader, conns, decoder, attitude, cfg: BagConfig, mount=None) -> dict:
    """Each PointCloud2 sliced into a scan on the dataset's beams (see :mod:`.cloud`).

    With a ``mount`` (:class:`~vopdata.collectors.bag.tf.Mount`) the points are moved into the
    base frame first; ranges are then from the base's origin, the slice at sensor height.
    """
    from vopdata.collectors.bag.cloud import Attitude, level_rotations, livox_raw, slice_columns
    from vopdata.schema import ANGLE_MIN

    att = Attitude(*attitude)
    use_header = cfg.time == "header"
    times, ranges, lost = [], [], []
    dropped: dict[str, int] = {}
    nonfinite = empty_slice = 0
    livox = conns[0].msgtype in LIVOX_TYPES
    for conn, t_rec, data in reader.messages(connections=conns):
        if livox:  # viewed in place: rosbags would build one object per point
            t, cols, why = livox_raw(data, reader.is2)
        else:
            msg = reader.deserialize(data, conn.msgtype)
            cols, why = decoder.columns(msg)
            t = _stamp_ns(msg.header.stamp)
        t = t if use_header else int(t_rec)
        if why:
            dropped[why] = dropped.get(why, 0) + 1
            lost.append(t)  # a missing sample: the episode ends there
            continue
        rot = level_rotations(att.at([t]))[0]  # (3, 3) levels the robot frame at t
        offset = (0.0, 0.0)
        if mount is not None:  # sensor -> base frame, then levelled; z stays sensor-relative
            offset = (rot @ mount.translation)[:2]
            rot = rot @ mount.rotation
        scan, bad = slice_columns(cols, rot, cfg.slice_height, cfg.beams, cfg.cloud_range_min,
                                  cfg.cloud_range_max, offset)  # fmt: skip
        nonfinite += bad  # of every cloud type: the kernel skips and counts them
        empty_slice += int(np.isinf(scan).all())
        times.append(t)
        ranges.append(scan)
    return {
        "scan_time_ns": np.asarray(times, dtype=np.int64),
        "scan_ranges": np.asarray(ranges, dtype=np.float32).reshape(len(ranges), cfg.beams),
        "scan_layout": (
            ANGLE_MIN,
            FULL_CIRCLE / cfg.beams,
            cfg.beams,
            cfg.cloud_range_min,
            cfg.cloud_range_max,
        ),  # fmt: skip
        "scan_layout_mismatch": 0,
        "lost_time_ns": np.asarray(lost, dtype=np.int64),
        "cloud": {
            "dropped": dropped,
            "nonfinite_points_dropped": nonfinite,
            "clouds_without_points_in_the_slice": empty_slice,
        },  # fmt: skip
    }


def _read_scans(reader, conns, first_msg, cfg: BagConfig) -> dict:
    layout = _scan_layout(first_msg)
    times, ranges, mismatched = [], [], 0
    use_header = cfg.time == "header"

    def take(t_rec, msg):
        nonlocal mismatched
        if _scan_layout(msg)[:3] != layout[:3]:
            mismatched += 1  # a scan of another angular layout cannot share the resampling map
            return
        times.append(_stamp_ns(msg.header.stamp) if use_header else int(t_rec))
        ranges.append(msg.ranges)

    # messages() starts again from the beginning, so the first scan is read once more here.
    for conn, t_rec, data in reader.messages(connections=conns):
        take(t_rec, reader.deserialize(data, conn.msgtype))
    return {
        "scan_time_ns": np.asarray(times, dtype=np.int64),
        "scan_ranges": np.asarray(ranges, dtype=np.float32).reshape(len(ranges), layout[2]),
        "scan_layout": layout,
        "scan_layout_mismatch": mismatched,
    }


def _read_state(reader, conns, msgtype: str | None, cfg: BagConfig) -> dict:
    if not conns:
        return {"state_time_ns": np.zeros(0, np.int64), "state_xyq": np.zeros((0, 6))}
    use_header = cfg.time == "header"
    times, rows, child = [], [], None
    for conn, t_rec, data in reader.messages(connections=conns):
        msg = reader.deserialize(data, conn.msgtype)
        if child is None and msgtype == ODOM_TYPE:
            child = msg.child_frame_id.lstrip("/")  # the robot's base frame
        pose = msg.pose.pose if msgtype == ODOM_TYPE else msg.pose
        p, q = pose.position, pose.orientation
        times.append(_stamp_ns(msg.header.stamp) if use_header else int(t_rec))
        rows.append((p.x, p.y, q.x, q.y, q.z, q.w))  # ROS quaternion order: x, y, z, w
    return {
        "state_time_ns": np.asarray(times, dtype=np.int64),
        "state_xyq": np.asarray(rows, dtype=np.float64).reshape(len(rows), 6),
        "base_frame": child or None,
    }


def _mount(reader, conns, path: Path, cfg: BagConfig, sensor: str, base: str | None, plan: dict):
    """The scan frame's mount on the base frame from /tf and /tf_static; None: the same frame.

    Without any tf topic the scan frame is taken as the robot frame (recorded), unless
    ``--base-frame`` asked for another frame.
    """
    from vopdata.collectors.bag.tf import TF_TYPES, read_mount

    base = cfg.base_frame or base or "base_link"
    if sensor == base:
        return None
    tf_c = [c for c in conns if c.msgtype in TF_TYPES]
    if not tf_c:
        if cfg.base_frame is not None:
            raise DatasetError(f"{path}: the scan frame is {sensor}, not --base-frame {base}, and "
                               "the bag has no /tf or /tf_static to relate them; record tf_static "
                               "or drop --base-frame")  # fmt: skip
        plan["mount"] = {"sensor": sensor, "note": "no tf: the scan frame is the robot frame"}
        return None
    mount, info = read_mount(reader, tf_c, base, sensor)
    if mount is None:
        raise DatasetError(f"{path}: no /tf or /tf_static chain from base frame {base} to the scan "
                           f"frame {sensor} (frames: {', '.join(info['frames']) or 'none'}); name "
                           "the base with --base-frame or record the sensor's tf_static")  # fmt: skip
    plan["mount"] = {"base": base, "sensor": sensor, **mount.to_dict(), **info}
    return mount


# --- conversion ------------------------------------------------------------------------------


def _beam_map(angle_min: float, inc: float, n_src: int, beams: int):
    """Source -> target beam maps for a 360-degree scan (angles in the robot frame, rad)."""
    from vopdata.schema import ANGLE_MIN, beam_angles

    step = FULL_CIRCLE / beams
    src_angle = angle_min + inc * np.arange(n_src)
    tgt = np.rint((src_angle - ANGLE_MIN) / step).astype(np.int64) % beams  # nearest target
    order = np.argsort(tgt, kind="stable")
    sorted_tgt = tgt[order]
    starts = np.flatnonzero(np.r_[True, sorted_tgt[1:] != sorted_tgt[:-1]])
    # Target beams no source beam rounds to (a source coarser than the target): the nearest
    # source beam, by angle modulo the full circle.
    tgt_angle = beam_angles(beams)  # (beams,) the dataset's layout, robot frame
    nearest = np.rint(np.mod(tgt_angle - angle_min, FULL_CIRCLE) / abs(inc)).astype(np.int64)
    if inc < 0:
        nearest = -nearest
    nearest %= n_src
    return order, starts, sorted_tgt[starts], nearest


def scan_sector(angle_min: float, angle_increment: float, n: int) -> tuple[float, float] | None:
    """The sector (rad, robot frame, counter-clockwise edges) a scan's beams cover; None for 360.

    Each source beam covers half an increment either side of its centre.
    """
    if abs(angle_increment) * n >= FULL_CIRCLE - 0.5 * abs(angle_increment) - 1e-6:
        return None
    ends = (angle_min, angle_min + angle_increment * (n - 1))
    half = 0.5 * abs(angle_increment)
    return min(ends) - half, max(ends) + half


def resample_scans(ranges, angle_min, angle_increment, range_min, range_max, beams):
    """Resample scans onto ``beams`` beams at ``-pi + j * 2*pi / beams``.

    A scan narrower than 360 degrees leaves the target beams outside its sector
    (:func:`scan_sector`, the rule of :func:`vopdata.schema.fov_beam_mask`) NaN: unseen.

    Args:
        ranges: (S, n) source ranges, m, beam i at ``angle_min + i * angle_increment`` (rad,
            robot frame).
        angle_min: rad.
        angle_increment: rad (may be negative).
        range_min: m; shorter ranges become +inf.
        range_max: m; longer ranges become +inf.
        beams: target beams.

    Returns:
        (S, beams) float32, m; +inf = no return, NaN = outside the field of view. A target beam
        takes the nearest range of the source beams nearest to it, else the range of its
        nearest source beam.
    """
    from vopdata.schema import beam_angles, fov_beam_mask

    r = np.asarray(ranges, dtype=np.float32)
    n_src = r.shape[1]
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(r) | (r < range_min) | (r > range_max)
    r = np.where(bad, np.float32(np.inf), r)
    order, starts, targets, nearest = _beam_map(angle_min, angle_increment, n_src, beams)
    sector = scan_sector(angle_min, angle_increment, n_src)
    if sector is not None:
        # Nearest source beam by angle inside the sector (the full-circle map wraps around).
        rel = np.mod(beam_angles(beams) - sector[0], FULL_CIRCLE)  # (beams,) ccw from the edge
        k = np.clip((rel / abs(angle_increment)).astype(np.int64), 0, n_src - 1)
        nearest = k if angle_increment > 0 else n_src - 1 - k
    out = r[:, nearest]
    out[:, targets] = np.minimum.reduceat(r[:, order], starts, axis=1)
    if sector is not None:
        out[:, ~fov_beam_mask(*sector, beams)] = np.nan  # unseen, not "no return"
    return out


def interpolate_state(state_time_ns, xyq, time_ns, half_window_ns=VELOCITY_HALF_WINDOW_NS):
    """World-frame ROBOT_* rows at ``time_ns`` from timed poses.

    Args:
        state_time_ns: (K,) increasing int64 stamps of the poses.
        xyq: (K, 6) x, y (m, world frame) and the ROS quaternion x, y, z, w.
        time_ns: (S,) int64 stamps inside ``[state_time_ns[0], state_time_ns[-1]]``.
        half_window_ns: half window of the central difference for velocities.

    Returns:
        (S, 6) float64 x, y (m), yaw (rad, unwrapped: continuous over the bag), vx, vy (m/s, world
        frame),
        wz (rad/s).
    """
    from vopdata.schema import ROBOT_FIELDS, ROBOT_VX, ROBOT_WZ, ROBOT_X, ROBOT_Y, ROBOT_YAW

    # Seconds relative to the first pose, so float64 keeps sub-nanosecond resolution.
    t0 = int(state_time_ns[0])
    ts = (np.asarray(state_time_ns, np.int64) - t0).astype(np.float64)
    yaw_u = np.unwrap(quaternion_yaw(xyq[:, 2], xyq[:, 3], xyq[:, 4], xyq[:, 5]))

    def pose_at(t):
        return (np.interp(t, ts, xyq[:, 0]), np.interp(t, ts, xyq[:, 1]), np.interp(t, ts, yaw_u))

    t = (np.asarray(time_ns, np.int64) - t0).astype(np.float64)
    x, y, yaw = pose_at(t)
    lo = np.clip(t - half_window_ns, ts[0], ts[-1])
    hi = np.clip(t + half_window_ns, ts[0], ts[-1])
    (x0, y0, a0), (x1, y1, a1) = pose_at(lo), pose_at(hi)
    dt = np.maximum(hi - lo, 1.0) * 1e-9  # s; a single pose gives zero velocity
    out = np.zeros((len(t), ROBOT_FIELDS))
    out[:, ROBOT_X], out[:, ROBOT_Y] = x, y
    out[:, ROBOT_YAW] = yaw  # unwrapped, as the schema says RobotState.yaw is
    out[:, ROBOT_VX], out[:, ROBOT_VX + 1] = (x1 - x0) / dt, (y1 - y0) / dt
    out[:, ROBOT_WZ] = (a1 - a0) / dt
    return out


def _monotonic(time_ns: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Indices of stamps after every earlier kept stamp; counts of duplicates and of regressions."""
    if len(time_ns) == 0:
        return np.zeros(0, np.int64), 0, 0
    running = np.maximum.accumulate(time_ns)
    prev = np.r_[np.iinfo(np.int64).min, running[:-1]]
    keep = time_ns > prev
    dup = int(np.count_nonzero(time_ns == prev))
    return np.flatnonzero(keep), dup, int(np.count_nonzero(~keep)) - dup


def convert_one(path: str | Path, cfg: BagConfig) -> tuple[dict, BagData | None]:
    """Read and convert one bag; ``(plan, None)`` on a dry run."""
    plan, raw = read_bag(path, cfg)
    if "problem" in plan and not cfg.dry_run:
        _refuse(plan)
    if cfg.dry_run:
        return plan, None
    a_min, inc, n_src, r_min, r_max = raw["scan_layout"]
    times, ranges = raw["scan_time_ns"], raw["scan_ranges"]
    dropped = {}
    if raw["scan_layout_mismatch"]:
        dropped["angular layout differs from the first scan"] = raw["scan_layout_mismatch"]
    dropped.update(raw.get("cloud", {}).get("dropped", {}))
    keep, dup, back = _monotonic(times)
    if dup:
        dropped["duplicate stamp"] = dup
    if back:
        dropped["stamp before an earlier scan"] = back
    times, ranges = times[keep], ranges[keep]

    st, sx = raw["state_time_ns"], raw["state_xyq"]
    state_info: dict[str, Any] = {"messages": int(len(st))}
    if len(st):
        skeep, sdup, sback = _monotonic(st)
        state_info["dropped"] = {k: v for k, v in (("duplicate stamp", sdup),
                                 ("stamp before an earlier message", sback)) if v}  # fmt: skip
        st, sx = st[skeep], sx[skeep]
        inside = (times >= st[0]) & (times <= st[-1])
        if (~inside).any():
            dropped["outside the state messages' time span"] = int(np.count_nonzero(~inside))
        times, ranges = times[inside], ranges[inside]
    if len(times) == 0:
        raise DatasetError(
            f"{path}: no scan left to convert ({_describe(dropped) or 'no scans'}); "
            + (
                "record or name a cloud topic with points (--cloud-topic)"
                if set(dropped) <= {"empty cloud", "truncated data"}
                else "check the stamps (try --time record) and the odometry topic"
            )
        )
    # Episodes: a jump over GAP_PERIODS median periods starts a new one at step 0.
    d = np.diff(times)
    period = float(np.median(d)) if len(d) else 0.0
    new_ep = np.r_[True, d > GAP_PERIODS * period] if len(d) else np.array([True])
    after_lost = np.searchsorted(times, raw.get("lost_time_ns", np.zeros(0, np.int64)))
    new_ep[after_lost[(after_lost > 0) & (after_lost < len(times))]] = True  # a dropped sample
    episode = np.cumsum(new_ep) - 1
    rate_info = None
    scans_used = len(times)  # distinct scans in the samples (--rate may repeat or skip some)
    if cfg.rate is not None:
        pick, episode, rate_info = rate_grid(times, episode, cfg.rate)
        if rate_info["scans_not_picked"]:
            dropped["not picked by --rate"] = rate_info["scans_not_picked"]
        scans_used = len(times) - rate_info["scans_not_picked"]
        times, ranges = rate_info.pop("time_ns"), ranges[pick]
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    step = np.arange(len(times)) - starts[episode]  # episodes are 0, 1, ... in time order
    if len(st):
        robot = interpolate_state(st, sx, times)
        state_info["used"] = int(len(st))
        state_info["interpolated_to_samples"] = int(len(times))
    else:
        robot = np.zeros((len(times), 6))  # assume_static: at the world origin, standing still
        state_info["assumed"] = "static at the world origin (--assume-static)"
    mount = raw.get("mount")
    if mount is not None and "cloud" not in raw:
        scans, sector = resample_mounted(ranges, a_min, inc, r_min, r_max, cfg.beams, mount)
    else:
        scans = resample_scans(ranges, a_min, inc, r_min, r_max, cfg.beams)
        sector = scan_sector(a_min, inc, n_src)
    obstacles = track_info = None
    if "tracks" in raw:
        from vopdata.collectors.bag.tracks import sample_obstacles, screen_tracks, to_world
        from vopdata.schema import ROBOT_YAW, fov_beam_mask

        def world(tr):  # robot-frame observations moved by the robot's pose at their stamps
            if not tr.robot_frame:
                return tr
            if not len(st):  # assume_static: the robot frame is the world frame
                return to_world(tr, np.zeros((len(tr.time_ns), 3)))
            rows = interpolate_state(st, sx, np.clip(tr.time_ns, st[0], st[-1]))
            return to_world(tr, rows[:, [0, 1, ROBOT_YAW]])

        valid = None if sector is None else fov_beam_mask(*sector, cfg.beams)
        for topic in raw["tracks"]:
            _check_track_span(path, topic, times, cfg)
        found = [tr for topic in raw["tracks"] for tr in topic.tracks]
        tracks, screened = screen_tracks([world(tr) for tr in found], times, cfg.max_track_speed,
                                         VELOCITY_HALF_WINDOW_NS)  # fmt: skip
        repeated = sum(topic.repeated for topic in raw["tracks"])
        o_drop = {**({"repeated stamp": repeated} if repeated else {}),
                  **screened["observations_dropped"]}  # fmt: skip
        obstacles = sample_obstacles(tracks, times, robot, scans, valid, cfg.track_radius,
                                     cfg.static_obstacles == "points", VELOCITY_HALF_WINDOW_NS)  # fmt: skip
        in_robot = any(tr.robot_frame for tr in found)
        track_info = {
            "topics": plan["track_topics"],
            "messages": int(sum(len(topic.stamps_ns) for topic in raw["tracks"])),
            "tracks": screened["tracks_used"], "tracks_found": len(found),
            "tracks_dropped": screened["tracks_dropped"],
            "observations": int(sum(topic.observations for topic in raw["tracks"])),
            "observations_used": screened["observations_used"], "observations_dropped": o_drop,
            "max_speed": cfg.max_track_speed,
            "frame": f"robot ({raw['scan_frame']})" if in_robot else
            "world (taken as the odometry frame)",
            "radius": cfg.track_radius, "static_obstacles": cfg.static_obstacles,
            "obstacles_per_sample": float(np.mean([len(o) for o in obstacles])),
        }  # fmt: skip
    info = {
        **_source_info(Path(path)),
        "scan_topic": plan["scan_topic"],
        "state_topic": plan["state_topic"],
        "state_type": plan["state_type"],
        "time": cfg.time,
        "scan_layout": plan["scan_layout"],
        "scans": {
            "messages": int(len(raw["scan_time_ns"]))
            + int(sum(raw.get("cloud", {}).get("dropped", {}).values())),
            "used": int(scans_used),
            "dropped": dropped,
        },  # fmt: skip
        "state": state_info,
        "episodes": int(len(starts)),
        "samples": int(len(times)),
        "median_scan_period_ns": int(period),
        "sample_period_ns": int(rate_info["period_ns"] if rate_info else period),
        "scan_fov": None if sector is None else {"angle_min": sector[0], "angle_max": sector[1]},
    }
    if rate_info:
        info["rate"] = rate_info
    if track_info:
        info["tracks"] = track_info
    if "mount" in plan:
        info["mount"] = plan["mount"]
    depth = None
    if "depth_images" in raw:
        depth, info["depth"] = _nearest_depth(raw, times)
    if "cloud" in raw:
        info["cloud"] = {k: v for k, v in raw["cloud"].items() if k != "dropped"}
        info["cloud"]["attitude"] = plan["attitude"]
        if "attitude_note" in plan:
            info["cloud"]["attitude_note"] = plan["attitude_note"]
    return plan, BagData(str(path), times, scans, robot, episode, step, r_min, r_max, info,
                         obstacles, depth, raw.get("depth_geometry"))  # fmt: skip


def _check_track_span(path, topic, times: np.ndarray, cfg: BagConfig) -> None:
    """Refuse a tracks topic none of whose messages falls inside the samples' time span."""
    st = topic.stamps_ns
    if not len(st) or ((st >= times[0]) & (st <= times[-1])).any():
        return
    fix = (
        "its header stamps are unset or on another clock: convert with --time record (the "
        "bag's record time), or name the right topic with --tracks-topic"
        if cfg.time == "header"
        else "it was recorded at other times than the scans: name the right topic with "
        "--tracks-topic, or try --time header"
    )
    raise DatasetError(
        f"{path}: tracks topic {topic.topic}: none of its {len(st)} messages falls inside the "
        f"scans' time span ({cfg.time} stamps: tracks {_secs(st.min())} to {_secs(st.max())} s, "
        f"scans {_secs(times[0])} to {_secs(times[-1])} s); {fix}"
    )


def _secs(ns) -> str:
    """Int ns as seconds with millisecond digits, exactly (no float rounding of 1e18 ns)."""
    ns = int(ns)
    sign, ns = ("-" if ns < 0 else ""), abs(ns)
    return f"{sign}{ns // 10**9}.{ns % 10**9 // 10**6:03d}"


def resample_mounted(
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    beams: int,
    mount: Mount,
) -> tuple[np.ndarray, tuple[float, float] | None]:
    """Scans of a sensor mounted off the base (:class:`~vopdata.collectors.bag.tf.Mount`).

    Each return becomes a point in the base frame (a planar scanner mounted level: only the
    mount's x, y and yaw are used) and is binned by its base-frame angle, nearest per beam.
    Beams no return falls into are no return (+inf); a narrow field of view's sector is turned
    by the mount's yaw (its offset ignored) and the beams outside it are NaN.

    Returns:
        ``(scans, sector)``: (S, beams) float32, and the sector or None (360 degrees).
    """
    from vopdata.schema import fov_beam_mask

    r = np.asarray(ranges, np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    yaw = mount.yaw
    a = angle_min + angle_increment * np.arange(r.shape[1]) + yaw  # (n,) base-frame directions
    rr = np.where(ok, r, 0.0)
    px = mount.translation[0] + rr * np.cos(a)  # (S, n) base frame
    py = mount.translation[1] + rr * np.sin(a)
    dist = np.hypot(px, py)
    step = 2.0 * np.pi / beams
    j = np.rint((np.arctan2(py, px) + np.pi) / step).astype(np.int64) % beams
    flat = np.full(r.shape[0] * beams, np.inf)
    row = np.arange(r.shape[0])[:, None] * beams
    np.minimum.at(flat, (row + j)[ok], dist[ok])
    out = flat.reshape(r.shape[0], beams).astype(np.float32)
    sector = scan_sector(angle_min, angle_increment, r.shape[1])
    if sector is not None:
        sector = (sector[0] + yaw, sector[1] + yaw)
        out[:, ~fov_beam_mask(*sector, beams)] = np.nan
    return out, sector


def rate_grid(time_ns: np.ndarray, episode: np.ndarray, rate_hz: float):
    """Resample scan stamps to ``rate_hz``: per episode a grid from its first stamp.

    Each grid stamp takes the scan nearest to it in time (a scan's ranges are never blended);
    the sample's stamp is the grid stamp, so the robot state is interpolated there.

    Returns:
        ``(pick, episode, info)``: (S',) indices of the scans used, (S',) their episodes, and
        JSON-able counts (``time_ns`` holds the (S',) grid stamps; popped by the caller).
    """
    period = int(round(1e9 / rate_hz))
    picks, eps, grid = [], [], []
    bounds = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1], True])
    for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        t = time_ns[lo:hi]
        g = t[0] + period * np.arange((int(t[-1]) - int(t[0])) // period + 1, dtype=np.int64)
        right = np.minimum(np.searchsorted(t, g), len(t) - 1)  # first scan at or after g
        left = np.maximum(right - 1, 0)
        j = np.where(np.abs(g - t[left]) <= np.abs(t[right] - g), left, right)  # the nearer
        picks.append(lo + j)
        eps.append(episode[lo + j])
        grid.append(g)
    pick = np.concatenate(picks)
    used = np.unique(pick)
    offset = np.abs(np.concatenate(grid) - time_ns[pick])
    info = {
        "hz": float(rate_hz),
        "period_ns": period,
        "scans_not_picked": int(len(time_ns) - len(used)),
        "scans_repeated": int(len(pick) - len(used)),
        "max_scan_offset_ns": int(offset.max()) if len(offset) else 0,
        "time_ns": np.concatenate(grid),
    }
    return pick, np.concatenate(eps), info


def _refuse(plan: dict) -> None:
    """Raise the one-line error of a plan's problem."""
    problem = plan["problem"]
    raise (ConfigError if "--assume-static" in problem else DatasetError)(problem)


def _describe(counts: dict) -> str:
    return ", ".join(f"{v} {k}" for k, v in counts.items())


def _source_info(path: Path) -> dict:
    from vopdata.io.dataset import sha256_file

    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    if len(files) == 1:
        digest = sha256_file(files[0])
    else:  # a ROS 2 folder: the hash of "relative path  sha256" lines, in path order
        import hashlib

        lines = "".join(f"{f.relative_to(path)}  {sha256_file(f)}\n" for f in files)
        digest = hashlib.sha256(lines.encode()).hexdigest()
    return {"path": str(path), "size": int(sum(f.stat().st_size for f in files)),
            "sha256": digest}  # fmt: skip


def _write_shards(data: BagData, cfg: BagConfig, first_index: int, generator) -> list[str]:
    from vopdata.io import ShardWriter, shard_name
    from vopdata.records import ScanGeometry, StepBatch
    from vopdata.schema import SAMPLE_PERIOD_KEY, SCAN_FOV_KEY, Termination

    geometry = ScanGeometry(beams=cfg.beams, range_min=data.range_min, range_max=data.range_max)
    n = len(data.time_ns)
    size = cfg.shard_samples or n
    last = np.r_[data.episode[1:] != data.episode[:-1], True]  # an episode's last sample
    written = []
    zeros = np.zeros(1, np.int64)
    nan2, nan3 = np.full((1, 2), np.nan), np.full((1, 3), np.nan)
    scenario = f"bag:{Path(data.path).stem if Path(data.path).is_file() else Path(data.path).name}"
    extra = {SAMPLE_PERIOD_KEY: str(data.info["sample_period_ns"])}
    if data.info["scan_fov"] is not None:
        extra[SCAN_FOV_KEY] = json.dumps(data.info["scan_fov"])
    assert cfg.out is not None  # convert_bags: check() requires --out but on a dry run
    for k, lo in enumerate(range(0, n, size)):
        path = Path(cfg.out) / shard_name(first_index + k)
        with ShardWriter(path, scenario=scenario, geometry=geometry, generator=generator,
                         extra_metadata=extra, depth_geometry=data.depth_geometry) as w:  # fmt: skip
            for i in range(lo, min(lo + size, n)):
                w.write_step(StepBatch(
                    time_ns=int(data.time_ns[i]), env_ids=zeros,
                    episode_ids=np.array([data.episode[i]]), steps=np.array([data.step[i]]),
                    ranges=data.ranges[i : i + 1], robot=data.robot[i : i + 1], command=nan3,
                    goal=nan2, collision=np.zeros(1, bool),
                    obstacles=None if data.obstacles is None else data.obstacles[i][None],
                    depth=None if data.depth is None else data.depth[i : i + 1],
                    termination=np.array([Termination.TIMEOUT if last[i] else Termination.NONE]),
                    curriculum_level=zeros,
                ))  # fmt: skip
        written.append(str(path))
    return written


def convert_bags(cfg: BagConfig) -> ConvertResult:
    """Convert every bag of ``cfg.paths`` (see the module docstring); write the manifest.

    Raises:
        VopdataError: a one-line message naming the bag (or flag) and the fix.
    """
    from dataclasses import replace

    from vopdata.io import GeneratorInfo, write_manifest

    cfg.check()
    t0 = _time.perf_counter()
    # A cheap first pass (the first scan of each bag): problems and range limits before writing.
    plans = [read_bag(p, replace(cfg, dry_run=True))[0] for p in cfg.paths]
    report = [_plan_line(p, cfg) for p in plans]
    if cfg.dry_run:
        return ConvertResult(None, [], 0, _time.perf_counter() - t0, [], report)
    for plan in plans:
        if "problem" in plan:
            _refuse(plan)
    ranges = {(p["scan_layout"]["range_min"], p["scan_layout"]["range_max"]) for p in plans}
    if len(ranges) > 1:
        raise DatasetError(
            f"{', '.join(cfg.paths)}: scans of different range limits "
            f"({'; '.join(f'{lo:g} to {hi:g} m' for lo, hi in sorted(ranges))}); convert "
            "each bag into its own --out folder (a dataset has one scan geometry)"
        )
    assert cfg.out is not None  # check() requires --out but on a dry run
    out = Path(cfg.out)
    for stale in out.glob("shard-*.mcap.tmp*"):  # a killed run's temp files; shards are intact
        stale.unlink(missing_ok=True)
    # Where the dataset is written is not how it was made: "out" stays out, for equal bytes.
    config = {k: v for k, v in asdict(cfg).items() if k not in ("paths", "dry_run", "out")}
    written: list[str] = []
    sources: list[dict] = []
    resumed = 0
    for p in cfg.paths:
        done = _converted(out, len(written), p, config, cfg)
        if done is not None:  # written by an earlier, killed run with this config: kept
            info, shards = done
            resumed += 1
        else:
            _, data = convert_one(p, cfg)
            assert data is not None  # None only on a dry run
            info = data.info
            # Each shard records its own bag, so a resumed run can recognise it.
            gen = GeneratorInfo(collector="bag", config={**config, "sources": [info]}, seed=None)
            shards = _write_shards(data, cfg, len(written), gen)
        sources.append(info)
        written += shards
    generator = GeneratorInfo(collector="bag", config={**config, "sources": sources}, seed=None)
    write_manifest(cfg.out, generator=generator)
    return ConvertResult(
        cfg.out, written, int(sum(s["samples"] for s in sources)), _time.perf_counter() - t0,
        sources, report, resumed,
    )  # fmt: skip


def _converted(out: Path, first: int, path, config: dict, cfg: BagConfig):
    """``(source info, shard paths)`` when shards ``first``... already hold this bag, converted
    with this config from these very bytes (sha256); else None."""
    from mcap.reader import make_reader

    from vopdata.io import shard_name

    f = out / shard_name(first)
    if not f.is_file():
        return None
    try:
        with open(f, "rb") as fh:  # the metadata record only: the summary points at it
            meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}.get("vopdata", {})
        gen = json.loads(meta.get("generator") or "null") or {}
        old = dict(gen.get("config") or {})
        (src,) = old.pop("sources")
    except Exception:  # noqa: BLE001 - any unreadable file is simply converted again, over it
        return None
    if old != json.loads(json.dumps(config)) or src.get("path") != str(path):
        return None
    if src.get("sha256") != _source_info(Path(path))["sha256"]:
        return None
    n = -(-src["samples"] // (cfg.shard_samples or src["samples"]))
    shards = [out / shard_name(first + k) for k in range(n)]
    if not all(s.is_file() for s in shards):
        return None
    return src, [str(s) for s in shards]


def _plan_line(plan: dict, cfg: BagConfig) -> str:
    found = "; ".join(
        f"{t.split('/')[-1]}: {', '.join(f'{k} x{v}' for k, v in c.items()) or 'none'}"
        for t, c in plan.get("found", {}).items()
    )
    state = plan.get("state_topic") or (
        "none: robot static at the origin (--assume-static)" if cfg.assume_static else "none"
    )
    line = (
        f"{plan['path']}: found {found}. scan: {plan.get('scan_topic')} ({plan.get('scan_why')}); "
        f"state: {state} ({plan.get('state_why')}); time: {cfg.time}"
    )
    if "imu_topic" in plan:  # a cloud: what levels it
        line += f"; imu: {plan['imu_topic']} ({plan['imu_why']})"
    if "problem" in plan:
        line += f"; WOULD FAIL: {plan['problem']}"
    return line
