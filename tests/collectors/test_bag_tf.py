"""Scans whose frame is not the base: the mount from /tf_static (tf2_msgs) or /tf (legacy tf)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.convert import BagConfig, convert_bags
from vopdata.collectors.bag.testing import POSTS, cast, write_synth_bag
from vopdata.errors import DatasetError
from vopdata.io import load_samples
from vopdata.io.validate import validate
from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW, beam_angles, fov_beam_mask

BAGS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bags"


def _sources(out):
    return json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]


def test_turned_laser_from_tf_static_matches_the_base_cast(tmp_path):
    # A laser turned by +90 degrees on the base (ROS 2 mcap, tf2_msgs/TFMessage): beams align with
    # the dataset's grid, so the base-frame scan equals an analytic cast from the base.
    bag = write_synth_bag(tmp_path / "in", fmt="mcap", seconds=2.0, beams=360, angle_min=0.0,
                          mount=(0.0, 0.0, math.pi / 2))  # fmt: skip
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    s = load_samples(out, cache=False)
    truth = np.stack([cast(r[ROBOT_X], r[ROBOT_Y], r[ROBOT_YAW], beam_angles(360))
                      for r in s.robot])  # fmt: skip
    assert np.array_equal(np.isinf(truth), np.isinf(s.scans))
    fin = np.isfinite(truth)
    assert fin.sum() > 1000 and np.abs(s.scans[fin] - truth[fin]).max() < 0.01
    mount = _sources(out)["mount"]
    assert mount["base"] == "base_link" and mount["sensor"] == "laser"
    assert mount["yaw_rad"] == pytest.approx(math.pi / 2) and mount["moving_edges"] == []


def test_offset_laser_through_legacy_tf_chain(tmp_path):
    # ROS 1, /tf in the legacy tf/tfMessage type, base_link -> mast -> laser, 0.3 m ahead,
    # 0.1 m left, turned by -30 degrees, and a 180-degree field of view.
    mount = (0.3, 0.1, -math.pi / 6)
    bag = write_synth_bag(tmp_path / "in.bag", seconds=2.0, beams=180, angle_min=-math.pi / 2,
                          fov=math.pi, mount=mount, tf="tf_legacy")  # fmt: skip
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    s = load_samples(out, cache=False)
    src = _sources(out)
    assert src["mount"]["translation_m"][:2] == pytest.approx([0.3, 0.1])
    assert src["mount"]["yaw_rad"] == pytest.approx(-math.pi / 6)
    # The seen sector turned by the mount's yaw: -120 .. +60 degrees in the base frame.
    seen = fov_beam_mask(-math.pi / 2 - math.pi / 6 - 0.009, math.pi / 2 - math.pi / 6 - 0.009, 360)
    assert (s.scan_valid[0] == seen).all() and validate(str(out)) == []
    # Each return, put at its beam's angle from the base, lies on a post's surface within the
    # angular quantisation (half a degree) plus 1 cm.
    posts = np.array(POSTS)
    ang = beam_angles(360)
    n = 0
    for r, row in zip(s.scans, s.robot, strict=True):
        j = np.flatnonzero(np.isfinite(r))
        a = row[ROBOT_YAW] + ang[j]
        px, py = row[ROBOT_X] + r[j] * np.cos(a), row[ROBOT_Y] + r[j] * np.sin(a)
        d = np.hypot(px[:, None] - posts[:, 0], py[:, None] - posts[:, 1]) - posts[:, 2]
        assert (np.abs(d).min(axis=1) < r[j] * math.radians(0.5) + 0.01).all()
        n += len(j)
    assert n > 300


def test_missing_chain_and_base_frame_without_tf_are_one_line(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=1.0, mount=(0.1, 0.0, 0.0))
    with pytest.raises(DatasetError, match="no /tf or /tf_static chain from base frame chassis"):
        convert_bags(BagConfig(paths=(str(bag.path),), out=str(tmp_path / "x"),
                               base_frame="chassis"))  # fmt: skip
    plain = write_synth_bag(tmp_path / "plain.bag", seconds=1.0)
    assert vopdata_main(["collect", "bag", str(plain.path), "--out", str(tmp_path / "y"),
                         "--base-frame", "chassis"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.endswith(
        f"{plain.path}: the scan frame is base_link, not --base-frame chassis, and the bag has no "
        "/tf or /tf_static to relate them; record tf_static or drop --base-frame"
    )


@pytest.mark.skipif(not BAGS.is_dir(), reason="../shared/data/bags is absent")
def test_reads_the_shared_legacy_tf_bag():
    from rosbags.highlevel import AnyReader

    from vopdata.collectors.bag.tf import TF_TYPES, read_mount
    from vopdata.collectors.bag.tracks import bag_typestore

    p = BAGS / "ros1" / "turtlesim_tf_lz4.bag"
    with AnyReader([p], default_typestore=bag_typestore()) as reader:
        conns = [c for c in reader.connections if c.msgtype in TF_TYPES]
        assert {c.msgtype for c in conns} == set(TF_TYPES)  # legacy /tf and tf2 /tf_static
        mount, info = read_mount(reader, conns, "turtle1", "carrot")
    assert info["frames"] == ["carrot", "turtle1", "turtle2", "world"]
    assert mount.translation[0] == pytest.approx(1.0)  # tf_static: carrot 1 m ahead of turtle1
    assert "world->turtle1" in info["moving_edges"]  # the turtles move: /tf is no mount
