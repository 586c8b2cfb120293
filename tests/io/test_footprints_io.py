"""The footprints topic (schema 1.2.0): round trip, cache, rosbags + mcap_ros2, `vopdata label`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic import polygon_batches as _polygon_batches
from synthetic import synthetic_batch

from vopdata import schema
from vopdata.errors import ShardError
from vopdata.io import ShardWriter, load_samples
from vopdata.labels import LabelConfig, safe_velocity_regions
from vopdata.labels.dataset import label_shard
from vopdata.records import ScanGeometry
from vopdata.schema import OBS_ID, OBS_KIND, OBS_SIZE_X, OBS_VX, OBS_VY, ObstacleKind

BEAMS = 16


def _write(path, batches):
    with ShardWriter(path, scenario="poly", geometry=ScanGeometry(beams=BEAMS)) as w:
        for b in batches:
            w.write_step(b)


def test_footprints_round_trip_through_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("VOPDATA_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "p.mcap"
    batches = _polygon_batches()
    _write(path, batches)
    for cache in (False, True, True):  # decode, build the cache, read it memory-mapped
        a = load_samples(path, history=2, cache=cache)
        assert a.footprints is not None and a.footprints.shape[2] == 5
        for b in batches:
            for e in b.env_ids:
                i = int(np.flatnonzero((a.env == e) & (a.time_ns == b.time_ns))[0])
                poly = b.obstacles[e, :, OBS_KIND] == ObstacleKind.POLYGON
                for row in np.flatnonzero(poly):  # the decoded row with the same id
                    m = np.flatnonzero(a.obstacles[i, :, OBS_ID] == b.obstacles[e, row, OBS_ID])[0]
                    np.testing.assert_array_equal(a.footprints[i, m], b.footprints[e, row])
                others = a.obstacles[i, :, OBS_KIND] != ObstacleKind.POLYGON
                assert np.isnan(a.footprints[i, others]).all()


def test_no_polygons_no_topic(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "plain.mcap"
    _write(path, [synthetic_batch(rng, t, 2, BEAMS, 3, 4) for t in range(3)])
    a = load_samples(path, history=1, cache=False)
    assert a.footprints is None
    from vopdata.io import open_raw

    assert not any(c.topic.endswith("/footprints") for c in open_raw(path).channels.values())


def test_footprints_read_back_by_rosbags_and_mcap_ros2(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    path = tmp_path / "p.mcap"
    batches = _polygon_batches()
    _write(path, batches)

    def expected(t, env):
        b = batches[t // 20_000_000]
        poly = np.flatnonzero(b.obstacles[env, :, OBS_KIND] == ObstacleKind.POLYGON)
        verts = [b.footprints[env, r][~np.isnan(b.footprints[env, r, :, 0])] for r in poly]
        return b.obstacles[env, poly, OBS_ID].astype(int).tolist(), verts

    seen = 0
    with AnyReader([path], default_typestore=schema.typestore()) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/footprints")]
        assert len(conns) == 3 and {c.msgtype for c in conns} == {schema.FOOTPRINTS}
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            ids, verts = expected(t, int(conn.topic.split("/")[1][4:]))
            assert msg.obstacle_id.tolist() == ids and msg.header.frame_id == "world"
            assert msg.vertex_count.tolist() == [len(v) for v in verts]
            flat = np.concatenate(verts) if verts else np.zeros((0, 2))
            np.testing.assert_array_equal(np.c_[msg.x, msg.y], flat)
            seen += 1
    assert seen == 18
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [f"/env_{e:04d}/footprints" for e in range(3)]
        got = [(m.log_time, list(d.obstacle_id), list(d.vertex_count), len(d.x))
               for _, _, m, d in reader.iter_decoded_messages(topics=topics)]  # fmt: skip
    assert len(got) == 18
    assert sorted({tuple(g[2]) for g in got}) == [(), (3,), (3, 5)]


def test_vopdata_label_labels_polygons_exactly(tmp_path):
    """`vopdata label`'s shard path against the array API on the same polygons."""
    path = tmp_path / "p.mcap"
    batches = _polygon_batches()
    _write(path, batches)
    cfg = LabelConfig(directions=72)
    assert label_shard(str(path), cfg).status == "labelled"
    a = load_samples(path, history=1, label_set=cfg.config_id, cache=False)
    got = a.labels[cfg.config_id]
    # The same scenes through safe_velocity_regions: circles, the wall, the polygons.
    ob = a.obstacles.astype(np.float64)
    kind = ob[..., OBS_KIND]
    circles = np.full(ob.shape[:2] + (5,), np.nan)  # x, y, radius, vx, vy
    is_c = kind == ObstacleKind.CIRCLE
    circles[is_c] = np.c_[ob[is_c][:, 2:4], 0.5 * ob[is_c][:, OBS_SIZE_X], ob[is_c][:, 7:9]]
    segments = np.full(ob.shape[:2] + (4,), np.nan)  # x0, y0, x1, y1
    is_s = kind == ObstacleKind.SEGMENT
    w = ob[is_s]
    c, s, h = np.cos(w[:, 4]), np.sin(w[:, 4]), 0.5 * w[:, OBS_SIZE_X]
    segments[is_s] = np.c_[w[:, 2] - c * h, w[:, 3] - s * h, w[:, 2] + c * h, w[:, 3] + s * h]
    poly = kind == ObstacleKind.POLYGON
    want = safe_velocity_regions(
        a.robot[:, :3].astype(np.float64), circles, None, segments, cfg,
        polygons=np.where(poly[..., None, None], a.footprints, np.nan),
        polygon_velocities=np.where(poly[..., None], ob[..., OBS_VX : OBS_VY + 1], 0.0),
    )  # fmt: skip
    np.testing.assert_array_equal(got, want)
    assert poly.any() and (got[..., 1] < cfg.v_max).mean() > 0.05


def test_a_polygon_row_without_footprint_is_one_line(tmp_path):
    path = tmp_path / "p.mcap"
    batches = _polygon_batches()
    broken = [dataclasses.replace(b, footprints=None) for b in batches]
    _write(path, broken)
    with pytest.raises(ShardError) as err:
        label_shard(str(path), LabelConfig(directions=36))
    msg = str(err.value)
    assert "\n" not in msg and "p.mcap: a stored obstacle row cannot be labelled" in msg
    assert "POLYGON (kind 3) row but no footprints" in msg


def test_footprint_of_an_unknown_obstacle_is_named(tmp_path):
    path = tmp_path / "p.mcap"
    batches = _polygon_batches()
    b = batches[2]
    obs = b.obstacles.copy()
    obs[2, 4, OBS_ID] = 77  # its footprint is written under 77, then the row changes kind
    bad = dataclasses.replace(b, obstacles=obs)
    _write(path, batches[:2] + [bad])
    from vopdata.io.reader import decode_shard

    decode_shard(path)  # ids are consistent: fine
    obs2 = obs.copy()
    obs2[2, 4, OBS_KIND] = ObstacleKind.CIRCLE
    fp = bad.footprints
    with ShardWriter(path, scenario="poly", geometry=ScanGeometry(beams=BEAMS)) as w:
        w.write_step(dataclasses.replace(bad, obstacles=obs, footprints=fp))
        # the obstacles of the next instant lose the polygon, its footprint stays
        w._write_footprints(bad.env_ids, bad.time_ns + 1, obs, fp)
        w.write_step(
            dataclasses.replace(bad, time_ns=bad.time_ns + 1, obstacles=obs2, footprints=None)
        )
    with pytest.raises(
        ShardError, match=r"p.mcap: footprint 1 of a vopdata_msgs/msg/FootprintArray"
    ):
        decode_shard(path)


def test_bytes_per_sample_of_the_footprint_topic(tmp_path):
    """The topic's cost is what its messages hold: header + 4 lengths + 8 bytes per polygon +
    8 bytes per vertex (documented in schema/README.md)."""
    from vopdata.io import open_raw

    path = tmp_path / "p.mcap"
    batches = _polygon_batches()
    _write(path, batches)
    raw = open_raw(path)
    cid = {c.topic: i for i, c in raw.channels.items()}
    sizes = {
        e: set(raw.length[raw.channel == cid[f"/env_{e:04d}/footprints"]].tolist())
        for e in range(3)
    }
    # env 0: no polygon; env 1: a triangle; env 2: a triangle and a pentagon.
    base = 4 + 8 + 4 + 6  # CDR header, stamp, frame_id length + "world\0"
    assert sizes[0] == {base + 2 + 16}  # pad to 4, four empty sequences
    assert sizes[1] == {base + 2 + 16 + 8 * 1 + 8 * 3}
    assert sizes[2] == {base + 2 + 16 + 8 * 2 + 8 * 8}
