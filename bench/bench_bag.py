"""Speed of ``vopdata collect bag`` against real time, next to a plain read of the same bag.

Builds a synthetic bag in a temp dir, then times on one thread (median of repeats):

* ``read``: rosbags AnyReader, every message deserialized (the floor any converter pays);
* ``convert``: the whole conversion, shard and manifest written.

``--kind scan`` (default): 10 Hz 360-beam LaserScan and 100 Hz Odometry, 60 s; the target is
``convert`` >= 100x real time. ``--kind cloud``: a 10 Hz PointCloud2 of about 20,000 points
(Mid-360-sized: 1250 azimuths x 20 rings) and 100 Hz Odometry, 20 s; the target is >= 20x.
``--kind livox``: the same cloud as a Livox CustomMsg (the issue sets no target; rosbags
deserialises its points one object each, the converter views them in place).
``--kind tracks``: the scan bag with two tracked people (PoseArray), converted with and without
the static point obstacles; prints the shards' bytes per sample of each (no timing).

    taskset -c 0 python bench/bench_bag.py [--kind scan|cloud] [--seconds S] [--repeats 3]
        [--fmt ros1|sqlite3|mcap]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from vopdata.collectors.bag.convert import BagConfig, convert_bags  # noqa: E402
from vopdata.collectors.bag.testing import write_cloud_bag, write_synth_bag  # noqa: E402

# 16 rings below the horizon, which all meet the floor within 10 m, and 4 about the horizon,
# which meet the posts: about 20,000 points a cloud at 1250 azimuths.
CLOUD_RINGS = tuple(-30.0 + 1.75 * k for k in range(16)) + (-0.5, 0.0, 0.5, 1.0)
CLOUD_AZIMUTHS = 1250


def _read_all(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    from vopdata import schema

    n = 0
    with AnyReader([path], default_typestore=schema.typestore()) as reader:
        for conn, _, data in reader.messages():
            reader.deserialize(data, conn.msgtype)
            n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="scan", choices=("scan", "cloud", "livox", "tracks"))
    ap.add_argument("--seconds", type=float, default=None, help="default: 60 (scan), 20 (cloud)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fmt", default="ros1", choices=("ros1", "sqlite3", "mcap"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / ("in.bag" if args.fmt == "ros1" else "in")
        if args.seconds is None:
            args.seconds = 60.0 if args.kind == "scan" else 20.0
        if args.kind == "tracks":
            return _bytes_per_sample(bag, tmp, args)
        if args.kind == "scan":
            write_synth_bag(bag, fmt=args.fmt, seconds=args.seconds)
        else:
            write_cloud_bag(bag, fmt=args.fmt, seconds=args.seconds, azimuths=CLOUD_AZIMUTHS,
                            elevations_deg=CLOUD_RINGS, livox=args.kind == "livox")  # fmt: skip
        read_s, conv_s = [], []
        for k in range(args.repeats):
            t = time.perf_counter()
            n = _read_all(bag)
            read_s.append(time.perf_counter() - t)
            out = Path(tmp) / f"out{k}"
            t = time.perf_counter()
            res = convert_bags(BagConfig(paths=(str(bag),), out=str(out)))
            conv_s.append(time.perf_counter() - t)
            shutil.rmtree(out)
        r, c = statistics.median(read_s), statistics.median(conv_s)
        target = {"scan": ">= 100x", "cloud": ">= 20x", "livox": "none set; clouds: >= 20x"}
        extra = ""
        if args.kind in ("cloud", "livox"):
            pts = res.bags[0]["scan_layout"]["points"]
            extra = f", {pts} points in the first cloud"
        print(f"bag: {args.kind} {args.fmt}, {args.seconds:.0f} s, {n} messages, "
              f"{res.samples} samples{extra}")  # fmt: skip
        print(f"read     {r * 1e3:8.1f} ms  {args.seconds / r:7.0f}x real time (baseline)")
        print(f"convert  {c * 1e3:8.1f} ms  {args.seconds / c:7.0f}x real time "
              f"(target {target[args.kind]})")  # fmt: skip


def _bytes_per_sample(bag: Path, tmp: str, args) -> None:
    write_synth_bag(bag, fmt=args.fmt, seconds=args.seconds, tracks="pose_array")
    untracked = Path(tmp) / "untracked.bag"
    write_synth_bag(untracked, fmt=args.fmt, seconds=args.seconds)
    runs = (("no tracks (no ObstacleArray)", untracked, "points"),
            ("tracks only", bag, "none"), ("tracks + static points", bag, "points"))  # fmt: skip
    for name, src, static in runs:
        out = Path(tmp) / f"out-{static}-{src.stem}"
        res = convert_bags(BagConfig(paths=(str(src),), out=str(out), static_obstacles=static))
        size = sum(Path(w).stat().st_size for w in res.written)
        per = res.bags[0].get("tracks", {}).get("obstacles_per_sample", 0.0)
        print(f"{name:<30} {size / res.samples:8.0f} bytes/sample  "
              f"({per:.1f} obstacles/sample, {res.samples} samples)")  # fmt: skip


if __name__ == "__main__":
    main()
