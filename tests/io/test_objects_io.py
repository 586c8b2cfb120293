"""Object ids (schema 1.3.0): round trip, rosbags + mcap_ros2, 1.2.0 shards, validate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic import object_batches, polygon_batches

from vopdata import schema
from vopdata.errors import SchemaVersionError
from vopdata.io import ShardWriter, cdr, load_samples, open_raw
from vopdata.io import shard as shard_module
from vopdata.io.validate import validate_shard
from vopdata.labels import LabelConfig
from vopdata.labels.dataset import label_shard
from vopdata.records import ScanGeometry
from vopdata.schema import (
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_VX,
    OBS_X,
    ObstacleKind,
)

BEAMS = 16
OBSTACLE = "vopdata_msgs/msg/Obstacle"


def _write(path, batches, **kw):
    with ShardWriter(path, scenario="poly", geometry=ScanGeometry(beams=BEAMS), **kw) as w:
        for b in batches:
            w.write_step(b)


def _expected_objects(b, e):
    """id -> object id of env e's present rows, as written (NaN object: its own id)."""
    ob = b.obstacles[e]
    rows = np.flatnonzero(~np.isnan(ob[:, OBS_X]))
    obj = np.where(np.isnan(ob[rows, OBS_OBJECT]), ob[rows, OBS_ID], ob[rows, OBS_OBJECT])
    return dict(zip(ob[rows, OBS_ID].astype(int).tolist(), obj.astype(int).tolist(), strict=True))


def test_object_ids_round_trip_and_read_back_by_rosbags_and_mcap_ros2(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    path = tmp_path / "o.mcap"
    batches = object_batches(BEAMS)
    _write(path, batches)
    a = load_samples(path, history=1, cache=False)
    for i in range(len(a)):
        b = batches[int(a.time_ns[i]) // 20_000_000]
        got = a.obstacles[i]
        rows = np.flatnonzero(~np.isnan(got[:, OBS_X]))
        have = dict(zip(got[rows, OBS_ID].astype(int).tolist(),
                        got[rows, OBS_OBJECT].astype(int).tolist(), strict=True))  # fmt: skip
        assert have == _expected_objects(b, int(a.env[i]))
    assert (a.obstacles[a.env == 2][:, :, OBS_OBJECT] == 40).sum() == 2 * len(batches)

    def check(t, env, obstacles):
        got = {int(o.id): int(o.object_id) for o in obstacles}
        assert got == _expected_objects(batches[t // 20_000_000], env)

    seen = 0
    with AnyReader([path], default_typestore=schema.typestore()) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/obstacles")]
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            check(t, int(conn.topic.split("/")[1][4:]), msg.obstacles)
            seen += 1
    assert seen == 3 * len(batches)
    seen = 0
    with open(path, "rb") as f:
        for _, channel, message, msg in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages(topics=[c.topic for c in conns]):
            check(message.log_time, int(channel.topic.split("/")[1][4:]), msg.obstacles)
            seen += 1
    assert seen == 3 * len(batches)


def _write_as_1_2_0(path, batches, monkeypatch):
    """A shard exactly as vopdata 1.2.0 wrote it: Obstacle without object_id, in the bytes
    and in the embedded schema text, and schema_version 1.2.0."""
    real = schema.msg_text
    old = real(OBSTACLE).split("# The object this row")[0]
    assert "object_id" not in old

    def clear():
        schema.ros2msg_schema.cache_clear()
        cdr.layout_for_lengths.cache_clear()

    with monkeypatch.context() as mp:
        mp.setattr(schema, "msg_text", lambda t: old if t == OBSTACLE else real(t))
        mp.setattr(shard_module, "OBSTACLE_MSG_FIELDS",
                   {k: v for k, v in schema.OBSTACLE_MSG_FIELDS.items() if k != OBS_OBJECT})  # fmt: skip
        clear()
        try:
            _write(path, batches, extra_metadata={"schema_version": "1.2.0"})
        finally:
            clear()


def test_a_1_2_0_shard_reads_one_object_per_piece(tmp_path, monkeypatch):
    from rosbags.highlevel import AnyReader

    monkeypatch.setenv("VOPDATA_CACHE_DIR", str(tmp_path / "cache"))
    batches = object_batches(BEAMS)
    _write_as_1_2_0(tmp_path / "old.mcap", batches, monkeypatch)
    _write(tmp_path / "new.mcap", batches)
    assert open_raw(tmp_path / "old.mcap").metadata["vopdata"]["schema_version"] == "1.2.0"
    new = load_samples(tmp_path / "new.mcap", history=1, cache=False)
    for cache in (False, True, True):  # decoded, cached, read from the cache
        old = load_samples(tmp_path / "old.mcap", history=1, cache=cache)
        ob = np.asarray(old.obstacles)
        present = ~np.isnan(ob[..., OBS_X])
        # Every other column decodes as written; each row is its own object (mesh pieces too).
        cols = [c for c in range(schema.OBSTACLE_FIELDS) if c != OBS_OBJECT]
        np.testing.assert_array_equal(ob[..., cols], new.obstacles[..., cols])
        np.testing.assert_array_equal(ob[..., OBS_OBJECT][present], ob[..., OBS_ID][present])
        assert np.isnan(ob[..., OBS_OBJECT][~present]).all()
        assert (new.obstacles[..., OBS_OBJECT][present] != ob[..., OBS_ID][present]).any()
    # rosbags reads the old shard by its own embedded definition: no object_id there.
    with AnyReader([tmp_path / "old.mcap"]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/env_0002/obstacles")
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
        assert {40, 41} <= {int(o.id) for o in msg.obstacles}
        assert not hasattr(msg.obstacles[0], "object_id")
    assert validate_shard(tmp_path / "old.mcap") == []


def test_labelling_a_1_2_0_shard_keeps_its_layout(tmp_path, monkeypatch):
    """`vopdata label` copies an old shard's messages with their own schema text, so the
    labelled file still reads (by rosbags too) as the 1.2.0 shard it is."""
    from rosbags.highlevel import AnyReader

    path = tmp_path / "old.mcap"
    _write_as_1_2_0(path, object_batches(BEAMS), monkeypatch)
    before = load_samples(path, history=1, cache=False)
    label_shard(path, LabelConfig(directions=36))
    after = load_samples(path, history=1, cache=False)
    assert open_raw(path).metadata["vopdata"]["schema_version"] == "1.2.0"
    np.testing.assert_array_equal(after.obstacles, before.obstacles)
    assert after.labels
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/obstacles")]
        for conn, _, raw in reader.messages(connections=conns):
            assert not hasattr(reader.deserialize(raw, conn.msgtype).obstacles[0], "object_id")


def test_hindsight_on_a_1_2_0_shard_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    """Estimates are a 1.3.0 topic: beside an old shard's own message texts rosbags would
    misread them, so `vopdata label --hindsight` refuses the shard and leaves it as it was."""
    from vopdata.cli import main

    path = tmp_path / "old" / "shard-00000.mcap"
    path.parent.mkdir()
    _write_as_1_2_0(path, object_batches(BEAMS), monkeypatch)
    before = path.read_bytes()
    assert main(["label", str(path.parent), "--hindsight", "--directions", "36", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "schema 1.2.0 shard: hindsight estimates need schema 1.3.0" in err[0]
    assert "re-collect or re-convert it" in err[0] and "shard-00000.mcap" in err[0]
    assert path.read_bytes() == before


def test_a_newer_minor_whose_obstacle_grew_is_refused_in_one_line(tmp_path, monkeypatch):
    real = schema.msg_text
    grown = real(OBSTACLE) + "float32 height  # since 1.4.0\n"
    with monkeypatch.context() as mp:
        mp.setattr(schema, "msg_text", lambda t: grown if t == OBSTACLE else real(t))
        schema.ros2msg_schema.cache_clear()
        cdr.layout_for_lengths.cache_clear()
        try:
            _write(tmp_path / "n.mcap", object_batches(BEAMS)[:2],
                   extra_metadata={"schema_version": "1.4.0"})  # fmt: skip
        finally:
            schema.ros2msg_schema.cache_clear()
            cdr.layout_for_lengths.cache_clear()
    with pytest.raises(SchemaVersionError, match=r"n\.mcap: written with schema 1\.4\.0, whose "
                       r"vopdata_msgs/msg/ObstacleArray differs .*; upgrade vopdata"):  # fmt: skip
        load_samples(tmp_path / "n.mcap", cache=False)


def test_writer_stores_the_row_id_for_a_missing_object(tmp_path):
    batches = []
    for b in polygon_batches(beams=BEAMS):
        obs = b.obstacles.copy()
        obs[..., OBS_OBJECT] = np.nan  # a producer that names no objects
        batches.append(dataclasses.replace(b, obstacles=obs))
    _write(tmp_path / "p.mcap", batches)
    ob = load_samples(tmp_path / "p.mcap", history=1, cache=False).obstacles
    present = ~np.isnan(ob[..., OBS_X])
    np.testing.assert_array_equal(ob[..., OBS_OBJECT][present], ob[..., OBS_ID][present])
    assert (ob[..., OBS_KIND][present] == ObstacleKind.POLYGON).any()


def test_validate_checks_object_ids_through_the_cli(capsys, tmp_path):
    from vopdata.cli import main

    good = object_batches(BEAMS)
    _write(tmp_path / "good.mcap", good)
    assert main(["validate", str(tmp_path / "good.mcap")]) == 0
    capsys.readouterr()
    bad = []
    for b in good:
        obs = b.obstacles.copy()
        obs[0, 0, OBS_OBJECT] = 7  # env 0: a circle names an object no row of its message is
        obs[1, 0:2, OBS_OBJECT] = 0  # env 1: two circles share object 0: only POLYGONs may
        obs[2, 4, OBS_VX] += 1.0  # env 2: object 40's second piece moves apart from it
        bad.append(dataclasses.replace(b, obstacles=obs))
    _write(tmp_path / "bad.mcap", bad)
    assert main(["validate", str(tmp_path / "bad.mcap")]) == 1
    out = capsys.readouterr().out.strip().splitlines()[:-1]  # the last line counts them
    n = len(bad)
    fix = "re-collect this shard, or fix its producer (schema/README.md: Obstacle.object_id)"
    assert out == [
        f"bad.mcap: {n} obstacle rows name an object (object_id) that is not a row of their "
        f"message; {fix}",
        f"bad.mcap: {2 * n} rows of objects of several rows are not POLYGON (only a shape's "
        f"convex pieces share an object); {fix}",
        # env 2's moved piece, and env 1's second circle (random velocities) beside circle 0
        f"bad.mcap: {2 * n} pieces move unlike their object's first row (vx, vy, dynamic "
        f"differ); {fix}",
    ]


def test_object_rows_finds_each_rows_object_row():
    ob = np.full((2, 5, schema.OBSTACLE_FIELDS), np.nan)
    ob[:, :4, OBS_X] = 1.0
    ob[:, :4, OBS_ID] = [5, 7, 9, 100004]
    ob[0, :4, OBS_OBJECT] = [5, 5, 3, 100004]  # two pieces of 5; 9 names a missing object 3
    ob[1, :4, OBS_OBJECT] = [np.nan, 100004, 9, 100004]  # NaN: its own; 7 is a piece of 100004
    want = [[0, 0, -1, 3, -1], [0, 3, 2, 3, -1]]  # absent rows: -1
    assert schema.object_rows(ob).tolist() == want
    assert schema.object_rows(ob[1]).tolist() == want[1]  # one message, no leading axis
    assert schema.object_rows(ob[:, :0]).shape == (2, 0)
