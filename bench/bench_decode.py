"""Decode throughput of the training path against a plain per-message decode, same run.

Writes a labelled dataset of 360-beam samples (16 obstacles, a 360-direction label set), then
times, on one thread:

* ``per-message``: mcap's reader + the ROS 2 decoder factory, one message at a time, into numpy;
* ``columnar``: vopdata's vectorised MCAP -> numpy decode (no cache);
* ``cached``: the memory-mapped cache derived from the shards (what epochs after the first use).

Prints samples/s (median of repeats; by CPU time and by wall clock) and bytes per labelled
sample on disk.

    python bench/bench_decode.py [--shards 2] [--envs 64] [--steps 48] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from vopdata.io import GeneratorInfo, ShardWriter, list_shards, load_samples, shard_name  # noqa: E402
from vopdata.io.reader import decode_shard  # noqa: E402
from vopdata.records import ScanGeometry, StepBatch
from vopdata.schema import OBS_OBJECT, OBSTACLE_FIELDS


def make_dataset(folder: Path, shards: int, envs: int, steps: int) -> None:
    rng = np.random.default_rng(0)
    for s in range(shards):
        with ShardWriter(folder / shard_name(s), scenario="bench", geometry=ScanGeometry(360),
                         generator=GeneratorInfo("bench")) as w:  # fmt: skip
            for t in range(steps):
                obs = np.zeros((envs, 16, OBSTACLE_FIELDS), np.float32)
                obs[..., 0] = np.arange(16)
                obs[..., OBS_OBJECT] = np.nan  # each circle its own object (the writer's id)
                obs[..., 2:4] = rng.uniform(-5, 5, (envs, 16, 2))
                obs[..., 5:7] = 1.0
                obs[..., 7:9] = rng.uniform(-1.5, 1.5, (envs, 16, 2))
                w.write_step(StepBatch(
                    time_ns=t * 20_000_000, env_ids=np.arange(envs),
                    episode_ids=np.arange(envs), steps=np.full(envs, t),
                    ranges=rng.uniform(0.2, 10, (envs, 360)).astype(np.float32),
                    robot=rng.normal(size=(envs, 6)).astype(np.float32),
                    command=np.zeros((envs, 3), np.float32), goal=np.zeros((envs, 2), np.float32),
                    obstacles=obs, collision=np.zeros(envs, bool),
                    termination=np.zeros(envs, np.int8), curriculum_level=np.zeros(envs, np.int8),
                ))  # fmt: skip
    from vopdata.labels import LabelConfig
    from vopdata.labels.dataset import label_dataset

    label_dataset(folder, config=LabelConfig(), progress=False)


def per_message(files) -> int:
    """The obvious decode: every message through mcap + mcap_ros2, gathered into arrays."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    for f in files:
        scans, robots, labels, obstacles = [], [], [], []
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _s, ch, _m, msg in reader.iter_decoded_messages():
                kind = ch.topic.split("/", 2)[2]
                if kind == "scan":
                    scans.append(np.asarray(msg.ranges, np.float32))
                elif kind == "robot":
                    robots.append((msg.x, msg.y, msg.yaw, msg.vx, msg.vy, msg.wz))
                elif kind == "obstacles":
                    obstacles.append([(o.x, o.y, o.vx, o.vy) for o in msg.obstacles])
                elif kind.startswith("label/"):
                    labels.append(np.stack([msg.v_lo, msg.v_hi], axis=-1))
        n += len(np.stack(scans))
        np.stack(labels), np.asarray(robots), np.asarray(obstacles)
    return n


def columnar(files) -> int:
    return sum(decode_shard(f).arrays["scans"].shape[0] for f in files)


def cached(files) -> int:
    a = load_samples(files, history=5)
    a.scans[a.history[:1]]  # touch
    return len(a)


def timed(fn, files, repeats: int) -> tuple[float, float]:
    """Median samples/s over repeats, by CPU time of this process and by wall clock.

    CPU time barely moves when other jobs share the cores; wall clock is what a user waits.
    """
    cpu, wall = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        n = fn(files)
        cpu.append(n / (time.process_time() - c0))
        wall.append(n / (time.perf_counter() - t0))
    return statistics.median(cpu), statistics.median(wall)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shards", type=int, default=2)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        make_dataset(folder, args.shards, args.envs, args.steps)
        files = list_shards(folder)
        samples = args.shards * args.envs * args.steps
        size = sum(f.stat().st_size for f in files)
        columnar(files[:1])  # compile the numba walker once
        load_samples(files)  # fill the cache
        print(f"dataset: {samples} labelled 360-beam samples, {len(files)} shards, "
              f"{size / samples:.0f} bytes/sample on disk (zstd chunks)")  # fmt: skip
        base = timed(per_message, files, args.repeats)
        fast = timed(columnar, files, args.repeats)
        cache = timed(cached, files, args.repeats)
        print(f"samples/s on one thread, median of {args.repeats}:   CPU time | wall clock")
        for name, (c, w) in (("per-message decode (mcap + mcap_ros2)", base),
                             ("columnar decode (vopdata, no cache)", fast),
                             ("cached memmap load (vopdata)", cache)):  # fmt: skip
            print(f"  {name:38s} {c:11,.0f} | {w:11,.0f}   ({c / base[0]:.0f}x)")
        print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
