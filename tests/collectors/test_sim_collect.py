"""`vopdata collect sim`: determinism, resume after a kill, Ray, drivers, labels, validation."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sim_helpers import write_recipe

from vopdata.collectors.sim.collect import CollectConfig, collect
from vopdata.collectors.sim.scenario import load_scenario, resolve_scenario
from vopdata.errors import ConfigError, ScenarioError
from vopdata.io import list_shards, load_samples

FIELDS = ("time_ns", "env", "episode", "step", "scans", "robot", "command", "goal", "obstacles",
          "collision", "termination", "curriculum_level")  # fmt: skip


def _cfg(recipe, out, **kw) -> CollectConfig:
    base = dict(shards=4, envs=3, steps=8, seed=7, chain_shards=2, warmup_steps=20, label=False,
                progress=False)  # fmt: skip
    base.update(kw)
    return CollectConfig(scenario=str(recipe), out=str(out), **base)


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in list_shards(folder)}


def _assert_same_samples(a: Path, b: Path) -> None:
    sa, sb = list_shards(a), list_shards(b)
    assert [p.name for p in sa] == [p.name for p in sb]
    for pa, pb in zip(sa, sb, strict=True):
        x, y = load_samples(pa, cache=False), load_samples(pb, cache=False)
        assert len(x) > 0
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f), err_msg=f"{pa.name}: {f}")


@pytest.mark.parametrize("recipe", ["linear", "orca"], indirect=True)
def test_same_samples_whatever_the_worker_count(recipe, tmp_path):
    r1 = collect(_cfg(recipe, tmp_path / "w1", chain_shards=1, workers=1))
    r2 = collect(_cfg(recipe, tmp_path / "w2", chain_shards=1, workers=2))
    assert sorted(r1.written) == sorted(r2.written) == [0, 1, 2, 3]
    _assert_same_samples(tmp_path / "w1", tmp_path / "w2")
    assert _digests(tmp_path / "w1") == _digests(tmp_path / "w2")
    assert r1.stats.to_dict() == r2.stats.to_dict()
    # A different seed gives different data.
    collect(_cfg(recipe, tmp_path / "s8", chain_shards=1, seed=8, shards=1))
    assert (
        _digests(tmp_path / "s8")["shard-00000.mcap"]
        != _digests(tmp_path / "w1")["shard-00000.mcap"]
    )


@pytest.mark.parametrize("recipe", ["linear", "orca"], indirect=True)
def test_resume_after_kill_equals_uninterrupted_run(recipe, tmp_path):
    kw = dict(shards=4, envs=16, steps=120, chain_shards=4, warmup_steps=10)
    ref = tmp_path / "ref"
    collect(_cfg(recipe, ref, **kw))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "vopdata.cli", "collect", "sim", "--scenario", str(recipe),
           "--out", str(out), "--shards", "4", "--envs", "16", "--steps", "120", "--seed", "7",
           "--chain-shards", "4", "--warmup-steps", "10", "--no-label", "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    first = out / "shard-00000.mcap"
    while not first.is_file() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    # A checkpoint follows each shard; kill -9 as soon as shard 0 (and so a partial shard 1) exists.
    ckpt = out / ".sim_state" / "chain-00000.pkl"
    while not ckpt.is_file() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.is_file(), proc.stderr.read().decode()
    left = sorted(p.name for p in out.glob("*.mcap"))
    assert "shard-00003.mcap" not in left  # the kill interrupted the run
    (out / "shard-00002.mcap.tmp424242").write_bytes(b"half a shard")  # a stale partial file
    res = collect(_cfg(recipe, out, **kw))
    assert 0 in res.kept and 3 in res.written
    assert not list(out.glob("*.tmp*"))
    _assert_same_samples(ref, out)
    assert _digests(ref) == _digests(out)


def test_missing_middle_shard_is_redone_by_replaying_the_chain(recipe, tmp_path):
    out = tmp_path / "d"
    collect(_cfg(recipe, out))
    before = _digests(out)
    (out / "shard-00001.mcap").unlink()  # chain 0 = shards 0, 1; no checkpoint left
    res = collect(_cfg(recipe, out))
    assert res.written == [1] and sorted(res.kept) == [0, 2, 3]
    assert _digests(out) == before


def test_manifest_groups_are_the_chains_the_old_rule_derives(recipe, tmp_path):
    """The collector writes each shard's ``group`` (its chain); a reader of the manifest
    without them (the chain_shards rule for old manifests) derives the same groups, and the
    train/val split is the same. One shard per chain writes none: each shard is its own."""
    import json

    from vopdata.io.dataset import manifest_groups
    from vopdata.io.select import shard_groups, split_shards

    out = tmp_path / "g"
    collect(_cfg(recipe, out, shards=5, envs=2, steps=4, warmup_steps=0))
    m = json.loads((out / "manifest.json").read_text())
    groups = {s["path"]: s["group"] for s in m["shards"]}
    assert groups == {"shard-00000.mcap": "chain0", "shard-00001.mcap": "chain0",
                      "shard-00002.mcap": "chain1", "shard-00003.mcap": "chain1",
                      "shard-00004.mcap": "chain2"}  # fmt: skip
    old = {**m, "shards": [{k: v for k, v in s.items() if k != "group"} for s in m["shards"]]}
    assert manifest_groups(old, groups) == groups == manifest_groups(m, groups)
    paths = [str(p) for p in list_shards(out)]
    split = split_shards(paths, val_fraction=0.34, groups=shard_groups(paths))
    (out / "manifest.json").write_text(json.dumps(old))  # as an old collector wrote it
    assert split_shards(paths, val_fraction=0.34, groups=shard_groups(paths)) == split
    assert {groups[Path(p).name] for p in split.val}.isdisjoint(
        groups[Path(p).name] for p in split.train_pool
    )
    one = tmp_path / "one"
    collect(_cfg(recipe, one, shards=2, envs=2, steps=4, warmup_steps=0, chain_shards=1))
    m1 = json.loads((one / "manifest.json").read_text())
    assert [s.get("group") for s in m1["shards"]] == [None, None]


def test_ray_run_equals_local_run(recipe, tmp_path):
    ray = pytest.importorskip("ray")
    collect(_cfg(recipe, tmp_path / "local", chain_shards=1))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = collect(_cfg(recipe, tmp_path / "ray", chain_shards=1, ray_address="local"))
    finally:
        ray.shutdown()
    assert sorted(res.written) == [0, 1, 2, 3]
    _assert_same_samples(tmp_path / "local", tmp_path / "ray")


def test_rerun_with_another_config_is_refused(recipe, tmp_path):
    collect(_cfg(recipe, tmp_path / "d", shards=1))
    with pytest.raises(ConfigError, match=r"--out: .* another config \(envs: 3 != 4\)"):
        collect(_cfg(recipe, tmp_path / "d", shards=1, envs=4))


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
def test_torchscript_plugin_driver(recipe, tmp_path):
    torch = pytest.importorskip("torch")

    class GoalSeeker(torch.nn.Module):  # columns 360, 361: goal in the robot frame
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            g = x[:, 360:362]
            return torch.cat([0.5 * g, 0.1 * torch.ones_like(g[:, :1])], dim=1)

    pt = tmp_path / "policy.pt"
    torch.jit.script(GoalSeeker()).save(str(pt))
    out = tmp_path / "ts"
    collect(_cfg(recipe, out, shards=1, chain_shards=1, driver=str(pt)))
    s = load_samples(out, cache=False)
    x, y, yaw = s.robot[:, 0], s.robot[:, 1], s.robot[:, 2]
    dx, dy = s.goal[:, 0] - x, s.goal[:, 1] - y
    want = np.stack([0.5 * (np.cos(yaw) * dx + np.sin(yaw) * dy),
                     0.5 * (-np.sin(yaw) * dx + np.cos(yaw) * dy)], 1)  # fmt: skip
    sp = np.hypot(want[:, 0], want[:, 1])
    want *= np.minimum(1.0, 4.5 / sp)[:, None]  # the tracker's speed limit
    np.testing.assert_allclose(s.command[:, :2], want, atol=1e-3)
    np.testing.assert_allclose(s.command[:, 2], 0.1, atol=1e-6)
    with pytest.raises(ConfigError, match="not a loadable TorchScript"):
        (tmp_path / "junk.pt").write_bytes(b"not a model")
        collect(_cfg(recipe, tmp_path / "bad", driver=str(tmp_path / "junk.pt")))


def test_labels_of_a_collected_shard_match_safe_velocity_region(recipe, tmp_path):
    from vopdata.labels import Box, Circle, LabelConfig, Segment, safe_velocity_region

    out = tmp_path / "lab"
    collect(_cfg(recipe, out, shards=1, chain_shards=1, steps=6, label=True))
    s = load_samples(out, cache=False)
    cfg = LabelConfig(robot_radius=0.35)
    lab = s.labels[cfg.config_id]
    assert lab.shape == (len(s), 360, 2)
    for i in range(0, len(s), 3):
        obs = []
        for r in s.obstacles[i].astype(np.float64):
            if np.isnan(r[2]):
                continue
            k = int(r[1])
            if k == 0:
                obs.append(Circle(r[2], r[3], r[5] / 2, r[7], r[8]))
            elif k == 1:
                obs.append(Box(r[2], r[3], r[4], r[5], r[6], r[7], r[8]))
            else:
                c, sn = np.cos(r[4]), np.sin(r[4])
                h = r[5] / 2
                obs.append(Segment(r[2] - h * c, r[3] - h * sn, r[2] + h * c, r[3] + h * sn))
        want = safe_velocity_region(s.robot[i, :3].astype(np.float64), obs, cfg)
        np.testing.assert_allclose(lab[i], want, atol=2e-3)


@pytest.mark.parametrize(
    "override, match",
    [
        ({"lidar": {"beams": 0}}, r"tiny\.yaml: lidar\.beams: must be an integer >= 1, got 0"),
        ({"lidar": {"no_return": "nan"}}, r"lidar\.no_return: must be one of inf, max, got 'nan'"),
        ({"lidar": {"mount_height": 0.55}}, r"lidar\.mount_height: 0\.55 m is not below"),
        ({"lidar": {"range_min": 20.0}}, r"lidar\.range_min: must be < lidar\.range_max"),
        ({"arena": {"terrain_roughness": 0.05}}, r"arena\.terrain_roughness: must be 0"),
        ({"arena": {"start_region": [1, 0, 0, 1]}}, r"arena\.start_region: must be \[x_min"),
        (
            {"arena": {"walls": [[0, 0, 1, 0]]}},
            r"arena\.walls\[0\]: passes through the arena centre",
        ),
        (
            {"obstacles": [{"shape": "cone", "max_count": 1}]},
            r"obstacles\[0\]\.shape: must be one of",
        ),
        (
            {"obstacles": [{"shape": "cylinder", "max_count": 2, "radius": 0.5}]},
            r"obstacles\[0\]\.height: must be a number",
        ),
        (
            {"obstacles": [{"shape": "box", "max_count": 1, "sizes": [[1, 1]]}]},
            r"obstacles\[0\]\.sizes\[0\]: must be \[x, y, z\]",
        ),
        (
            {"curriculum": {"initial_level": 10}},
            r"curriculum\.initial_level: must be an integer <= 9",
        ),
        ({"robot": {"mjcf": "nope.xml"}}, r"robot\.mjcf: no such file"),
        ({"robot": {"substeps": 0}}, r"robot\.substeps: must be an integer >= 1"),
        ({"driver": {"kind": "torchscript"}}, r"driver\.path: a torchscript driver needs a path"),
        ({"driver": {"params": {"speed_max": 9.0}}}, r"driver\.params: speed_max must be <= 4\.5"),
        ({"motion": {"speed_min": 2.0}}, r"motion\.speed_min: must be <= motion\.speed_max"),
        (
            {"motion": {"model": "orca2"}},
            r"tiny\.yaml: motion\.model: must be one of linear, orca, replay, got .orca2.",
        ),
        ({"lidar": {"beamz": 3}}, r"lidar\.beamz: unknown field \(allowed: beams"),
        ({"colect": {}}, r"tiny\.yaml: colect: unknown field"),
        ({"depth": {"enabled": "yes"}}, r"depth\.enabled: must be true or false, got 'yes'"),
        ({"depth": {"rows": 0}}, r"depth\.rows: must be an integer >= 1, got 0"),
        ({"depth": {"hfov_deg": 180}}, r"depth\.hfov_deg: must be a number <= 170"),
        ({"depth": {"fov": 60}}, r"depth\.fov: unknown field \(allowed: cols, enabled"),
    ],
)
def test_scenario_validation_errors_name_file_and_field(tmp_path, override, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario(write_recipe(tmp_path, **override))


def test_a_dataset_recipe_is_not_offered_as_a_scenario():
    from vopdata.collectors.sim.scenario import scenario_names

    assert "cpu_recipe" not in scenario_names() and "training" in scenario_names()
    with pytest.raises(ScenarioError, match=r"cpu_recipe\.yaml is a dataset recipe, not a scen"):
        resolve_scenario("cpu_recipe")


def test_scenario_names_and_bad_yaml(tmp_path):
    assert resolve_scenario("training").name == "training.yaml"
    with pytest.raises(ScenarioError, match=r"--scenario nosuch: no such scenario; pass a \.yaml"):
        resolve_scenario("nosuch")
    bad = tmp_path / "bad.yaml"
    bad.write_text("arena: [unclosed\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: not valid YAML at line"):
        load_scenario(bad)


def test_cli_collects_without_noise_and_reports_rates(recipe, tmp_path, capsys):
    from vopdata.cli import main

    out = tmp_path / "cli"
    rc = main(["collect", "sim", "--scenario", str(recipe), "--shards", "1", "--envs", "2",
               "--steps", "5", "--out", str(out), "--lidar-noise", "0", "--no-label", "--quiet"])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "1 shards written" in text and "success" in text
    plan_cfg = __import__("json").loads((out / "manifest.json").read_text())["generator"]["config"]
    assert plan_cfg["scenario"]["lidar"]["noise_sigma"] == 0.0
    assert plan_cfg["scenario"]["lidar"]["dropout"] == 0.0
    assert main(["collect", "sim", "--scenario", "nosuch", "--out", str(tmp_path / "x")]) == 2
    assert "no such scenario" in capsys.readouterr().err


def test_paper_recipe_is_paper_scale():
    sc = load_scenario("paper_training")
    assert (sc.collect.envs, sc.collect.steps, sc.collect.shards) == (1024, 48, 10_000)
    assert sc.lidar.beams == 360 and sc.episode.duration == 10.0
