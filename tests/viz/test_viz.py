"""``vopdata viz``: recordings read back with rerun's own reader, stills, video, errors."""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import synthetic

from vopdata.cli import main
from vopdata.errors import CheckpointError, ConfigError, DatasetError
from vopdata.io import GeneratorInfo, ShardWriter, load_samples, shard_name, write_manifest
from vopdata.labels import LabelConfig
from vopdata.labels.dataset import label_dataset
from vopdata.labels.metrics import region_metrics
from vopdata.models.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from vopdata.models.runtime import load_predictor
from vopdata.records import ScanGeometry
from vopdata.viz import VizConfig, parse_steps, visualize
from vopdata.viz.episode import load_episode, with_predictions
from vopdata.viz.record import record_episode
from vopdata.viz.rerun_adapter import read_recording

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")


BEAMS, D, T = 36, 16, 3
EPISODE_LEN = 15


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """2 shards x 2 envs x 30 steps (episodes of 15), labelled with d=16."""
    folder = tmp_path_factory.mktemp("viz") / "ds"
    folder.mkdir()
    synthetic.write_synthetic(
        folder, shards=2, envs=2, steps=30, beams=BEAMS, m=5, episode_len=EPISODE_LEN
    )
    label_dataset(folder, config=LabelConfig(directions=D), progress=False)
    return folder


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """Like a converted real bag: wall-clock times, no obstacle states, no labels."""
    folder = tmp_path_factory.mktemp("bag") / "ds"
    folder.mkdir()
    rng = np.random.default_rng(5)
    gen = GeneratorInfo(collector="bag", config={}, seed=0)
    t0 = 1_700_000_000_000_000_000
    with ShardWriter(folder / shard_name(0), scenario="real", geometry=ScanGeometry(beams=BEAMS),
                     generator=gen) as w:  # fmt: skip
        for t in range(12):
            b = synthetic.synthetic_batch(rng, t, 1, BEAMS, 0, 100)
            w.write_step(replace(b, obstacles=None, time_ns=t0 + t * 100_000_000))
    write_manifest(folder, generator=gen)
    return folder


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    from vopdata.models import vopnet

    return vopnet(beams=BEAMS, history=T, directions=D, arch=((1, 8, 1, 2),), hidden=16).eval()


@pytest.fixture(scope="module")
def ckpt(model, tmp_path_factory) -> Path:
    """A real checkpoint in the trainer's layout."""
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    meta = LabelConfig(directions=D).to_meta()
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "model_config": model.config.to_dict(),
            "model_state": model.state_dict(),
            "train_config": {},
            "label_config": {k: getattr(meta, k) for k in meta.__dataclass_fields__},
            "schema_version": "1.0",
            "metrics": {},
            "step": 0,
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def export(model, ckpt, tmp_path_factory) -> Path:
    from vopdata.export import export_checkpoint

    return export_checkpoint(ckpt, tmp_path_factory.mktemp("export") / "tiny.ts")[0]


def _expected_predictions(
    model, folder: Path, env: int, episode: int
) -> tuple[np.ndarray, np.ndarray]:
    """The slow obvious path: load_samples with the model's T, scans[history], model(...)."""
    shard = sorted(folder.glob("*.mcap"))[0]
    arr = load_samples(shard, history=T)
    rows = np.flatnonzero((arr.env == env) & (arr.episode == episode))
    with torch.no_grad():
        pred = model(torch.from_numpy(np.asarray(arr.scans[arr.history[rows]]))).numpy()
    return rows, pred  # (n,), (n, d, 2)


WORLD = {"world/robot/body", "world/robot/heading", "world/robot/velocity", "world/goal",
         "world/lidar", "world/obstacles/circles", "world/obstacles/boxes",
         "world/obstacles/velocity", "world/walls"}  # fmt: skip
GT = {"velocity/gt", "velocity/gt/boundary"}
PRED = {"velocity/pred", "velocity/pred/boundary"}
METRICS = {"metrics/iou", "metrics/fs", "metrics/fu", "metrics/mse"}
STATE = {"state/speed", "state/nearest_obstacle"}
STATIC = {"world", "velocity", "world/robot/path", "velocity/v_max"}


def test_ground_truth_recording_reads_back(data, tmp_path):
    ep = load_episode(data, env=1, episode=1001)
    assert len(ep) == EPISODE_LEN and ep.labels is not None and ep.pred is None
    out = tmp_path / "gt.rrd"
    res = record_episode(ep, out, vo=True)
    assert res.bytes == out.stat().st_size > 0
    rec = read_recording(out)
    assert rec.application_id == "vopdata_viz"
    assert set(rec.temporal) == WORLD | GT | STATE | {"velocity/robot", "velocity/vo"}
    assert STATIC <= set(rec.static)
    assert rec.timelines() == {"step", "time"}
    n = len(ep)
    for name, ent in rec.temporal.items():  # counts per timeline
        assert len(ent.times["step"]) == len(ent.times["time"]) == ent.rows == n, name
        np.testing.assert_array_equal(ent.times["step"], ep.step)
        np.testing.assert_array_equal(ent.times["time"], ep.time_ns)

    # A few values against the dataset itself (not against the viz code's own arrays).
    arr = load_samples(sorted(data.glob("*.mcap"))[0], history=1)
    rows = np.flatnonzero((arr.env == 1) & (arr.episode == 1001))
    body = rec.temporal["world/robot/body"].components
    centers = np.concatenate(body["Ellipses2D:centers"])
    np.testing.assert_allclose(centers, arr.robot[rows, :2], atol=1e-6)
    lidar = rec.temporal["world/lidar"].components["Points2D:positions"]
    i = 4
    r, pose = arr.scans[rows[i]], arr.robot[rows[i]]
    ok = np.isfinite(r) & (r < arr.geometry.range_max) & (r >= arr.geometry.range_min)
    ang = pose[2] - np.pi + np.arange(BEAMS) * 2 * np.pi / BEAMS
    expect = np.stack([pose[0] + r * np.cos(ang), pose[1] + r * np.sin(ang)], axis=-1)[ok]
    np.testing.assert_allclose(lidar[i], expect, atol=1e-4)
    # Ground truth: one v_lo..v_hi spoke per non-empty direction, lengths matching the label.
    label = arr.labels[LabelConfig(directions=D).config_id][rows]  # (n, d, 2)
    spokes = rec.temporal["velocity/gt"].components["LineStrips2D:strips"]
    for k in (0, 7, n - 1):
        nonempty = label[k, :, 1] > label[k, :, 0]
        got = (
            np.asarray(spokes[k]).reshape(-1, 2, 2)
            if spokes[k] is not None
            else np.zeros((0, 2, 2))
        )
        assert len(got) == nonempty.sum()
        np.testing.assert_allclose(
            np.linalg.norm(got[:, 1], axis=1), label[k, nonempty, 1], atol=1e-5
        )
    walls = rec.temporal["world/walls"].components["LineStrips2D:strips"][0].reshape(-1, 2, 2)
    np.testing.assert_allclose(walls[0], [[-5.0, 2.5], [5.0, 2.5]], atol=1e-5)
    speed = np.concatenate(rec.temporal["state/speed"].components["Scalars:scalars"])
    np.testing.assert_allclose(speed, np.hypot(arr.robot[rows, 3], arr.robot[rows, 4]), rtol=1e-6)

    names = {v["name"] for v in rec.views}
    assert "World" in names and any(n.startswith("Velocity space: ground truth") for n in names)
    world = next(v for v in rec.views if v["name"] == "World")
    assert world["class"] == "2D" and world["contents"] == ["+ /world/**"]


def test_checkpoint_recording_has_predictions_and_metrics(data, ckpt, model, tmp_path):
    out = tmp_path / "pred.rrd"
    assert main(["viz", str(data), "--ckpt", str(ckpt), "--env", "1", "--episode", "1001",
                 "--steps", "3:12", "--out", str(out)]) == 0  # fmt: skip
    rec = read_recording(out)
    assert set(rec.temporal) == WORLD | GT | PRED | METRICS | STATE | {"velocity/robot"}
    for ent in rec.temporal.values():
        np.testing.assert_array_equal(ent.times["step"], np.arange(3, 12))
    # Predictions come from the history the model sees: recompute them the slow way.
    rows, pred = _expected_predictions(model, data, 1, 1001)
    arr = load_samples(sorted(data.glob("*.mcap"))[0], history=1)
    gt = arr.labels[LabelConfig(directions=D).config_id][rows]
    keep = slice(3, 12)  # steps 3..11 of a 15-step episode that starts at step 0
    want = np.array(
        [region_metrics(p, g)["iou"] for p, g in zip(pred[keep], gt[keep], strict=True)]
    )
    got = np.concatenate(rec.temporal["metrics/iou"].components["Scalars:scalars"])
    np.testing.assert_allclose(got, want, atol=1e-5)
    mse = np.concatenate(rec.temporal["metrics/mse"].components["Scalars:scalars"])
    want_mse = [region_metrics(p, g)["mse"] for p, g in zip(pred[keep], gt[keep], strict=True)]
    np.testing.assert_allclose(mse, want_mse, rtol=1e-5)
    edges = rec.temporal["velocity/pred/boundary"].components["LineStrips2D:strips"][0]
    outer = np.asarray(edges).reshape(2, D + 1, 2)[0, :D]  # v_hi boundary of step 3
    v_hi = np.where(pred[3, :, 1] > pred[3, :, 0], pred[3, :, 1], 0.0)
    np.testing.assert_allclose(np.linalg.norm(outer, axis=1), v_hi, atol=1e-5)
    views = {v["name"] for v in rec.views}
    assert {"Ground truth", "Prediction", "IoU / FS / FU", "MSE (m/s)^2"} <= views


def test_torchscript_export_predicts_like_its_checkpoint(data, ckpt, export):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        ts = load_predictor(export)
    pt = load_predictor(ckpt)
    assert (ts.source, pt.source) == ("export", "checkpoint")
    assert (
        (ts.history, ts.beams, ts.directions)
        == (pt.history, pt.beams, pt.directions)
        == (T, BEAMS, D)
    )
    assert ts.label_set == pt.label_set == LabelConfig(directions=D).config_id
    ep = load_episode(data, env=0, history=T, predictor=pt)
    a, b = with_predictions(ep, ts).pred, with_predictions(ep, pt).pred
    np.testing.assert_allclose(a, b, atol=1e-5)  # BatchNorm folding changes rounding only
    res = visualize(
        VizConfig(path=str(data), out=str(Path(ckpt).parent / "ts.rrd"), ckpt=str(export))
    )
    assert res.episode["prediction"] and set(PRED) <= set(read_recording(res.recording).temporal)


def test_bag_without_labels_or_obstacles_shows_the_prediction_alone(bag, ckpt, tmp_path):
    out = tmp_path / "bag.rrd"
    res = visualize(VizConfig(path=str(bag), out=str(out), ckpt=str(ckpt)))
    assert any("prediction alone" in n for n in res.notes)
    assert any("obstacle layer skipped" in n for n in res.notes)
    rec = read_recording(out)
    assert not any(p.startswith("world/obstacles") or p == "world/walls" for p in rec.temporal)
    assert not (GT | METRICS) & set(rec.temporal) and PRED <= set(rec.temporal)
    assert "state/nearest_obstacle" not in rec.temporal
    t = rec.temporal["world/lidar"].times["time"]  # a timestamp timeline, same nanoseconds
    np.testing.assert_array_equal(t, 1_700_000_000_000_000_000 + np.arange(12) * 100_000_000)
    title = next(v["name"] for v in rec.views if v["name"].startswith("Velocity"))
    assert "prediction (no labels)" in title


def test_columnar_and_row_by_row_logging_agree(data, tmp_path):
    """send_columns (shipped) against one rr.log per row (the obvious slow path)."""
    ep = load_episode(data, env=0, steps=(2, 9))
    fast = read_recording(record_episode(ep, tmp_path / "a.rrd").path)
    slow = read_recording(record_episode(ep, tmp_path / "b.rrd", columnar=False).path)
    assert set(fast.temporal) == set(slow.temporal)
    for name in ("world/lidar", "world/obstacles/circles", "velocity/gt", "state/speed"):
        a, b = fast.temporal[name], slow.temporal[name]
        np.testing.assert_array_equal(a.times["time"], b.times["time"])
        for comp in a.components:
            for x, y in zip(a.components[comp], b.components[comp], strict=True):
                np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float))


def test_unlabelled_rows_and_ego_motion_model(data, tmp_path):
    """Rows without a label get no GT and no metrics; an ego-motion model gets the poses."""
    from vopdata.models import vopnet

    torch.manual_seed(1)
    ego = vopnet(beams=BEAMS, history=T, directions=D, ego_motion=True, arch=((1, 8, 1, 2),),
                 hidden=16).eval()  # fmt: skip
    path = tmp_path / "ego.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
                "model_config": ego.config.to_dict(), "model_state": ego.state_dict(),
                "train_config": {}, "label_config": None, "schema_version": "1.0",
                "metrics": {}, "step": 0}, path)  # fmt: skip
    pred = load_predictor(path)
    ep = with_predictions(load_episode(data, env=1, history=T, predictor=pred), pred)
    arr = load_samples(sorted(data.glob("*.mcap"))[0], history=T)
    rows = np.flatnonzero((arr.env == 1) & (arr.episode == arr.episode[arr.env == 1][0]))
    hist = arr.history[rows]
    with torch.no_grad():
        want = ego(torch.from_numpy(np.asarray(arr.scans[hist])),
                   torch.from_numpy(np.asarray(arr.robot[hist][..., :3]))).numpy()  # fmt: skip
    np.testing.assert_allclose(ep.pred, want, atol=1e-6)
    labels = ep.labels.copy()
    labels[4] = np.nan
    rec = read_recording(record_episode(replace(ep, labels=labels), tmp_path / "u.rrd").path)
    iou = rec.temporal["metrics/iou"]
    assert len(iou.times["step"]) == len(ep) - 1 and 4 not in iou.times["step"].tolist()
    spokes = rec.temporal["velocity/gt"].components["LineStrips2D:strips"]
    assert spokes[4] is None or len(spokes[4]) == 0


def test_pngs_and_mp4(data, ckpt, tmp_path):
    png_dir, mp4 = tmp_path / "png", tmp_path / "ep.mp4"
    res = visualize(VizConfig(path=str(data), out=str(tmp_path / "r.rrd"), ckpt=str(ckpt),
                              png_dir=str(png_dir), png_steps=(0, 5), mp4=str(mp4), vo=True))  # fmt: skip
    assert [p.name for p in res.pngs] == ["env0_ep0_step00000.png", "env0_ep0_step00005.png"]
    for p in res.pngs:
        img = cv2.imread(str(p))
        assert img.shape == (640, 1280, 3)
        packed = (
            (img[..., 0].astype(np.int32) << 16) | (img[..., 1].astype(np.int32) << 8) | img[..., 2]
        )
        assert len(np.unique(packed)) > 50 and img.std() > 10  # drawn content, not a blank canvas
        # The GT wedges' green and the LiDAR yellow are both there.
        assert (np.abs(img.astype(int) - (90, 180, 46)).sum(axis=2) < 30).sum() > 200
        assert (np.abs(img.astype(int) - (0, 180, 230)).sum(axis=2) < 30).sum() > 20
    a, b = (cv2.imread(str(p)) for p in res.pngs)
    assert np.abs(a.astype(int) - b).mean() > 1  # different steps look different
    cap = cv2.VideoCapture(str(mp4))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == EPISODE_LEN and frames[0].shape == (640, 1280, 3)
    assert frames[0].std() > 10


def test_bad_input_is_one_line_errors(data, ckpt, tmp_path, capsys):
    out = str(tmp_path / "x.rrd")
    with pytest.raises(DatasetError, match="no such file or folder"):
        VizConfig(path=str(tmp_path / "missing"), out=out)
    with pytest.raises(ConfigError, match=r"--steps: expected A:B"):
        parse_steps("10-20")
    with pytest.raises(ConfigError, match=r"--steps: A must be < B"):
        parse_steps("9:3")
    assert parse_steps("5:") == (5, None) and parse_steps(":7") == (None, 7)
    with pytest.raises(ConfigError, match=r"--out: the recording must be an \.rrd"):
        VizConfig(path=str(data), out=str(tmp_path / "x.mp4"))
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        VizConfig(path=str(data), out=out, ckpt=str(tmp_path / "none.pt"))
    with pytest.raises(DatasetError, match=r"--steps 40:50: .* has steps 0\.\.14"):
        visualize(VizConfig(path=str(data), out=out, steps=(40, 50)))
    with pytest.raises(DatasetError, match="no samples for env 7"):
        visualize(VizConfig(path=str(data), out=out, env=7))
    with pytest.raises(ConfigError, match=r"--png-steps: steps 99 not in"):  # no list repr
        visualize(VizConfig(path=str(data), out=out, png_dir=str(tmp_path), png_steps=(99,)))
    assert not Path(out).exists()  # validated before anything was written
    not_a_model = tmp_path / "junk.pt"
    not_a_model.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_predictor(not_a_model)
    # The CLI turns them into one line and exit code 2.
    assert main(["viz", str(data), "--steps", "a:b", "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("vopdata viz: error: --steps")


def test_still_titles_count_time_from_the_episode_start(data):
    from vopdata.viz.stills import still_title

    ep = load_episode(data, env=0, history=1)
    dt = float(np.median(np.diff(ep.time_ns))) / 1e9
    for i in (0, len(ep) - 1):
        title = still_title(ep, i)
        step = int(ep.step[i])
        assert f"step {step}  ({step * dt:.2f} s into the episode)" in title
