"""``vopdata collect bag ...``: convert recorded ROS bags into a dataset folder."""

from __future__ import annotations

__all__ = ["register", "run_bag"]


def register(sub) -> None:
    """Add ``bag`` to ``vopdata collect``."""
    s = sub.add_parser(
        "bag",
        help="convert ROS 1/ROS 2 bags (scans or clouds, odometry, tracks) into shards",
        description="Convert ROS 1 .bag files, ROS 2 bag folders (sqlite3 or mcap) and .mcap "
        "files into a dataset folder: one shard per bag, scans resampled onto --beams beams "
        "(beams outside a narrower field of view are NaN: unseen), robot state interpolated from odometry (or a pose topic) to the scan "
        "stamps, obstacle tracks (with the scan's static structure) for labels.",
    )
    s.add_argument("paths", nargs="+", metavar="PATH", help="bag file or ROS 2 bag folder")
    s.add_argument(
        "--out", default=None, help="dataset folder to write (required unless --dry-run)"
    )
    s.add_argument("--scan-topic", default=None, help="LaserScan topic (default: by type)")
    s.add_argument("--cloud-topic", default=None,
                   help="sensor_msgs/PointCloud2 or livox_ros_driver2/CustomMsg topic to slice "
                   "into scans (default: by type, used when the bag has no LaserScan)")  # fmt: skip
    s.add_argument("--imu-topic", default=None,
                   help="sensor_msgs/Imu topic whose orientation levels the clouds (default: by "
                   "type; without one, the odometry or pose orientation)")  # fmt: skip
    s.add_argument("--slice-height", type=float, default=0.1, metavar="H",
                   help="keep cloud points within +-H m of the plane at sensor height "
                   "(default: 0.1)")  # fmt: skip
    s.add_argument("--cloud-range-min", type=float, default=0.1, metavar="M",
                   help="nearer cloud points are no return (default: 0.1 m)")  # fmt: skip
    s.add_argument("--cloud-range-max", type=float, default=10.0, metavar="M",
                   help="farther cloud points are no return; the shards' range_max "
                   "(default: 10.0 m)")  # fmt: skip
    s.add_argument("--tracks-topic", action="append", default=None, metavar="T",
                   help="obstacle tracks: geometry_msgs/PoseArray, people_msgs/People, or one "
                   "geometry_msgs/PoseStamped per person; repeatable (default: every PoseArray "
                   "and People topic)")  # fmt: skip
    s.add_argument("--track-radius", type=float, default=0.3, metavar="R",
                   help="radius of a tracked obstacle's circle (default: 0.3 m)")  # fmt: skip
    # 5.0 is tracks.MAX_TRACK_SPEED, written out: registering a verb imports no rosbags.
    s.add_argument("--max-track-speed", type=float, default=5.0, metavar="V",
                   help="track observations faster than V m/s are implausible: dropped and "
                   "counted (default: 5.0)")  # fmt: skip
    s.add_argument("--static-obstacles", choices=("points", "none"), default="points",
                   help="with tracks: scan returns no track explains become static point "
                   "obstacles of the label (default: points)")  # fmt: skip
    s.add_argument("--base-frame", default=None, metavar="FRAME",
                   help="the robot's base frame, related to the scan's frame through /tf and "
                   "/tf_static (default: the odometry's child_frame_id, else base_link)")  # fmt: skip
    s.add_argument("--depth-topic", default=None, metavar="T",
                   help="sensor_msgs/Image depth (16UC1 mm or 32FC1 m): holes filled, 22 x 40, "
                   "into the depth topic (default: none)")  # fmt: skip
    s.add_argument("--depth-mount-height", type=float, default=0.5, metavar="M",
                   help="the depth camera's height above the floor (default: 0.5 m)")  # fmt: skip
    s.add_argument("--depth-pitch", type=float, default=0.0, metavar="DEG",
                   help="the depth camera's downward tilt (default: 0 degrees)")  # fmt: skip
    s.add_argument("--odom-topic", default=None, help="nav_msgs/Odometry topic (default: by type)")
    s.add_argument("--pose-topic", default=None,
                   help="geometry_msgs/PoseStamped topic, used without odometry (default: by type)")  # fmt: skip
    s.add_argument("--assume-static", action="store_true",
                   help="without odometry or pose: the robot stood still at the world origin")  # fmt: skip
    s.add_argument(
        "--beams", type=int, default=360, help="beams of the dataset's scan layout (default: 360)"
    )
    s.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="resample the samples to HZ, each taking the scan nearest in time "
                   "(default: the native scan rate)")  # fmt: skip
    s.add_argument("--time", choices=("header", "record"), default="header",
                   help="sample time: header.stamp (default) or the bag's record time")  # fmt: skip
    s.add_argument("--shard-samples", type=int, default=None, metavar="N",
                   help="at most N samples per shard (default: one shard per bag)")  # fmt: skip
    s.add_argument("--dry-run", action="store_true",
                   help="print the topics found and what would be used, write nothing")  # fmt: skip
    s.add_argument("--quiet", action="store_true", help="print nothing on success")
    s.set_defaults(func=run_bag)


def run_bag(args) -> int:
    """Run ``vopdata collect bag`` with parsed arguments."""
    from vopdata.collectors.bag.convert import BagConfig, convert_bags

    cfg = BagConfig(
        paths=tuple(args.paths),
        out=args.out,
        scan_topic=args.scan_topic,
        odom_topic=args.odom_topic,
        pose_topic=args.pose_topic,
        assume_static=args.assume_static,
        beams=args.beams,
        time=args.time,
        shard_samples=args.shard_samples,
        dry_run=args.dry_run,
        rate=args.rate,
        cloud_topic=args.cloud_topic,
        imu_topic=args.imu_topic,
        slice_height=args.slice_height,
        cloud_range_min=args.cloud_range_min,
        cloud_range_max=args.cloud_range_max,
        tracks_topics=tuple(args.tracks_topic or ()),
        track_radius=args.track_radius,
        max_track_speed=args.max_track_speed,
        static_obstacles=args.static_obstacles,
        base_frame=args.base_frame,
        depth_topic=args.depth_topic,
        depth_mount_height=args.depth_mount_height,
        depth_pitch_deg=args.depth_pitch,
    )
    res = convert_bags(cfg)
    if cfg.dry_run:
        for line in res.report:
            print(line)
        return 0
    if not args.quiet:
        for src in res.bags:
            sc = src["scans"]
            dropped = ", ".join(f"{v} {k}" for k, v in sc["dropped"].items()) or "none dropped"
            tracks = f"; {_tracks_line(src['tracks'])}" if "tracks" in src else ""
            print(f"{src['path']}: {sc['used']}/{sc['messages']} scans used ({dropped}), "
                  f"{src['episodes']} episodes, {src['samples']} samples{tracks}")  # fmt: skip
        kept = f" ({res.resumed} bags kept from an earlier run)" if res.resumed else ""
        print(f"converted {res.out}: {len(res.written)} shards, {res.samples} samples in "
              f"{res.seconds:.2f} s{kept}")  # fmt: skip
    return 0


def _tracks_line(tr: dict) -> str:
    """The tracks part of a bag's conversion line: used / found, and why the rest was dropped."""

    def why(counts):
        return ", ".join(f"{v} {k}" for k, v in counts.items()) or "none dropped"

    return (f"{tr['tracks']}/{tr['tracks_found']} tracks used ({why(tr['tracks_dropped'])}), "
            f"{tr['observations_used']}/{tr['observations']} track observations used "
            f"({why(tr['observations_dropped'])})")  # fmt: skip
