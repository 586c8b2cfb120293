"""Obstacle tracks from bags -> real-world labels, and the end-to-end path through the CLI.

Bags built with rosbags' writers: a robot driving past posts while two people walk by, seen in
its 360-degree scan, their tracks as a PoseArray (world frame), a people_msgs/People message
registered from text (robot frame, with velocities) or one PoseStamped per person. Also the
sample-period warning of eval and viz, with the same small checkpoint.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.convert import BagConfig, convert_bags
from vopdata.collectors.bag.testing import PEOPLE, POSTS, people_at, write_synth_bag
from vopdata.io import load_samples
from vopdata.io.validate import validate
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_SIZE_X,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    unseen_directions,
)

T0 = 1_700_000_000_000_000_000


def _sources(out):
    return json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]


@pytest.mark.parametrize(
    "kind, frame, fmt",
    [("pose_array", "odom", "ros1"), ("people", "base_link", "mcap"),
     ("pose_stamped", "base_link", "sqlite3")],
)  # fmt: skip
def test_tracks_become_dynamic_circles(tmp_path, kind, frame, fmt):
    path = tmp_path / ("in.bag" if fmt == "ros1" else f"in_{fmt}")
    bag = write_synth_bag(path, fmt=fmt, seconds=3.0, tracks=kind, tracks_frame=frame)
    out = tmp_path / "ds"
    topics = ("/person_0/pose", "/person_1/pose") if kind == "pose_stamped" else ()
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out), tracks_topics=topics))
    a = load_samples(out, cache=False)
    assert a.obstacles is not None and len(a) == len(bag.scan_time_ns)
    truth = np.array(PEOPLE)
    for i, t in enumerate(a.time_ns):
        ob = a.obstacles[i]
        dyn = ob[ob[:, OBS_DYNAMIC] == 1]
        ids = dyn[:, OBS_ID].astype(int)
        if kind == "pose_array":  # anonymous detections: identities by association
            ids = np.array([np.argmin(np.hypot(*(np.array(people_at((t - T0) * 1e-9))[:, :2]
                                                - d[[OBS_X, OBS_Y]]).T)) for d in dyn])  # fmt: skip
        assert sorted(ids.tolist()) == [0, 1]
        want = np.array(people_at((t - T0) * 1e-9))[ids, :2]
        np.testing.assert_allclose(dyn[:, [OBS_X, OBS_Y]], want, atol=1e-3)
        np.testing.assert_allclose(dyn[:, [OBS_VX, OBS_VY]], truth[ids, 2:4], atol=1e-3)
        assert (dyn[:, OBS_SIZE_X] == np.float32(0.6)).all()  # 2 * --track-radius
    src = _sources(out)["tracks"]
    assert src["tracks"] == 2 and src["frame"].startswith("robot" if frame == "base_link" else "w")


def test_static_points_are_the_posts_not_the_people(tmp_path):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=3.0, tracks="pose_array")
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out)))
    a = load_samples(out, cache=False)
    posts = np.array(POSTS)
    n_static = 0
    for i, t in enumerate(a.time_ns):
        ob = a.obstacles[i]
        st = ob[(ob[:, OBS_DYNAMIC] == 0) & ~np.isnan(ob[:, OBS_X])]
        n_static += len(st)
        d = np.hypot(st[:, None, OBS_X] - posts[None, :, 0], st[:, None, OBS_Y] - posts[None, :, 1])
        assert (np.abs(d - posts[None, :, 2]).min(axis=1) < 0.01).all()  # on a post's surface
        assert (st[:, OBS_SIZE_X] == 0).all()
        people = np.array(people_at((t - T0) * 1e-9))
        dp = np.hypot(
            st[:, None, OBS_X] - people[None, :, 0], st[:, None, OBS_Y] - people[None, :, 1]
        )
        assert (dp > people[None, :, 2] + 0.02).all()
    assert n_static > 20 * len(a)
    none = tmp_path / "none"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(none), static_obstacles="none"))
    b = load_samples(none, cache=False)
    counts = (~np.isnan(b.obstacles[:, :, OBS_X])).sum(axis=1)
    assert (counts == 2).all()


def test_no_tracks_no_obstacles_and_bad_flag(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=1.0, tracks="pose_array")
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out), tracks_topics=()))
    assert load_samples(out, cache=False).obstacles is not None  # found by type
    plain = write_synth_bag(tmp_path / "plain.bag", seconds=1.0)
    convert_bags(BagConfig(paths=(str(plain.path),), out=str(tmp_path / "p")))
    assert load_samples(tmp_path / "p", cache=False).obstacles is None
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(tmp_path / "x"),
                         "--tracks-topic", "/scan"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"--tracks-topic /scan: in {bag.path} it is sensor_msgs/msg/LaserScan, "
                        "not one of geometry_msgs/msg/PoseArray, people_msgs/msg/People, "
                        "geometry_msgs/msg/PoseStamped")  # fmt: skip


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    """A 36-beam, 24-direction checkpoint trained 2 steps on 20 ms (50 Hz) data: (data, ckpt)."""
    import torch
    from train.vopsynth import TINY_MODEL, write_dataset

    from vopdata.train import TrainConfig, expand_paths, split_shards, train

    root = tmp_path_factory.mktemp("e2e")
    ds = write_dataset(root / "ds", shards=2, envs=2, steps=12, episode_len=6)
    torch.set_num_threads(1)
    cfg = TrainConfig(
        model=TINY_MODEL, batch_size=8, max_steps=2, warmup_steps=1, device="cpu", num_threads=1
    )
    train(cfg, split_shards(expand_paths([ds]), seed=0), root / "run", verbose=False)
    return ds, root / "run" / "best.pt"


def test_end_to_end_bag_label_eval_viz(tmp_path, tiny_ckpt, capsys):
    from vopdata.labels import LabelConfig, labels_from_records

    _, ckpt = tiny_ckpt
    bag = write_synth_bag(tmp_path / "in.bag", seconds=3.0, tracks="people",
                          tracks_frame="base_link")  # fmt: skip
    out = tmp_path / "ds"
    run = vopdata_main
    assert run(["collect", "bag", str(bag.path), "--out", str(out), "--beams", "36"]) == 0
    assert run(["label", str(out), "--directions", "24", "--quiet"]) == 0
    assert validate(str(out)) == []
    a = load_samples(out, cache=False)
    ((cid, lab),) = a.labels.items()
    ref = labels_from_records(a.robot.astype(np.float64), a.obstacles.astype(np.float64),
                              LabelConfig(directions=24))  # fmt: skip
    np.testing.assert_allclose(lab, ref, atol=1e-5)
    assert (lab[:, :, 1] < 4.5).any()  # the posts and people constrain the label
    capsys.readouterr()
    assert run(["eval", str(ckpt), str(out), "--json", "--baselines"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["label_set"] == cid and res["samples"] == len(a)
    assert set(res["baselines"]) == {"static", "cluster"} and 0 <= res["iou"] <= 1
    assert res["warnings"] and "DATA has 100.0 ms" in res["warnings"][0]
    rrd = tmp_path / "e2e.rrd"
    assert run(["viz", str(out), "--ckpt", str(ckpt), "--out", str(rrd)]) == 0
    printed = capsys.readouterr().out
    assert rrd.stat().st_size > 0 and "WARNING" in printed
    assert "no obstacle states" not in printed and "no labels" not in printed


# --- the period warning of eval and viz (the checkpoint above trained at 20 ms) ----------


def test_eval_warns_on_another_sample_period(tiny_ckpt, tmp_path, monkeypatch, capsys):
    import torch
    from train import vopsynth

    ds, ckpt = tiny_ckpt
    assert torch.load(ckpt, weights_only=False)["sample_period_ns"] == 20_000_000
    assert vopdata_main(["eval", str(ckpt), str(ds)]) == 0
    assert "WARNING" not in capsys.readouterr().out
    monkeypatch.setattr(vopsynth, "DT_NS", 100_000_000)  # the same scenes at 10 Hz
    slow = vopsynth.write_dataset(tmp_path / "slow", shards=1, envs=2, steps=12, episode_len=6)
    assert vopdata_main(["eval", str(ckpt), str(slow)]) == 0
    warn = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("WARNING")]
    assert warn == [
        f"WARNING: {ckpt}: trained on samples every 20.0 ms, DATA has 100.0 ms: its 5-frame "
        "history spans 500 ms instead of 100 ms; convert bags with `vopdata collect bag --rate "
        "50`, or train on data of this period"
    ]


def test_viz_warns_and_empties_unseen_predictions(tiny_ckpt, tmp_path, capsys):
    from vopdata.models.runtime import load_predictor
    from vopdata.viz.episode import load_episode, with_predictions

    _, ckpt = tiny_ckpt
    # 180 beams over -90 .. +90 degrees: the dataset's (36-beam) back half unseen.
    bag = write_synth_bag(tmp_path / "half.bag", seconds=2.0, beams=180, angle_min=-math.pi / 2,
                          fov=math.pi)  # fmt: skip
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out), beams=36))
    rrd = tmp_path / "bag.rrd"
    assert vopdata_main(["viz", str(out), "--ckpt", str(ckpt), "--out", str(rrd)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert rrd.is_file()
    assert any(
        ln.startswith(f"WARNING: {ckpt}: trained on samples every 20.0 ms, the data has 100.0 ms")
        for ln in lines
    ), lines
    pred = load_predictor(ckpt)
    ep = with_predictions(load_episode(out, history=pred.history), pred)
    unseen = unseen_directions(ep.scan_valid, pred.directions)  # (n, d)
    assert unseen[0].sum() == pred.directions // 2
    assert (ep.pred[unseen] == 0).all() and (ep.pred[~unseen][:, 1] > 0).any()


def test_eval_empties_unseen_directions_of_baselines(tmp_path):
    from vopdata.evaluate import evaluate
    from vopdata.evaluate.baselines import static_world_labels
    from vopdata.evaluate.core import evaluate_predictions
    from vopdata.schema import clear_unseen

    bag = write_synth_bag(tmp_path / "half.bag", seconds=2.0, beams=180, angle_min=-math.pi / 2,
                          fov=math.pi, tracks="pose_array")  # fmt: skip
    out = tmp_path / "ds"
    convert_bags(BagConfig(paths=(str(bag.path),), out=str(out), beams=36))
    assert vopdata_main(["label", str(out), "--directions", "24", "--quiet"]) == 0
    res = evaluate("baseline:static", [out])
    a = load_samples(out, history=5, cache=False)
    meta = a.label_meta[res["label_set"]]
    rows = np.arange(len(a))
    gt = a.labels[res["label_set"]]
    raw = static_world_labels(a, rows, meta)  # reads the NaN (unseen) beams as free
    cleared = clear_unseen(raw, a.scan_valid)
    assert (gt[:, unseen_directions(a.scan_valid[0], 24)] == 0).all()
    want = evaluate_predictions(cleared, gt, a, rows, meta.robot_radius)
    naive = evaluate_predictions(raw, gt, a, rows, meta.robot_radius)
    assert res["iou"] == pytest.approx(want["iou"]) and res["iou"] > naive["iou"]
