"""Shard round trips, interop with rosbags and mcap, damage, versions and the cache."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
from synthetic import synthetic_batch, write_synthetic

from vopdata import schema
from vopdata.errors import DamagedDataError, SchemaVersionError, ShardError
from vopdata.io import (
    GeneratorInfo,
    ShardWriter,
    load_samples,
    open_raw,
    shard_name,
    write_manifest,
)
from vopdata.io.reader import decode_shard, history_indices
from vopdata.records import DepthGeometry, ScanGeometry
from vopdata.schema import OBS_KIND, OBS_X


def _write(path, steps=6, envs=2, beams=16, m=3, seed=1, scenario="synthetic"):
    rng = np.random.default_rng(seed)
    batches = [synthetic_batch(rng, t, envs, beams, m, episode_len=4) for t in range(steps)]
    with ShardWriter(path, scenario=scenario, geometry=ScanGeometry(beams=beams)) as w:
        for b in batches:
            w.write_step(b)
    return batches


def test_write_then_read_round_trip(tmp_path):
    batches = _write(tmp_path / "a.mcap")
    a = load_samples(tmp_path / "a.mcap", history=3, cache=False)
    assert len(a) == 12
    for b in batches:
        for e in b.env_ids:
            i = np.flatnonzero((a.env == e) & (a.time_ns == b.time_ns))
            assert i.size == 1
            i = int(i[0])
            np.testing.assert_array_equal(a.scans[i], b.ranges[e])
            np.testing.assert_array_equal(a.robot[i], b.robot[e])
            np.testing.assert_array_equal(a.command[i], b.command[e])
            assert a.step[i] == b.steps[e] and a.episode[i] == b.episode_ids[e]
            assert bool(a.collision[i]) == bool(b.collision[e])
            np.testing.assert_array_equal(a.obstacles[i], b.obstacles[e])
    assert a.scenario_names == ("synthetic",)


def test_reads_back_field_for_field_with_rosbags(tmp_path):
    from rosbags.highlevel import AnyReader

    batches = _write(tmp_path / "a.mcap")
    with AnyReader([tmp_path / "a.mcap"], default_typestore=schema.typestore()) as reader:
        seen = 0
        for conn, t, rawdata in reader.messages():
            msg = reader.deserialize(rawdata, conn.msgtype)
            env = int(conn.topic.split("/")[1][4:])
            b = batches[t // 20_000_000]
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t
            if conn.topic.endswith("/scan"):
                np.testing.assert_array_equal(msg.ranges, b.ranges[env])
                assert msg.angle_min == pytest.approx(-np.pi)
            elif conn.topic.endswith("/obstacles"):
                xs = [o.x for o in msg.obstacles]
                np.testing.assert_array_equal(xs, b.obstacles[env, :, OBS_X])
                assert [o.kind for o in msg.obstacles] == b.obstacles[env, :, OBS_KIND].tolist()
            elif conn.topic.endswith("/info"):
                assert (msg.step, msg.episode_id) == (b.steps[env], b.episode_ids[env])
                assert msg.scenario == "synthetic"
            elif conn.topic.endswith("/robot"):
                assert msg.yaw == pytest.approx(b.robot[env, 2])
            seen += 1
    assert seen == 6 * 2 * 4


def test_reads_back_with_mcap_ros2_decoder(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    batches = _write(tmp_path / "a.mcap")
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        n = 0
        for _s, ch, message, decoded in reader.iter_decoded_messages(topics=["/env_0001/scan"]):
            np.testing.assert_array_equal(decoded.ranges, batches[n].ranges[1])
            assert message.log_time == batches[n].time_ns
            assert ch.message_encoding == "cdr"
            n += 1
        assert n == 6
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["vopdata"]["schema_version"] == str(schema.SCHEMA_VERSION)


def test_fast_decode_matches_per_message_decode(tmp_path):
    """The vectorised path against rosbags' plain per-message deserialiser."""
    write_synthetic(tmp_path / "ds", shards=1, envs=3, steps=9, beams=20, m=5)
    path = tmp_path / "ds" / shard_name(0)
    cols = decode_shard(path).arrays
    raw = open_raw(path)
    store = schema.typestore()
    for cid, ch in raw.channels.items():
        env = int(ch.topic.split("/")[1][4:])
        rows = np.flatnonzero(raw.channel == cid)
        sel = np.flatnonzero(cols["env"] == env)
        for k, r in enumerate(rows.tolist()):
            msg = store.deserialize_cdr(raw.payload(r), raw.schemas[ch.schema_id].name)
            i = sel[k]
            if ch.topic.endswith("scan"):
                np.testing.assert_array_equal(cols["scans"][i], msg.ranges)
            elif ch.topic.endswith("obstacles"):
                got = cols["obstacles"][i]
                np.testing.assert_array_equal(got[: len(msg.obstacles), 3],
                                              [o.y for o in msg.obstacles])  # fmt: skip
            elif ch.topic.endswith("info"):
                assert cols["step"][i] == msg.step


def test_varying_obstacle_counts_and_ragged_layouts(tmp_path):
    rng = np.random.default_rng(0)
    b = synthetic_batch(rng, 0, 3, 8, 4, 5)
    obs = b.obstacles.copy()
    obs[0, 1:] = np.nan  # env 0 sees one obstacle, env 2 none
    obs[2] = np.nan
    from dataclasses import replace

    with ShardWriter(tmp_path / "r.mcap", scenario="s", geometry=ScanGeometry(beams=8)) as w:
        w.write_step(replace(b, obstacles=obs))
    a = load_samples(tmp_path / "r.mcap", cache=False)
    np.testing.assert_array_equal(a.obstacles[0, 0], obs[0, 0])
    assert np.isnan(a.obstacles[0, 1:]).all() and np.isnan(a.obstacles[2]).all()
    np.testing.assert_array_equal(a.obstacles[1], obs[1])


def test_history_never_crosses_episode_start():
    env = np.array([0, 0, 0, 0, 0, 1, 1])
    ep = np.array([5, 5, 5, 6, 6, 7, 7])
    step = np.array([0, 1, 2, 0, 1, 0, 1])
    hist, padded = history_indices(env, ep, step, 3)
    np.testing.assert_array_equal(
        hist, [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4], [5, 5, 5], [5, 5, 6]]
    )
    np.testing.assert_array_equal(padded, [1, 1, 0, 1, 1, 1, 1])


def test_killed_writer_leaves_no_shard(tmp_path):
    path = tmp_path / "k.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with ShardWriter(path, scenario="s", geometry=ScanGeometry(beams=8)) as w:
            w.write_step(synthetic_batch(np.random.default_rng(0), 0, 2, 8, 2, 5))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_truncated_shard_salvages_complete_chunks(tmp_path, monkeypatch):
    import vopdata.io.shard as shard_mod

    monkeypatch.setattr(shard_mod, "CHUNK_SIZE", 2048)  # many small chunks
    _write(tmp_path / "t.mcap", steps=40, envs=2, beams=64)
    full = decode_shard(tmp_path / "t.mcap").arrays
    data = (tmp_path / "t.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    cols = decode_shard(cut)
    assert cols.damage is not None and "truncated" in cols.damage
    n = cols.arrays["scans"].shape[0]
    assert 0 < n < full["scans"].shape[0]
    # Every salvaged sample equals the original one.
    for i in range(n):
        j = np.flatnonzero((full["env"] == cols.arrays["env"][i])
                           & (full["time_ns"] == cols.arrays["time_ns"][i]))  # fmt: skip
        np.testing.assert_array_equal(full["scans"][j[0]], cols.arrays["scans"][i])
    from vopdata.io.validate import validate

    problems = validate(str(cut))
    assert any("cut.mcap: damaged (truncated" in p for p in problems)


def test_corrupt_chunk_is_named(tmp_path, monkeypatch):
    import vopdata.io.shard as shard_mod

    monkeypatch.setattr(shard_mod, "CHUNK_SIZE", 2048)
    _write(tmp_path / "c.mcap", steps=40, envs=2, beams=64)
    data = bytearray((tmp_path / "c.mcap").read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)
    (tmp_path / "c.mcap").write_bytes(bytes(data))
    cols = decode_shard(tmp_path / "c.mcap")
    assert cols.damage is not None and "chunk at byte" in cols.damage
    assert cols.arrays["scans"].shape[0] > 0


def test_wrong_kind_of_file(tmp_path):
    (tmp_path / "x.mcap").write_text("hello")
    with pytest.raises(ShardError, match=r"x.mcap: not an MCAP file"):
        open_raw(tmp_path / "x.mcap")
    from mcap.writer import Writer

    with open(tmp_path / "plain.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(ShardError, match="without vopdata metadata"):
        open_raw(tmp_path / "plain.mcap")


def _with_version(path, version: str):
    raw = open_raw(path)
    meta = dict(raw.metadata["vopdata"], schema_version=version)
    out = path.with_name(f"v{version}.mcap")
    with ShardWriter(out, scenario="s", geometry=ScanGeometry(beams=16),
                     extra_metadata=meta) as w:  # fmt: skip
        w.copy_raw(raw, lambda t: True)
    return out


def test_newer_major_version_refused_minor_accepted(tmp_path):
    _write(tmp_path / "a.mcap")
    newer = _with_version(tmp_path / "a.mcap", "2.0.0")
    ours = str(schema.SCHEMA_VERSION).replace(".", r"\.")
    with pytest.raises(SchemaVersionError, match=rf"schema 2\.0\.0, newer than .* schema {ours};"):
        load_samples(newer, cache=False)
    minor = _with_version(tmp_path / "a.mcap", "1.7.0")
    assert len(load_samples(minor, cache=False)) == 12


def test_migration_hook_on_fabricated_old_version(tmp_path, monkeypatch):
    _write(tmp_path / "a.mcap")
    old = _with_version(tmp_path / "a.mcap", "0.3.0")
    with pytest.raises(SchemaVersionError, match="no migration"):
        load_samples(old, cache=False)

    # Pretend schema 0 stored ranges in centimetres.
    def from_v0(cols):
        return dict(cols, scans=cols["scans"] / 100.0)

    monkeypatch.setitem(schema.MIGRATIONS, 0, from_v0)
    migrated = load_samples(old, cache=False)
    current = load_samples(tmp_path / "a.mcap", cache=False)
    np.testing.assert_allclose(migrated.scans, current.scans / 100.0)


def test_cache_is_used_and_rebuilt_on_change(tmp_path):
    write_synthetic(tmp_path / "ds", shards=1)
    path = tmp_path / "ds" / shard_name(0)
    first = load_samples(path)
    entries = list((tmp_path / "ds" / ".vopdata-cache").iterdir())
    assert len(entries) == 1
    again = load_samples(path)
    np.testing.assert_array_equal(first.scans, again.scans)
    assert isinstance(again.scans, np.ndarray)
    shutil.rmtree(tmp_path / "other", ignore_errors=True)
    write_synthetic(tmp_path / "other", shards=1, seed=5)
    shutil.copy(tmp_path / "other" / shard_name(0), path)
    # A shard replaced behind the manifest's back is refused as modified ...
    with pytest.raises(DamagedDataError, match="sha256 differs from manifest.json"):
        load_samples(path)
    write_manifest(tmp_path / "ds")  # ... until the manifest records the new file
    changed = load_samples(path)
    assert not np.array_equal(changed.scans, first.scans)
    assert len(list((tmp_path / "ds" / ".vopdata-cache").iterdir())) == 2


def test_manifest_records_generator_and_checksums(synthetic_dataset):
    from vopdata.io.dataset import sha256_file

    m = json.loads((synthetic_dataset / "manifest.json").read_text())
    assert m["schema_version"] == str(schema.SCHEMA_VERSION)
    assert m["generator"]["collector"] == "synthetic" and m["generator"]["seed"] == 0
    assert [s["samples"] for s in m["shards"]] == [36, 36]
    for s in m["shards"]:
        assert s["sha256"] == sha256_file(synthetic_dataset / s["path"])


def test_generator_info_is_in_each_shard(tmp_path):
    gen = GeneratorInfo(collector="sim", config={"a": 1}, seed=3)
    with ShardWriter(tmp_path / "g.mcap", scenario="s", geometry=ScanGeometry(beams=8),
                     generator=gen) as w:  # fmt: skip
        w.write_step(synthetic_batch(np.random.default_rng(0), 0, 1, 8, 1, 5))
    meta = open_raw(tmp_path / "g.mcap").metadata["vopdata"]
    assert json.loads(meta["generator"])["config"] == {"a": 1}


def test_batch_writer_output_passes_mcap_stream_and_seeking_readers(tmp_path, monkeypatch):
    """The batch writer's chunks, indexes and summary, checked by the mcap package itself."""
    from mcap.reader import NonSeekingReader, SeekingReader
    from mcap.records import Chunk, ChunkIndex, Message, MessageIndex, Statistics
    from mcap.stream_reader import StreamReader

    import vopdata.io.shard as shard_mod

    monkeypatch.setattr(shard_mod, "CHUNK_SIZE", 4096)
    _write(tmp_path / "b.mcap", steps=30, envs=3, beams=64)
    with open(tmp_path / "b.mcap", "rb") as f:
        kinds = [type(r) for r in StreamReader(f, emit_chunks=True).records]
    assert kinds.count(Chunk) > 3 and MessageIndex in kinds and ChunkIndex in kinds
    with open(tmp_path / "b.mcap", "rb") as f:  # decompresses every chunk, checking its CRC
        kinds = [type(r) for r in StreamReader(f, validate_crcs=True).records]
    assert kinds.count(Message) == 30 * 3 * 4
    with open(tmp_path / "b.mcap", "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        stats = summary.statistics
        assert isinstance(stats, Statistics) and stats.message_count == 30 * 3 * 4
        assert sum(stats.channel_message_counts.values()) == stats.message_count
        times = [m.log_time for _s, _c, m in reader.iter_messages(topics=["/env_0002/scan"])]
        assert times == [t * 20_000_000 for t in range(30)]
    with open(tmp_path / "b.mcap", "rb") as f:
        assert sum(1 for _ in NonSeekingReader(f).iter_messages()) == 30 * 3 * 4


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9])
def test_truncated_default_chunk_shard_is_one_line_error_or_salvage(tmp_path, keep):
    """With the default 4 MiB chunks a cut may leave no complete chunk: say so, no traceback."""
    _write(tmp_path / "big.mcap", steps=60, envs=16, beams=360, m=8)
    data = (tmp_path / "big.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep)])
    try:
        cols = decode_shard(cut)
    except ShardError as exc:
        assert "cut.mcap" in str(exc) and "\n" not in str(exc)
    else:
        assert cols.damage and 0 < cols.arrays["scans"].shape[0] < 60 * 16
    from vopdata.io.validate import validate

    problems = validate(str(cut))
    assert problems and all("cut.mcap" in p for p in problems)


def test_step_gap_starts_a_new_history():
    env = np.zeros(5, int)
    ep = np.zeros(5, int)
    step = np.array([0, 1, 2, 4, 5])  # step 3 was lost
    hist, padded = history_indices(env, ep, step, 3)
    np.testing.assert_array_equal(hist[3], [3, 3, 3])
    np.testing.assert_array_equal(hist[4], [3, 3, 4])
    assert padded[3] and padded[4] and not padded[2]


def test_summary_reader_matches_mcap_summary(tmp_path):
    from mcap.reader import make_reader

    from vopdata.io.mcapraw import read_summary

    _write(tmp_path / "s.mcap", steps=7, envs=5)
    topics, counts = read_summary(tmp_path / "s.mcap")
    with open(tmp_path / "s.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert topics == {cid: ch.topic for cid, ch in summary.channels.items()}
    assert counts == dict(summary.statistics.channel_message_counts)
    data = (tmp_path / "s.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:-100])
    assert read_summary(tmp_path / "cut.mcap") is None


def _write_depth(path, camera, steps=4, envs=3):
    """Synthetic steps with random depth images (a few pixels without a return)."""
    rng = np.random.default_rng(7)
    batches = []
    with ShardWriter(path, scenario="synthetic", geometry=ScanGeometry(beams=36),
                     depth_geometry=camera) as w:  # fmt: skip
        for t in range(steps):
            b = synthetic_batch(rng, t, envs, 36, 3, 5)
            img = rng.uniform(0.2, 9.0, (envs, camera.rows, camera.cols)).astype(np.float32)
            img[:, 0, :2] = np.inf  # no return
            b = dataclasses.replace(b, depth=img)
            batches.append(b)
            w.write_step(b)
    return batches


def test_depth_images_round_trip_through_cache_rosbags_and_mcap(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    cam = DepthGeometry(rows=5, cols=7, pitch_deg=10.0)
    path = tmp_path / "d.mcap"
    batches = _write_depth(path, cam)
    for cache in (False, True, True):  # decode, build the cache, read it back memory-mapped
        a = load_samples(path, history=2, cache=cache)
        assert a.depth_geometry == cam and a.depth.shape == (12, 5, 7)
        for b in batches:
            for e in b.env_ids:
                i = int(np.flatnonzero((a.env == e) & (a.time_ns == b.time_ns))[0])
                np.testing.assert_array_equal(a.depth[i], b.depth[e])
    with AnyReader([path], default_typestore=schema.typestore()) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/depth")]
        assert len(conns) == 3 and {c.msgtype for c in conns} == {schema.IMAGE}
        seen = 0
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            env = int(conn.topic.split("/")[1][4:])
            assert (msg.encoding, msg.height, msg.width, msg.step) == ("32FC1", 5, 7, 28)
            assert msg.header.frame_id == "depth_camera" and msg.is_bigendian == 0
            img = np.frombuffer(bytes(msg.data), "<f4").reshape(5, 7)
            np.testing.assert_array_equal(img, batches[t // 20_000_000].depth[env])
            seen += 1
    assert seen == 12
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [f"/env_{e:04d}/depth" for e in range(3)]
        widths = [d.width for *_, d in reader.iter_decoded_messages(topics=topics)]
    assert widths == [7] * 12


def test_depth_only_when_every_shard_has_the_same_camera(tmp_path):
    cam = DepthGeometry(rows=2, cols=3)
    path = tmp_path / "d.mcap"
    _write_depth(path, cam)
    cols = decode_shard(path)
    assert cols.depth_geometry == cam and not np.isnan(cols.arrays["depth"]).any()
    # A shard without a camera has no depth; mixing the two gives no depth at all.
    write_synthetic(tmp_path / "plain", shards=1, beams=36)
    both = load_samples([path, tmp_path / "plain"], cache=False)
    assert both.depth is None and both.depth_geometry is None


def test_writer_refuses_depth_without_geometry_and_the_reverse(tmp_path):
    rng = np.random.default_rng(0)
    b = synthetic_batch(rng, 0, 2, 36, 3, 5)
    with pytest.raises(ValueError, match="batch.depth: give depth images exactly when"):
        with ShardWriter(tmp_path / "a.mcap", scenario="s", geometry=ScanGeometry(beams=36),
                         depth_geometry=DepthGeometry()) as w:  # fmt: skip
            w.write_step(b)
    with pytest.raises(ValueError, match=r"batch.depth: expected shape \(2, 22, 40\)"):
        with ShardWriter(tmp_path / "b.mcap", scenario="s", geometry=ScanGeometry(beams=36),
                         depth_geometry=DepthGeometry()) as w:  # fmt: skip
            w.write_step(dataclasses.replace(b, depth=np.zeros((2, 4, 4), np.float32)))
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()


def test_depth_images_without_their_camera_are_a_one_line_error(tmp_path, capsys):
    from vopdata.cli import main

    path = tmp_path / "d.mcap"
    rng = np.random.default_rng(0)
    b = synthetic_batch(rng, 0, 2, 36, 3, 5)
    b = dataclasses.replace(b, depth=np.ones((2, 2, 3), np.float32))
    with ShardWriter(path, scenario="s", geometry=ScanGeometry(beams=36),
                     depth_geometry=DepthGeometry(rows=2, cols=3),
                     extra_metadata={"depth_geometry": ""}) as w:  # fmt: skip
        w.write_step(b)
    with pytest.raises(ShardError, match=r"d\.mcap: depth images without a depth_geometry"):
        decode_shard(path)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "re-collect this shard" in err


def test_a_shard_too_long_to_join_is_named():
    from pathlib import Path

    from vopdata.errors import ShardError
    from vopdata.io.reader import _join

    env, t = np.zeros(2, np.int64), np.array([0, 5 * 3600 * 10**9], np.int64)  # 5 hours apart
    with pytest.raises(ShardError, match=r"^long\.mcap: spans more than 4\.8 hours"):
        _join(Path("long.mcap"), env, t, env[:1], t[:1], np.zeros(1, np.int64))


def test_malformed_cdr_is_a_shard_error_of_the_one_hierarchy():
    from vopdata.errors import CdrError, VopdataError
    from vopdata.io import cdr

    # A LaserScan whose frame_id length runs past the end of the message.
    data = cdr.CDR_LE_HEADER + bytes(8) + (10_000).to_bytes(4, "little") + b"x"
    with pytest.raises(CdrError, match="runs past") as info:
        cdr.layout_of_message(schema.SCAN, data)
    assert isinstance(info.value, ShardError) and isinstance(info.value, VopdataError)
    assert isinstance(info.value, ValueError)  # what it was before it joined the hierarchy
    assert cdr.CdrError is CdrError
