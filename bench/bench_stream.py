"""The streaming loader against the in-memory one: throughput, peak memory, workers, manifests.

Prints, on synthetic shards the bench writes itself (360 beams, d = 360, T = 5, batch 256;
``--envs`` x ``--steps`` samples per shard, every sample labelled, random ranges and labels
written through the real :class:`~vopdata.io.ShardWriter`):

* **throughput** in samples/s over 100 shards: the in-memory loader (``BatchPlan`` + ``TrainArrays.gather``
  after ``load_samples``) against one whole epoch of the stream (shuffle buffer 1024) in the training
  process (0 workers) and through 1 and 2 DataLoader worker processes, per worker; decoded-array cache off (every shard
  decoded from MCAP) and warm (decoded shards memory-mapped from the cache);
* **peak RSS** of a fresh process that streams one whole epoch of 10, 100 and 1,000 shards
  (0 workers, so the process is the loader), against one that loads them in memory, and the
  same for one shard of the paper's size (1,024 envs x 48 steps);
* **workers needed**: the default ``vopnet()`` train step measured on this CPU, scaled by
  ``--gpu-factor`` (a stated GPU/CPU speed ratio, so the result is an *estimate*), divided by
  the stream's per-worker rate;
* with ``--paper DIR`` (a folder of paper-size shards, 1,024 envs x 48 steps, collected with
  ``vopdata collect sim``): the **training-only decode** (:mod:`vopdata.io.trainread`, what a
  stream worker reads) against the full ``load_samples`` + ``make_train_arrays``, one core,
  decoded-array cache off, median of ``--repeats``, with a profile of its parts (sha256,
  zstd, the rest); **one epoch of the stream** through 1 and 2 DataLoader workers (shuffle
  buffer 8192, batch 1024, ego-motion on), each worker's CPU seconds, peak RSS (VmHWM) and
  private memory at the end; and the peak RSS of a fresh 0-worker process streaming one shard;
* **manifest**: the time to open a 10,000-shard dataset folder (glob, ``manifest.json``,
  chain groups, split, the stream's shard assignment), median of 5;
* with ``--s3``, **the S3 round trip** on moto's S3 server on 127.0.0.1: upload 100 shards,
  stream an epoch from ``s3://`` with an empty and a warm shard cache against the local
  epoch, and ``vopdata info`` of the URL.

    python bench/bench_stream.py --out /tmp/bench_stream [--gpu-factor 60] [--s3] [--paper DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BEAMS, DIRS, T, BATCH = 360, 360, 5, 256


def write_shards(folder: Path, n: int, envs: int, steps: int) -> list[Path]:
    """``n`` labelled shards of ``envs`` x ``steps`` random samples (episodes of 24 steps)."""
    from vopdata.io import GeneratorInfo, ShardWriter, shard_name, write_manifest
    from vopdata.records import LabelMeta, ScanGeometry, StepBatch

    folder.mkdir(parents=True, exist_ok=True)
    meta = LabelMeta("bench", DIRS, 4.5, 1.0, 0.35)
    gen = GeneratorInfo(collector="bench", config={"envs": envs, "steps": steps}, seed=0)
    rng = np.random.default_rng(0)
    paths = []
    for s in range(n):
        path = folder / shard_name(s)
        paths.append(path)
        if path.exists():
            continue
        with ShardWriter(path, scenario="bench", geometry=ScanGeometry(beams=BEAMS),
                         generator=gen) as w:  # fmt: skip
            for t in range(steps):
                ep, st = divmod(t, 24)
                w.write_step(StepBatch(
                    time_ns=(t + 1) * 20_000_000, env_ids=np.arange(envs),
                    episode_ids=np.arange(envs) * 1000 + ep, steps=np.full(envs, st),
                    ranges=rng.uniform(0.1, 10, (envs, BEAMS)).astype(np.float32),
                    robot=rng.normal(size=(envs, 6)).astype(np.float32),
                    command=np.zeros((envs, 3), np.float32), goal=np.zeros((envs, 2), np.float32),
                    obstacles=None, collision=np.zeros(envs, bool),
                    termination=np.zeros(envs, np.int8), curriculum_level=np.zeros(envs, np.int8),
                ))  # fmt: skip
                hi = rng.uniform(0, 4.5, (envs, DIRS)).astype(np.float32)
                lab = np.stack([hi * rng.uniform(0, 1, hi.shape).astype(np.float32), hi], -1)
                w.write_labels(np.arange(envs), np.full(envs, (t + 1) * 20_000_000), meta, lab)
    write_manifest(folder, generator=gen)
    return paths


def _stream(shards, workers: int, epochs=None, buffer: int = 8192, *, label_set: str = "bench",
            batch: int = BATCH, ego: bool = False):  # fmt: skip
    from vopdata.train.stream import ShardStream, StreamBatches, StreamConfig

    cfg = StreamConfig(shuffle_buffer=buffer, workers=workers)
    s = ShardStream([str(p) for p in shards], label_set=label_set, history=T, ego_motion=ego,
                    batch=batch, seed=0, config=cfg, epochs=epochs)  # fmt: skip
    return StreamBatches(s)


def _proc(pid: int) -> dict[str, float]:
    """Peak RSS (VmHWM), private memory now and CPU seconds of a live process."""
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    hwm = next(int(x.split()[1]) for x in status if x.startswith("VmHWM:")) * 1024
    roll = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
    private = sum(int(x.split()[1]) for x in roll if x.startswith("Private_")) * 1024
    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime
    return {"hwm": hwm, "private": private, "cpu": cpu}


def paper_stream(shards, workers: int, label_set: str) -> dict:
    """One epoch of the stream (buffer 8192, batch 1024, ego-motion) through ``workers``
    DataLoader workers: samples/s by wall clock, and each worker's :func:`_proc` at the end."""
    t = time.perf_counter()
    b = _stream(shards, workers, epochs=1, buffer=8192, label_set=label_set, batch=1024,
                ego=True)  # fmt: skip
    n = _epoch(b)
    wall = time.perf_counter() - t
    procs = [_proc(w.pid) for w in b._it._workers]  # persistent workers: still alive
    b.close()
    from vopdata.train.stream import worker_shards

    for slot, p in enumerate(procs):  # the samples of the shards this worker read
        mine = worker_shards(len(shards), seed=0, epoch=0, slot=slot, slots=workers)
        p["samples"] = sum(_samples(shards[i]) for i in mine)
    return {"samples": n, "rate": n / wall, "workers": procs}


def paper_decode(shards, label_set: str, repeats: int) -> dict[str, tuple[float, float]]:
    """Samples/s (CPU time, wall) of each way of reading the shards, medians of ``repeats``;
    and the parts of the training-only decode (sha256 of the file, zstd of its chunks)."""
    import hashlib

    from vopdata.io import load_samples
    from vopdata.models.inputs import make_train_arrays

    def full(p):
        return len(make_train_arrays(load_samples([p], history=T, label_set=label_set,
                                                  cache=False), label_set, ego_motion=True))  # fmt: skip

    def sha(p):
        hashlib.sha256(Path(p).read_bytes()).digest()
        return _samples(p)

    ways = {"full": full, "sha256 of the file": sha, "zstd of every chunk": _unzstd}
    try:
        import vopdata.io.trainread  # noqa: F401  (ImportError: the baseline tree)
        from vopdata.train.stream import read_shard

        def train(p):
            return len(read_shard(str(p), label_set=label_set, history=T, ego_motion=True)[0])

        ways = {"trainread": train, **ways}
        train(shards[0])  # the compiled loops load once
    except ImportError:  # the baseline tree, before trainread
        pass
    out = {}
    for name, fn in ways.items():
        cpu, wall = [], []
        for _ in range(repeats):
            for p in shards:
                c0, t0 = time.process_time(), time.perf_counter()
                n = fn(p)
                cpu.append(n / (time.process_time() - c0))
                wall.append(n / (time.perf_counter() - t0))
        out[name] = (statistics.median(cpu), statistics.median(wall))
    return out


def _samples(p) -> int:
    from vopdata.io.mcapraw import read_summary
    from vopdata.schema import parse_topic

    topics, counts = read_summary(Path(p))
    return sum(counts.get(c, 0) for c, t in topics.items() if (q := parse_topic(t)) and
               q.kind == "scan")  # fmt: skip


def _unzstd(p) -> int:
    """Decompress every chunk of a shard in 1 MiB windows (the floor of any decode)."""
    import zstandard
    from mcap.reader import make_reader

    with open(p, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
        window = memoryview(bytearray(1 << 20))
        for ci in chunks:
            f.seek(ci.chunk_start_offset + 9 + 8 * 3 + 4)
            (n,) = np.frombuffer(f.read(4), "<u4")
            f.seek(int(n), 1)
            (size,) = np.frombuffer(f.read(8), "<u8")
            reader = zstandard.ZstdDecompressor().stream_reader(f.read(int(size)))
            while reader.readinto(window):
                pass
    return _samples(p)


def stream_rate(shards, workers: int) -> float:
    """Samples/s of the stream over one whole epoch (buffer 1024), worker start-up included."""
    t = time.perf_counter()
    n = _epoch(_stream(shards, workers, epochs=1, buffer=1024))
    return n / (time.perf_counter() - t)


def _epoch(b) -> int:
    """Samples of one epoch of a StreamBatches ``b`` (read to its end)."""
    n = 0
    try:
        while True:
            n += len(b.next()[1])
    except StopIteration:
        return n


def memory_rate(shards, steps: int) -> tuple[float, float]:
    """(samples/s of the in-memory loader's batches, its load time in s)."""
    from vopdata.io import load_samples
    from vopdata.train.data import BatchPlan, make_train_arrays

    t = time.perf_counter()
    data = make_train_arrays(load_samples(shards, history=T), "bench", ego_motion=False)
    load_s = time.perf_counter() - t
    plan = BatchPlan(len(data), BATCH, seed=0)
    data.gather(plan.rows(0))
    t = time.perf_counter()
    for s in range(1, steps + 1):
        data.gather(plan.rows(s))
    return steps * BATCH / (time.perf_counter() - t), load_s


def child(mode: str, listing: Path) -> None:
    """One fresh process: stream an epoch or load in memory, then print its peak RSS."""
    shards = json.loads(listing.read_text())
    t = time.perf_counter()
    n = 0
    if mode == "imports":
        import torch  # noqa: F401

        from vopdata.train.stream import ShardStream  # noqa: F401
    elif mode == "stream":
        label = os.environ.get("BENCH_LABEL_SET", "bench")
        b = _stream(shards, 0, epochs=1, label_set=label, batch=int(os.environ.get("BENCH_BATCH",
                    BATCH)), ego=label != "bench")  # fmt: skip
        try:
            while True:
                n += len(b.next()[1])
        except StopIteration:
            pass
    else:
        from vopdata.io import load_samples
        from vopdata.train.data import make_train_arrays

        n = len(make_train_arrays(load_samples(shards, history=T), "bench", ego_motion=False))
    # VmHWM, not ru_maxrss: Linux carries the parent's high-water mark over fork + exec.
    status = Path("/proc/self/status").read_text().splitlines()
    rss = next(int(x.split()[1]) for x in status if x.startswith("VmHWM:")) * 1024  # kB
    print(json.dumps({"rss": rss, "samples": n, "s": time.perf_counter() - t}))


def peak_rss(mode: str, shards, out: Path, **extra: str) -> dict:
    listing = out / f"list-{mode}-{len(shards)}.json"
    listing.write_text(json.dumps([str(p) for p in shards]))
    env = {**os.environ, "VOPDATA_CACHE": "off", "OMP_NUM_THREADS": "1", **extra}
    proc = subprocess.run([sys.executable, __file__, "--child", mode, str(listing)], env=env,
                          capture_output=True, text=True, check=True)  # fmt: skip
    return json.loads(proc.stdout.strip().splitlines()[-1])


def model_rate(threads: int, steps: int = 12) -> float:
    """Samples/s of the default vopnet() train step (fwd + bwd + AdamW) on this CPU."""
    import torch

    from vopdata.models import vopnet
    from vopdata.train.loss import vop_loss

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = vopnet(beams=BEAMS, history=T, directions=DIRS).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = torch.rand(BATCH, T, BEAMS) * 10
    hi = torch.rand(BATCH, DIRS) * 4.5
    y = torch.stack([hi * torch.rand_like(hi), hi], -1)
    rates = []
    for i in range(steps + 1):
        t = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        vop_loss(model(x), y).backward()
        opt.step()
        if i:
            rates.append(BATCH / (time.perf_counter() - t))
    return statistics.median(rates)


def manifest_open(out: Path, n: int = 10_000) -> list[float]:
    """Seconds to open an ``n``-shard folder: glob, manifest, groups, split, assignment."""
    from vopdata.io.dataset import MANIFEST
    from vopdata.train.data import expand_paths, shard_groups, split_shards
    from vopdata.train.stream import worker_shards

    folder = out / f"manifest{n}"
    folder.mkdir(exist_ok=True)
    entry = {"samples": 96, "bytes": 500_000, "sha256": "0" * 64, "label_sets": ["bench"]}
    shards = [{**entry, "path": f"shard-{i:06d}.mcap"} for i in range(n)]
    from vopdata.io.mcapraw import MAGIC

    for s in shards:
        # Only the MCAP magic (expand_paths checks it): no shard is opened until it is read.
        (folder / s["path"]).write_bytes(MAGIC)
    manifest = {"format": "vopdata-dataset", "schema_version": "1.0", "samples": 96 * n,
                "generator": {"collector": "bench", "config": {"chain_shards": 4}, "seed": 0},
                "shards": shards, "label_sets": {}}  # fmt: skip
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        paths = expand_paths([folder])
        split = split_shards(paths, seed=0, groups=shard_groups(paths))
        for slot in range(16):
            worker_shards(len(split.train), seed=0, epoch=0, slot=slot, slots=16)
        times.append(time.perf_counter() - t)
    return times


def s3_round_trip(shards, out: Path) -> dict[str, float]:
    """Seconds to upload ``shards`` to moto's S3 server on 127.0.0.1, `vopdata info` them, and
    stream one epoch from ``s3://`` with an empty and then a warm shard cache, against local."""
    import logging

    import boto3
    from moto.server import ThreadedMotoServer

    from vopdata.io.info import dataset_info

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # no line per request
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    os.environ.update(AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench",
                      AWS_DEFAULT_REGION="us-east-1", AWS_ENDPOINT_URL_S3=endpoint,
                      VOPDATA_REMOTE_CACHE_DIR=str(out / "s3cache"), VOPDATA_CACHE="off")  # fmt: skip
    import shutil

    shutil.rmtree(out / "s3cache", ignore_errors=True)
    client = boto3.client("s3", endpoint_url=endpoint)
    client.create_bucket(Bucket="bench")
    times = {}
    t = time.perf_counter()
    for p in shards:
        client.upload_file(str(p), "bench", f"ds/{p.name}")
    times["upload"] = time.perf_counter() - t
    url = "s3://bench/ds"
    urls = [f"{url}/{p.name}" for p in shards]
    for name, src in (("local epoch", shards), ("s3 epoch, cold cache", urls),
                      ("s3 epoch, warm cache", urls)):  # fmt: skip
        t = time.perf_counter()
        b = _stream(src, 0, epochs=1, buffer=1024)
        try:
            while True:
                b.next()
        except StopIteration:
            pass
        times[name] = time.perf_counter() - t
    shutil.rmtree(out / "s3cache", ignore_errors=True)
    t = time.perf_counter()
    dataset_info(url)
    times["vopdata info s3://, cold cache"] = time.perf_counter() - t
    server.stop()
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", default="/tmp/bench_stream", help="scratch folder (default: %(default)s)"
    )
    ap.add_argument("--envs", type=int, default=2, help="envs per shard (default: %(default)s)")
    ap.add_argument("--steps", type=int, default=48, help="steps per shard (default: %(default)s)")
    ap.add_argument(
        "--sizes", default="10,100,1000", help="shard counts for RSS (default: %(default)s)"
    )
    ap.add_argument(
        "--repeats", type=int, default=3, help="repeats of each rate (default: %(default)s)"
    )
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads of the model step (default: %(default)s)",
    )
    ap.add_argument(
        "--gpu-factor",
        type=float,
        default=60.0,
        help="assumed GPU/CPU speed ratio of the model step (default: %(default)s)",
    )
    ap.add_argument(
        "--s3", action="store_true", help="also time the S3 round trip on moto's server"
    )
    ap.add_argument("--paper", help="a folder of paper-size shards collected with `vopdata "
                    "collect sim --envs 1024 --steps 48`: measure the decode and the stream on "
                    "them")  # fmt: skip
    ap.add_argument("--only-paper", action="store_true", help="measure only the --paper rows")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "LIST"), help=argparse.SUPPRESS)
    args = ap.parse_args()  # fmt: skip
    if args.child:
        child(args.child[0], Path(args.child[1]))
        return
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.paper:
        paper(args, out)
        if args.only_paper:
            return
    sizes = [int(s) for s in args.sizes.split(",")]
    os.environ["VOPDATA_CACHE_DIR"] = str(out / "cache")
    t = time.perf_counter()
    shards = write_shards(out / "ds", max(sizes), args.envs, args.steps)
    per = args.envs * args.steps
    size = sum(p.stat().st_size for p in shards)
    print(f"{len(shards)} shards x {per} samples ({size / len(shards) / 1e6:.2f} MB each) ready "
          f"in {time.perf_counter() - t:.0f} s; {BEAMS} beams, d={DIRS}, T={T}, batch {BATCH}; "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    med = statistics.median

    sub = shards[:100]
    os.environ["VOPDATA_CACHE"] = "on"
    memory_rate(sub, 1)  # fills the decoded-array cache for the warm rows
    raw: dict[str, list] = {"off": [], "warm": []}
    for _ in range(args.repeats):  # interleaved, so both rows see the same load
        for cache in ("off", "warm"):
            os.environ["VOPDATA_CACHE"] = "off" if cache == "off" else "on"
            raw[cache].append((memory_rate(sub, 100), {w: stream_rate(sub, w) for w in (0, 1, 2)}))
    rows = []
    for cache, runs in raw.items():
        mem = med(m[0] for m, _ in runs)
        load_s = med(m[1] for m, _ in runs)
        rows.append((cache, mem, load_s, {w: med(r[w] for _, r in runs) for w in (0, 1, 2)}))
    print(f"\nthroughput, {len(sub)} shards, samples/s (medians of {args.repeats})")
    print(
        "| cache | in-memory batches | in-memory load | stream, 0 workers | stream, 1 worker | stream, 2 workers (per worker) |"
    )
    print("|---|---|---|---|---|---|")
    for cache, mem, load_s, r in rows:
        print(f"| {cache} | {mem:,.0f} | {load_s:.1f} s ({len(sub) * per / load_s:,.0f}/s) | "
              f"{r[0]:,.0f} | {r[1]:,.0f} | {r[2]:,.0f} ({r[2] / 2:,.0f}) |")  # fmt: skip

    print("\npeak RSS of one process, one epoch (decoded-array cache off)")
    print("| shards | samples | stream (0 workers, buffer 8192) | in-memory |")
    print("|---|---|---|---|")
    base = peak_rss("imports", [], out)
    print(f"| 0 (imports only) | 0 | {base['rss'] / 1e6:,.0f} MB | {base['rss'] / 1e6:,.0f} MB |")
    for n in sizes:
        s = peak_rss("stream", shards[:n], out)
        m = peak_rss("memory", shards[:n], out)
        print(f"| {n:,} | {n * per:,} | {s['rss'] / 1e6:,.0f} MB ({s['samples']:,} streamed in "
              f"{s['s']:.1f} s) | {m['rss'] / 1e6:,.0f} MB |")  # fmt: skip

    # One shard of the paper's size: what a worker holds at once while it feeds that shard in.
    big = write_shards(out / "paper", 1, 1024, 48)
    s = peak_rss("stream", big, out)
    m = peak_rss("memory", big, out)
    print(f"| 1 paper-size shard (1,024 envs x 48 steps, {big[0].stat().st_size / 1e6:.0f} MB) | "
          f"{1024 * 48:,} | {s['rss'] / 1e6:,.0f} MB ({s['samples']:,} streamed in {s['s']:.1f} s) "
          f"| {m['rss'] / 1e6:,.0f} MB |")  # fmt: skip

    cpu = model_rate(args.threads)
    worker = rows[0][3][1]  # one worker process, cache off: the cold-read rate
    warm = rows[1][3][1]
    gpu = cpu * args.gpu_factor
    print(f"\nmodel step (default vopnet, batch {BATCH}, {args.threads} thread(s)): {cpu:,.0f} "
          f"samples/s on this CPU; x {args.gpu_factor:g} (assumed GPU/CPU factor) = {gpu:,.0f} "
          f"samples/s. ESTIMATE: {math.ceil(gpu / worker)} loader worker(s) keep it fed reading "
          f"cold shards ({worker:,.0f} samples/s each), {math.ceil(gpu / warm)} from the warm "
          f"cache ({warm:,.0f} each)")  # fmt: skip

    if args.s3:
        rt = s3_round_trip(shards[:100], out)
        print(f"\nS3 round trip, 100 shards ({sum(p.stat().st_size for p in shards[:100]) / 1e6:.0f} MB) "
              "against moto's S3 server on 127.0.0.1 (one run each, seconds):")  # fmt: skip
        for k, v in rt.items():
            print(f"  {k:<32} {v:6.2f} s")

    times = manifest_open(out)
    print(f"\nopening a 10,000-shard folder (glob + manifest.json + groups + split + "
          f"assignment): median {med(times) * 1e3:.0f} ms (min {min(times) * 1e3:.0f}, max "
          f"{max(times) * 1e3:.0f}) of {len(times)}")  # fmt: skip


def paper(args, out: Path) -> None:
    """The --paper rows (see the module docstring)."""
    from vopdata.io import list_shards, read_manifest

    os.environ["VOPDATA_CACHE"] = "off"
    shards = [str(p) for p in list_shards(args.paper)]
    label_set = sorted(read_manifest(args.paper)["label_sets"])[0]
    n = sum(_samples(p) for p in shards)
    print(f"paper-size shards: {len(shards)} x {n // len(shards):,} samples "
          f"({sum(Path(p).stat().st_size for p in shards) / len(shards) / 1e6:.0f} MB each), "
          f"label set {label_set}, T={T}; load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    dec = paper_decode(shards, label_set, args.repeats)
    print(f"\ndecode one shard, samples/s on one core (median of {args.repeats} x {len(shards)})")
    print("| way | CPU time | wall clock |")
    print("|---|---|---|")
    for name, (c, w) in dec.items():
        print(f"| {name} | {c:,.0f} | {w:,.0f} |")
    print("\none epoch of the stream over them (buffer 8192, batch 1024, ego-motion)")
    print("| workers | samples/s (wall) | per worker: CPU s, samples/CPU s, peak RSS, private "
          "at the end |")  # fmt: skip
    print("|---|---|---|")
    base = _proc(os.getpid())
    for w in (1, 2):
        r = paper_stream(shards, w, label_set)
        per = "; ".join(f"{p['cpu']:.1f} s, {p['samples'] / p['cpu']:,.0f}/s, "
                        f"{p['hwm'] / 1e6:,.0f} MB, {p['private'] / 1e6:,.0f} MB"
                        for p in r["workers"])  # fmt: skip
        print(f"| {w} | {r['rate']:,.0f} | {per} |")
    print(
        f"(the forking process: peak RSS {base['hwm'] / 1e6:,.0f} MB before the first "
        "stream; a worker's RSS counts the pages it shares with it)"
    )
    imports = peak_rss("imports", [], out)
    one = peak_rss("stream", shards[:1], out, BENCH_LABEL_SET=label_set, BENCH_BATCH="1024")
    print(f"\npeak RSS of a fresh process streaming one paper-size shard with 0 workers: "
          f"{one['rss'] / 1e6:,.0f} MB ({imports['rss'] / 1e6:,.0f} MB of it imports only; "
          f"{one['samples']:,} samples in {one['s']:.1f} s)\n")  # fmt: skip


if __name__ == "__main__":
    main()
