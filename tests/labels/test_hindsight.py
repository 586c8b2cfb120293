"""Hindsight obstacles from scans and poses alone, against the scene that cast the scans.

A robot stands at the origin; one person walks past at constant velocity and a post stands
still. The scans are cast analytically (``collectors/bag/testing.py``'s caster), so the true
obstacle states and their exact labels are known.
"""

from __future__ import annotations

import numpy as np
import pytest

from vopdata.collectors.bag.testing import cast
from vopdata.errors import ConfigError
from vopdata.labels import LabelConfig, labels_from_records
from vopdata.labels.hindsight import HindsightConfig, hindsight_obstacles
from vopdata.labels.metrics import region_metrics
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_SIZE_X,
    OBS_SIZE_Y,
    OBS_VISIBLE,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBSTACLE_FIELDS,
    ROBOT_FIELDS,
    ObstacleKind,
    beam_angles,
)

FRAMES, DT = 150, 0.02  # 3 s at 50 Hz, the sim's rate
PERSON = (-1.5, 1.6, 1.0, -0.3, 0.3)  # x0, y0 (m), vx, vy (m/s), radius (m)
POST = (2.0, -1.0, 0.25)


def _scene():
    t = np.arange(FRAMES) * DT
    px = PERSON[0] + PERSON[2] * t
    py = PERSON[1] + PERSON[3] * t
    ang = beam_angles(360)
    scans = np.stack([cast(0.0, 0.0, 0.0, ang, posts=(POST, (px[f], py[f], PERSON[4])))
                      for f in range(FRAMES)])  # fmt: skip
    robot = np.zeros((FRAMES, ROBOT_FIELDS))
    truth = np.full((FRAMES, 2, OBSTACLE_FIELDS), np.nan)
    truth[:, :, [OBS_KIND, OBS_VISIBLE]] = (ObstacleKind.CIRCLE, 1.0)
    truth[:, :, OBS_ID] = truth[:, :, OBS_OBJECT] = (0, 1)  # each its own object
    truth[:, 0, [OBS_X, OBS_Y, OBS_VX, OBS_VY, OBS_DYNAMIC]] = np.stack(
        [px, py, np.full(FRAMES, PERSON[2]), np.full(FRAMES, PERSON[3]), np.ones(FRAMES)], 1
    )
    truth[:, 0, [OBS_SIZE_X, OBS_SIZE_Y]] = 2 * PERSON[4]
    truth[:, 1, [OBS_X, OBS_Y, OBS_VX, OBS_VY, OBS_DYNAMIC]] = (POST[0], POST[1], 0, 0, 0)
    truth[:, 1, [OBS_SIZE_X, OBS_SIZE_Y]] = 2 * POST[2]
    time_ns = 7 * 10**9 + np.arange(FRAMES, dtype=np.int64) * int(DT * 1e9)
    return time_ns, scans, robot, truth


def test_the_walking_person_is_tracked_and_the_post_is_static_points():
    time_ns, scans, robot, truth = _scene()
    rows, tracks = hindsight_obstacles(time_ns, scans, robot, range_max=10.0)
    assert len(tracks) == 1  # the post is tracked too, but is no moving obstacle
    (tr,) = tracks
    assert tr.frames[0] <= 2 and tr.frames[-1] >= FRAMES - 3  # seen from start to end
    inner = slice(10, len(tr.frames) - 10)
    f = tr.frames[inner]
    np.testing.assert_allclose(tr.v[inner], np.tile(PERSON[2:4], (len(f), 1)), atol=0.05)
    err = np.hypot(*(tr.xy[inner] - truth[f, 0][:, [OBS_X, OBS_Y]]).T)
    assert err.max() < 0.03 and abs(tr.radius - PERSON[4]) < 0.05
    assert rows.shape[0] == FRAMES and rows.shape[2] == OBSTACLE_FIELDS
    dyn = rows[:, :, OBS_DYNAMIC] == 1
    assert dyn.sum(axis=1).max() == 1
    static = (rows[:, :, OBS_DYNAMIC] == 0) & ~np.isnan(rows[:, :, OBS_X])
    sx, sy = rows[..., OBS_X][static], rows[..., OBS_Y][static]
    assert len(sx) > 10 * FRAMES and (rows[..., OBS_SIZE_X][static] == 0).all()
    np.testing.assert_allclose(np.hypot(sx - POST[0], sy - POST[1]), POST[2], atol=1e-6)


def test_hindsight_labels_are_close_to_the_exact_labels():
    time_ns, scans, robot, truth = _scene()
    rows, _ = hindsight_obstacles(time_ns, scans, robot, range_max=10.0)
    cfg = LabelConfig(directions=72)
    exact = labels_from_records(robot, truth, cfg)
    est = labels_from_records(robot, rows, cfg)
    still = truth.copy()
    still[:, 0, [OBS_VX, OBS_VY]] = 0.0  # the same scene read as standing still
    frozen = labels_from_records(robot, still, cfg)
    got, naive = region_metrics(est, exact), region_metrics(frozen, exact)
    assert got["iou"] > 0.99 and got["iou"] > naive["iou"] + 0.1  # measured: 0.999 and 0.834


def test_bad_parameters_are_named():
    with pytest.raises(ConfigError, match="HindsightConfig.gate_m must be >= 0, got -1"):
        HindsightConfig(gate_m=-1)
    with pytest.raises(ConfigError, match="gate_m \\+ gate_speed must be > 0"):
        HindsightConfig(gate_speed=0)
    with pytest.raises(ConfigError, match="min_frames must be >= 2"):
        HindsightConfig(min_frames=1)


def _write(folder, time_ns, scans, robot, obstacles):
    """One shard (one env, one episode) of the scene, with or without its obstacle states."""
    from vopdata.io import GeneratorInfo, ShardWriter, shard_name, write_manifest
    from vopdata.records import ScanGeometry, StepBatch
    from vopdata.schema import Termination

    folder.mkdir(parents=True)
    z = np.zeros(1, np.int64)
    gen = GeneratorInfo(collector="test", config={}, seed=None)
    with ShardWriter(folder / shard_name(0), scenario="hindsight-test", generator=gen,
                     geometry=ScanGeometry(beams=360, range_min=0.05, range_max=10.0)) as w:  # fmt: skip
        for f in range(FRAMES):
            last = Termination.TIMEOUT if f == FRAMES - 1 else Termination.NONE
            w.write_step(StepBatch(
                time_ns=int(time_ns[f]), env_ids=z, episode_ids=z, steps=np.array([f]),
                ranges=scans[f : f + 1].astype(np.float32), robot=robot[f : f + 1],
                command=np.full((1, 3), np.nan), goal=np.full((1, 2), np.nan),
                collision=np.zeros(1, bool), termination=np.array([last]), curriculum_level=z,
                obstacles=None if obstacles is None else obstacles[f : f + 1],
            ))  # fmt: skip
    write_manifest(folder, generator=gen)
    return folder


def test_label_hindsight_through_the_cli_with_and_without_obstacle_states(tmp_path, capsys):
    import json

    from vopdata.cli import main
    from vopdata.io import load_samples
    from vopdata.io.validate import validate

    time_ns, scans, robot, truth = _scene()
    bare = _write(tmp_path / "bare", time_ns, scans, robot, None)  # a scan-and-odometry bag
    sim = _write(tmp_path / "sim", time_ns, scans, robot, truth)  # with the truth logged
    assert main(["label", str(bare), "--directions", "72", "--quiet"]) == 0
    assert "1 unlabelled (no obstacle states)" in capsys.readouterr().out
    cid = LabelConfig(directions=72).config_id
    for d in (bare, sim):
        assert main(["label", str(d), "--directions", "72", "--hindsight", "--quiet"]) == 0
        assert capsys.readouterr().out.startswith(f"label set {cid}_hindsight: 1 shards labelled")
        assert validate(str(d)) == []
    assert main(["label", str(sim), "--directions", "72", "--quiet"]) == 0  # exact, beside it
    a, b = load_samples(bare, cache=False), load_samples(sim, cache=False)
    assert sorted(b.labels) == sorted([cid, f"{cid}_hindsight"])
    # The logged obstacles are never read: the same labels with and without them.
    np.testing.assert_array_equal(a.labels[f"{cid}_hindsight"], b.labels[f"{cid}_hindsight"])
    got = region_metrics(b.labels[f"{cid}_hindsight"], b.labels[cid])
    assert got["iou"] > 0.99
    sets = json.loads((sim / "manifest.json").read_text())["label_sets"]
    assert sets[f"{cid}_hindsight"]["source"] == "hindsight"
    assert sets[f"{cid}_hindsight"]["parameters"]["gate_speed"] == 5.0
    assert "source" not in sets[cid]


def test_the_compiled_smoother_equals_the_dense_reference():
    from vopdata.labels.hindsight import _smooth, _smooth_reference

    rng = np.random.default_rng(3)
    t_s = np.cumsum(rng.uniform(0.015, 0.03, 80))  # uneven frame times
    frames = np.sort(rng.choice(80, 50, replace=False))  # gaps: frames without a detection
    xy = np.stack([0.8 * t_s[frames], 2.0 - 0.5 * t_s[frames]], 1) + rng.normal(0, 0.03, (50, 2))
    obs = [(int(f), x, y, 0.3) for f, (x, y) in zip(frames, xy, strict=True)]
    fast, ref = _smooth(t_s, obs, HindsightConfig()), _smooth_reference(t_s, obs, HindsightConfig())
    np.testing.assert_array_equal(fast.frames, ref.frames)
    np.testing.assert_allclose(fast.xy, ref.xy, atol=1e-9)
    np.testing.assert_allclose(fast.v, ref.v, atol=1e-9)
    assert fast.radius == ref.radius == 0.3 and fast.detections == ref.detections == 50
    assert abs(np.median(fast.v[:, 0]) - 0.8) < 0.1  # and it is a velocity, not noise


def test_hindsight_estimates_are_written_apart_from_the_truth_and_read_back(tmp_path, capsys):
    """`vopdata label --hindsight` writes the tracks on /env_*/estimates/ID: our reader,
    rosbags and mcap_ros2 read them back; the logged truth stays as it was; validate checks."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    from vopdata import schema
    from vopdata.cli import main
    from vopdata.io import load_samples
    from vopdata.io.reader import read_estimates
    from vopdata.io.validate import validate
    from vopdata.labels.hindsight import estimated_rows, shard_obstacles

    time_ns, scans, robot, truth = _scene()
    sim = _write(tmp_path / "sim", time_ns, scans, robot, truth)
    shard = sim / "shard-00000.mcap"
    assert main(["label", str(sim), "--directions", "72", "--hindsight", "--quiet"]) == 0
    cid = f"{LabelConfig(directions=72).config_id}_hindsight"
    est = read_estimates(shard)
    assert est.label_set == cid and est.unmatched == 0
    assert est.provenance["source"] == "hindsight"
    assert est.provenance["parameters"]["gate_speed"] == 5.0
    a = load_samples(sim, cache=False)
    want = estimated_rows(shard_obstacles({"env": a.env, "episode": a.episode, "time_ns":
                                           a.time_ns, "scans": a.scans, "robot": a.robot}, 10.0))  # fmt: skip
    assert want.shape[1] == 1 and est.obstacles.shape == want.shape
    np.testing.assert_array_equal(est.obstacles, want.astype(np.float32))
    assert (est.obstacles[~np.isnan(est.obstacles[..., OBS_X]), OBS_DYNAMIC] == 1).all()
    np.testing.assert_array_equal(a.obstacles, truth.astype(np.float32))  # the truth untouched
    topic = f"/env_0000/estimates/{cid}"
    with AnyReader([shard], default_typestore=schema.typestore()) as reader:
        (conn,) = [c for c in reader.connections if c.topic == topic]
        assert conn.msgtype == schema.OBSTACLES
        msgs = [(t, reader.deserialize(raw, conn.msgtype))
                for _, t, raw in reader.messages(connections=[conn])]  # fmt: skip
    assert [t for t, _ in msgs] == time_ns.tolist()
    f = np.flatnonzero(~np.isnan(want[:, 0, OBS_X]))[FRAMES // 4]
    (o,) = msgs[f][1].obstacles
    assert o.dynamic and (o.x, o.vx) == tuple(want[f, 0, [OBS_X, OBS_VX]].astype(np.float32))
    with open(shard, "rb") as fh:
        got = [(m.log_time, len(d.obstacles)) for _, _, m, d in make_reader(
            fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic])]  # fmt: skip
    assert got == [(int(t), int(k)) for t, k in zip(time_ns, (~np.isnan(want[:, :, OBS_X])).sum(1),
                                                    strict=True)]  # fmt: skip
    # --replace with the exact labels drops the estimates with every other label set.
    assert main(["label", str(sim), "--directions", "72", "--replace", "--quiet"]) == 0
    capsys.readouterr()
    from vopdata.io import open_raw

    assert not any("estimates" in c.topic for c in open_raw(shard).channels.values())
    with pytest.raises(Exception, match="holds estimates of label sets \\[\\]"):
        read_estimates(shard)
    assert validate(str(sim)) == []


def test_validate_names_estimates_without_labels_and_bad_rows(tmp_path):
    from vopdata.io import GeneratorInfo, ShardWriter
    from vopdata.io.validate import validate_shard
    from vopdata.records import ScanGeometry, StepBatch

    time_ns, scans, robot, truth = _scene()
    path = tmp_path / "s.mcap"
    z, every = np.zeros(1, np.int64), np.zeros(FRAMES, np.int64)
    est = truth[:, :1].copy()
    est[5, 0, OBS_VX] = np.nan  # one row without a velocity

    def write(est_times, labels):
        path.unlink(missing_ok=True)
        with ShardWriter(path, scenario="t", generator=GeneratorInfo(collector="test"),
                         geometry=ScanGeometry(beams=360, range_max=10.0)) as w:  # fmt: skip
            for f in range(FRAMES):
                w.write_step(StepBatch(
                    time_ns=int(time_ns[f]), env_ids=z, episode_ids=z, steps=np.array([f]),
                    ranges=scans[f : f + 1].astype(np.float32), robot=robot[f : f + 1],
                    command=np.full((1, 3), np.nan), goal=np.full((1, 2), np.nan),
                    collision=np.zeros(1, bool), termination=np.zeros(1, np.int8),
                    curriculum_level=z, obstacles=None,
                ))  # fmt: skip
            w.write_estimates(every, est_times, "x_hindsight", est)
            if labels:
                meta = LabelConfig(directions=8).to_meta()
                w.write_labels(every, time_ns, meta, np.zeros((FRAMES, 8, 2)))
        return validate_shard(path)

    orphan = ("s.mcap: estimates/x_hindsight has no label set x_hindsight beside it (estimates "
              "go with the labels made from them); relabel with `vopdata label --hindsight "
              "--replace`")  # fmt: skip
    bad = ("s.mcap: estimates/x_hindsight: 1 rows are not moving circles with finite position, "
           "velocity and size > 0")  # fmt: skip
    assert write(time_ns + 1, False) == [
        orphan,
        f"s.mcap: estimates/x_hindsight: {FRAMES} messages match no sample's env and time",
    ]
    assert write(time_ns, True) == [orphan, bad]  # an exact set is not the estimates' set


def _random_detections(seed=5, frames=120):
    """Walkers crossing, appearing and vanishing, plus clutter: per-frame (k, 3) detections."""
    rng = np.random.default_rng(seed)
    t_s = np.cumsum(rng.uniform(0.015, 0.05, frames))
    p0, v = rng.uniform(-3, 3, (9, 2)), rng.uniform(-1.5, 1.5, (9, 2))
    life = np.sort(rng.integers(0, frames, (9, 2)), axis=1)
    dets = []
    for f in range(frames):
        on = (life[:, 0] <= f) & (f <= life[:, 1]) & (rng.random(9) > 0.15)  # missed at times
        xy = p0[on] + v[on] * t_s[f] + rng.normal(0, 0.03, (on.sum(), 2))
        clutter = rng.uniform(-4, 4, (rng.integers(0, 3), 2))
        z = np.r_[xy, clutter]
        dets.append(np.c_[z, rng.uniform(0.1, 0.4, len(z))][rng.permutation(len(z))])
    dets[7] = dets[7][:0]  # a frame without detections
    return t_s, dets


def test_the_compiled_association_equals_the_reference():
    from vopdata.labels.hindsight import _associate, _associate_reference

    for seed in (5, 6, 7):
        t_s, dets = _random_detections(seed)
        for cfg in (HindsightConfig(), HindsightConfig(gate_m=0.2, gate_speed=0, max_miss_s=0.1)):
            ref = _associate_reference(t_s, dets, cfg)
            fast = _associate(t_s, dets, cfg)
            assert len(fast) == len(ref) > 9
            for a, b in zip(fast, ref, strict=True):
                np.testing.assert_array_equal(a, np.asarray(b, np.float64))


def test_the_batch_smoother_and_the_compiled_rows_equal_their_references():
    from vopdata.labels.hindsight import (
        _associate,
        _rows,
        _rows_reference,
        _smooth_reference,
        track_detections,
    )

    cfg = HindsightConfig()
    t_s, dets = _random_detections(8)
    chains = [c for c in _associate(t_s, dets, cfg) if len(c) >= cfg.min_frames]
    tracks = track_detections(t_s, dets, cfg)
    assert len(tracks) == len(chains) > 5
    for tr, c in zip(tracks, chains, strict=True):
        ref = _smooth_reference(t_s, [(int(o[0]), *o[1:]) for o in c], cfg)
        np.testing.assert_array_equal(tr.frames, ref.frames)
        np.testing.assert_allclose(np.c_[tr.xy, tr.v], np.c_[ref.xy, ref.v], atol=1e-9)
        assert tr.radius == ref.radius and tr.detections == ref.detections
        assert abs(tr.speed - ref.speed) < 1e-9
    time_ns, scans, robot, _ = _scene()
    robot[:, 0:3] = (0.3, -0.2, 0.7)  # a turned, moved robot: the frame change is exercised
    _, tracks = hindsight_obstacles(time_ns, scans, robot, range_max=10.0)
    poses = robot[:, :3].astype(np.float64)
    for reach in (np.inf, 2.0):
        fast = _rows(poses, scans, 10.0, tracks, 0.1, reach)
        ref = _rows_reference(poses, scans, 10.0, tracks, 0.1, reach)
        assert fast.shape == ref.shape
        np.testing.assert_allclose(fast, ref, atol=1e-12, equal_nan=True)
    assert fast.shape[1] < _rows(poses, scans, 10.0, tracks, 0.1, np.inf).shape[1]


def test_still_points_beyond_the_label_s_reach_change_no_label():
    from vopdata.labels.hindsight import shard_obstacles

    time_ns, scans, robot, _ = _scene()
    arrays = {"env": np.zeros(FRAMES), "episode": np.zeros(FRAMES), "time_ns": time_ns,
              "scans": scans, "robot": robot}  # fmt: skip
    config = LabelConfig(directions=72, v_max=0.8, horizon=1.0)
    reach = config.v_max * config.horizon + config.robot_radius + 0.05  # as label_shard's
    near, every = shard_obstacles(arrays, 10.0, None, reach), shard_obstacles(arrays, 10.0)
    static = ~np.isnan(every[..., OBS_X]) & (every[..., OBS_DYNAMIC] == 0)
    assert static.sum() > 10 * FRAMES and near.shape[1] < every.shape[1]  # the post is left out
    np.testing.assert_array_equal(labels_from_records(robot, near, config),
                                  labels_from_records(robot, every, config))  # fmt: skip


def test_static_structure_is_cut_out_before_detection_when_asked():
    from vopdata.labels.hindsight import _static_returns

    time_ns, scans, robot, truth = _scene()
    t_s = (time_ns - time_ns[0]) * 1e-9
    poses = robot[:, :3].astype(np.float64)
    still = _static_returns(poses, scans.astype(np.float64), t_s, 10.0, 0.05, 1.0)
    a = beam_angles(360)[None, :]
    with np.errstate(invalid="ignore"):  # no return (+inf) along an axis
        px, py = scans * np.cos(a), scans * np.sin(a)
    on_post = np.isfinite(scans) & (np.hypot(px - POST[0], py - POST[1]) < POST[2] + 0.01)
    on_person = np.isfinite(scans) & ~on_post
    assert on_post.sum() > 10 * FRAMES and on_person.sum() > 10 * FRAMES
    assert still[on_post].all()  # seen for 3 s: structure
    assert still[on_person].mean() < 0.05  # walking past at 1 m/s: no cell holds it 1 s
    # The tracker on the cut scans finds the same person.
    rows, tracks = hindsight_obstacles(time_ns, scans, robot, 10.0, HindsightConfig(static_s=1.0))
    assert len(tracks) == 1 and abs(np.median(tracks[0].v[:, 0]) - PERSON[2]) < 0.05
