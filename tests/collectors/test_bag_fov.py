"""Schema 1.2.0 from the bag collector: narrow fields of view (``scan_fov``) and sample periods.

Converted bags with a narrow LiDAR, read back by our reader, ``mcap_ros2`` and ``rosbags``;
``vopdata validate`` on them and on fabricated 1.1-style shards; labels, eval and viz that do
not take unseen sectors for free space; ``--rate``; the period warning of eval and viz.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.convert import BagConfig, convert_bags, rate_grid, scan_sector
from vopdata.collectors.bag.testing import cast, trajectory, write_synth_bag
from vopdata.io import GeneratorInfo, ShardWriter, load_samples, shard_name, write_manifest
from vopdata.io.validate import validate
from vopdata.records import ScanGeometry, StepBatch
from vopdata.schema import (
    OBSTACLE_FIELDS,
    ROBOT_X,
    ROBOT_Y,
    ROBOT_YAW,
    SAMPLE_PERIOD_KEY,
    SCAN_FOV_KEY,
    beam_angles,
    clear_unseen,
    fov_beam_mask,
    unseen_directions,
)

BAGS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bags"
needs_shared = pytest.mark.skipif(not BAGS.is_dir(), reason="../shared/data/bags is absent")
T0 = 1_700_000_000_000_000_000


def _half_fov_bag(tmp_path, fmt="ros1", **kw):
    # 180 source beams from -pi/2 at 1 degree: exactly the dataset beams 90..269, so resampling
    # is a re-indexing and the analytic cast at the dataset's angles is exact.
    path = tmp_path / ("in.bag" if fmt == "ros1" else f"in_{fmt}")
    return write_synth_bag(path, fmt=fmt, beams=180, angle_min=-math.pi / 2, fov=math.pi, **kw)


# --- field of view ---------------------------------------------------------------------------


def test_fov_mask_rule():
    m = fov_beam_mask(-math.pi / 2 - 0.001, math.pi / 2 - 0.001, 360)  # beams at whole degrees
    assert m.sum() == 180 and m[90] and m[269] and not m[89] and not m[270]
    # A sector across the +-pi seam (the robot's back) wraps around.
    back = fov_beam_mask(math.pi - 0.3, math.pi + 0.3, 36)  # beams 10 degrees apart
    assert set(np.flatnonzero(back).tolist()) == {0, 1, 35}
    assert fov_beam_mask(-4.0, 4.0, 8).all()  # 2*pi or more: every beam
    # Directions take their nearest beam; unseen ones are emptied to (0, 0), seen ones kept.
    valid = np.zeros(36, bool)
    valid[9:27] = True  # beams at -90 .. +80 degrees
    unseen = unseen_directions(valid, 12)  # directions 30 degrees apart
    assert np.array_equal(np.flatnonzero(~unseen), [3, 4, 5, 6, 7, 8])
    regions = np.stack([np.full((2, 12), 0.5), np.full((2, 12), 2.0)], axis=-1)  # (2, 12, 2)
    out = clear_unseen(regions, valid)
    assert (out[:, unseen] == 0).all() and (out[:, ~unseen] == regions[:, ~unseen]).all()
    assert clear_unseen(regions, None) is regions


def test_narrow_scan_converts_with_unseen_beams_nan(tmp_path):
    bag = _half_fov_bag(tmp_path)
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    s = load_samples(out, cache=False)
    sector = scan_sector(-math.pi / 2, math.pi / 180, 180)
    seen = fov_beam_mask(*sector, 360)
    assert np.array_equal(np.flatnonzero(seen), np.arange(90, 270))
    assert s.scan_valid.shape == s.scans.shape and (s.scan_valid == seen).all()
    assert np.isnan(s.scans[:, ~seen]).all() and not np.isnan(s.scans[:, seen]).any()
    truth = np.stack(
        [cast(r[ROBOT_X], r[ROBOT_Y], r[ROBOT_YAW], beam_angles(360)[seen]) for r in s.robot]
    )  # (S, 180) at the interpolated (float32) pose
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans[:, seen]))
    fin = np.isfinite(truth)
    assert fin.sum() > 500 and np.abs(s.scans[:, seen][fin] - truth[fin]).max() < 0.01
    assert validate(str(out)) == []
    src = json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]
    assert src["scan_layout"]["fov_deg"] == pytest.approx(180.0)
    assert src["scan_fov"] == pytest.approx({"angle_min": sector[0], "angle_max": sector[1]})
    # The 360-degree bag of the same robot writes no scan_fov: all beams valid, None.
    full = write_synth_bag(tmp_path / "full.bag", beams=360, angle_min=0.0)
    convert_bags(BagConfig(paths=(str(full.path),), out=str(tmp_path / "full")))
    assert load_samples(tmp_path / "full", cache=False).scan_valid is None


def test_foreign_readers_see_nan_and_the_fov(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    from vopdata import schema

    bag = _half_fov_bag(tmp_path, fmt="mcap", seconds=1.0)
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    shard = out / shard_name(0)
    with open(shard, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["vopdata"]
        fov = json.loads(meta[SCAN_FOV_KEY])
        period = int(meta[SAMPLE_PERIOD_KEY])
        msgs = [m for _, ch, _, m in reader.iter_decoded_messages() if ch.topic.endswith("/scan")]
    seen = fov_beam_mask(fov["angle_min"], fov["angle_max"], 360)
    assert period == 100_000_000 and seen.sum() == 180
    r = np.asarray(msgs[0].ranges)
    assert np.isnan(r[~seen]).all() and not np.isnan(r[seen]).any()
    with AnyReader([shard], default_typestore=schema.typestore()) as rb:
        conn = next(c for c in rb.connections if c.topic.endswith("/scan"))
        _, _, data = next(rb.messages(connections=[conn]))
        r2 = np.asarray(rb.deserialize(data, conn.msgtype).ranges)
    assert np.array_equal(np.isnan(r2), ~seen)


def _fabricated(path, *, scans, version=None, fov=None, period=None, obstacles=None, dt=20e6):
    """A shard written by ShardWriter with chosen metadata (version, scan_fov, period)."""
    extra = {}
    if version:
        extra["schema_version"] = version
    if fov:
        extra[SCAN_FOV_KEY] = json.dumps({"angle_min": fov[0], "angle_max": fov[1]})
    if period:
        extra[SAMPLE_PERIOD_KEY] = str(period)
    n, b = scans.shape
    z = np.zeros(1, np.int64)
    with ShardWriter(path, scenario="fab", geometry=ScanGeometry(beams=b),
                     extra_metadata=extra) as w:  # fmt: skip
        for i in range(n):
            w.write_step(StepBatch(
                time_ns=int((i + 1) * dt), env_ids=z, episode_ids=z, steps=np.array([i]),
                ranges=scans[i : i + 1], robot=np.zeros((1, 6)), command=np.zeros((1, 3)),
                goal=np.zeros((1, 2)), obstacles=None if obstacles is None else obstacles[i : i + 1],
                collision=np.zeros(1, bool), termination=z, curriculum_level=z,
            ))  # fmt: skip
    return path


def test_validate_rule_and_1_1_shards(tmp_path):
    scans = np.full((6, 36), 3.0, np.float32)
    # A 1.1 shard: no scan_fov, no sample_period_ns. Every beam valid, the period measured.
    old = _fabricated(tmp_path / "old.mcap", scans=scans, version="1.1.0")
    assert validate(str(old)) == []
    a = load_samples(old, cache=False)
    assert a.scan_valid is None and a.sample_period_ns == 20_000_000
    # ... and a NaN in it is invalid, as in 1.1.
    bad = scans.copy()
    bad[2, 0] = np.nan
    old_nan = _fabricated(tmp_path / "old_nan.mcap", scans=bad, version="1.1.0")
    assert any("1 NaN scan ranges" in p for p in validate(str(old_nan)))
    # 1.2 with scan_fov: NaN outside is the rule, NaN inside and numbers outside are not.
    fov = (-math.pi / 2 - 0.01, math.pi / 2 - 0.01)
    seen = fov_beam_mask(*fov, 36)
    ok = np.where(seen, scans, np.nan).astype(np.float32)
    good = _fabricated(tmp_path / "new.mcap", scans=ok, fov=fov, period=100_000_000)
    assert validate(str(good)) == []
    a = load_samples(good, cache=False)
    assert (a.scan_valid == seen).all() and a.sample_period_ns == 100_000_000
    inside = ok.copy()
    inside[0, np.flatnonzero(seen)[0]] = np.nan
    outside = ok.copy()
    outside[1, 0] = 5.0
    p1 = validate(str(_fabricated(tmp_path / "in.mcap", scans=inside, fov=fov)))
    p2 = validate(str(_fabricated(tmp_path / "out.mcap", scans=outside, fov=fov)))
    assert p1 == ["in.mcap: 1 NaN scan ranges (policy: finite >= 0, or +inf for no return; NaN "
                  "only outside scan_fov)"]  # fmt: skip
    assert p2 == ["out.mcap: 1 scan ranges outside scan_fov are not NaN (policy: NaN marks an "
                  "unseen beam); re-collect this shard"]  # fmt: skip
    # A cached decode keeps both keys (the cache is keyed by CACHE_VERSION 3).
    load_samples(good)
    cached = load_samples(good)
    assert (cached.scan_valid == seen).all() and cached.sample_period_ns == 100_000_000


def test_labels_of_unseen_directions_are_empty(tmp_path):
    from vopdata.labels import LabelConfig, labels_from_records

    fov = (-math.pi / 2 - 0.01, math.pi / 2 - 0.01)
    seen = fov_beam_mask(*fov, 36)
    scans = np.where(seen, np.float32(3.0), np.float32(np.nan))[None].repeat(4, 0)
    obs = np.full((4, 1, OBSTACLE_FIELDS), 0.0, np.float32)
    obs[:, 0, 1] = 0  # CIRCLE
    obs[:, 0, 2:4] = (2.0, 0.0)  # ahead of the robot, in the seen half
    obs[:, 0, 5:7] = 0.6  # diameter
    data = tmp_path / "ds"
    _fabricated(data / shard_name(0), scans=scans, fov=fov, obstacles=obs)
    write_manifest(data, generator=GeneratorInfo(collector="fab"))
    assert vopdata_main(["label", str(data), "--directions", "24", "--quiet"]) == 0
    a = load_samples(data, cache=False)
    (lab,) = a.labels.values()
    cfg = LabelConfig(directions=24)
    full = labels_from_records(np.zeros((4, 6)), obs.astype(np.float64), cfg)
    unseen = unseen_directions(seen, 24)
    assert unseen.sum() == 12 and (full[:, unseen, 1] > 0).all()  # the sim truth says free
    assert (lab[:, unseen] == 0).all()  # ... but nobody looked there
    np.testing.assert_allclose(lab[:, ~unseen], full[:, ~unseen])
    assert validate(str(data)) == []


# --- real bag --------------------------------------------------------------------------------


@needs_shared
def test_people_bag_converts_and_validates(tmp_path, capsys):
    p = BAGS / "ros1" / "people_walking_scan.bag"
    out = tmp_path / "people"
    assert vopdata_main(["collect", "bag", str(p), "--out", str(out), "--assume-static"]) == 0
    assert "1265/1265 scans used (none dropped), 1 episodes" in capsys.readouterr().out
    assert vopdata_main(["validate", str(out)]) == 0
    a = load_samples(out, cache=False)
    # 512 beams over -pi/2 .. +pi/2 - inc: dataset beams -90 .. +89 degrees.
    assert len(a) == 1265 and np.array_equal(np.flatnonzero(a.scan_valid[0]), np.arange(90, 270))
    assert np.isnan(a.scans[:, :90]).all() and np.isfinite(a.scans[:, 90:270]).any()
    assert 99e6 < a.sample_period_ns < 101e6  # about 10 Hz
    capsys.readouterr()
    assert vopdata_main(["info", str(out)]) == 0
    info = capsys.readouterr().out
    assert "scan fov        -1.574 to 1.568 rad (beams outside are NaN: unseen)" in info
    assert "sample period   99.7 ms" in info
    assert f"source          {p} (2745748 bytes, sha256 " in info
    assert "scan /scan, state None; 1265/1265 scans used, dropped: none" in info


# --- rate ------------------------------------------------------------------------------------


def test_rate_grid_picks_nearest_scans():
    t = np.array([0, 100, 200, 300, 1000, 1100], np.int64) * 1_000_000
    ep = np.array([0, 0, 0, 0, 1, 1])
    pick, eps, info = rate_grid(t, ep, 5.0)  # every 200 ms from each episode's first scan
    assert pick.tolist() == [0, 2, 4] and eps.tolist() == [0, 0, 1]
    assert info["time_ns"].tolist() == [0, 200_000_000, 1_000_000_000]
    assert info["scans_not_picked"] == 3 and info["scans_repeated"] == 0
    pick, _, info = rate_grid(t[:2], ep[:2], 40.0)  # 25 ms: 0, 25, 50, 75, 100 ms
    assert pick.tolist() == [0, 0, 0, 1, 1] and info["scans_repeated"] == 3
    assert info["max_scan_offset_ns"] == 50_000_000


@pytest.mark.parametrize("rate", [5.0, 20.0])
def test_rate_resamples_and_records_the_period(tmp_path, rate):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=3.0, beams=360, angle_min=0.0)
    out = tmp_path / "ds"
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(out), "--rate", str(rate),
                         "--quiet"]) == 0  # fmt: skip
    a = load_samples(out, cache=False)
    period = int(1e9 / rate)
    assert a.sample_period_ns == period and np.all(np.diff(a.time_ns) == period)
    assert a.time_ns[0] == bag.scan_time_ns[0] and np.array_equal(a.step, np.arange(len(a)))
    x, y, _ = trajectory((a.time_ns - T0) * 1e-9)  # the state at the grid stamps
    np.testing.assert_allclose(a.robot[:, ROBOT_X], x, atol=1e-3)
    np.testing.assert_allclose(a.robot[:, ROBOT_Y], y, atol=1e-3)
    nearest = np.abs(bag.scan_time_ns[None, :] - a.time_ns[:, None]).argmin(axis=1)
    ref = load_samples(_native(tmp_path, bag), cache=False)
    np.testing.assert_array_equal(a.scans, ref.scans[nearest])
    src = json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]
    if rate < 10:
        assert src["scans"]["dropped"]["not picked by --rate"] == len(bag.scan_time_ns) - len(a)
    else:
        assert src["rate"]["scans_repeated"] == len(a) - len(bag.scan_time_ns)
    assert src["scans"]["used"] == len(np.unique(nearest)) and src["samples"] == len(a)
    assert validate(str(out)) == []


def _native(tmp_path, bag):
    out = tmp_path / "native"
    if not out.exists():
        convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    return out


def test_rate_out_of_range_is_one_line(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=1.0)
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(tmp_path / "x"),
                         "--rate", "0"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.endswith("--rate 0.0: must be above 0 and at most 1000 Hz") and "\n" not in err
