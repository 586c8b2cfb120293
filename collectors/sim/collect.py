"""``vopdata collect sim``: sharded, parallel, deterministic and resumable sim collection.

A dataset of ``K`` shards is ``E`` envs x ``H`` steps per shard, as the paper's files (1024 x
48). The envs' rollouts are continuous, as in the paper, within **chains** of
``chain_shards`` consecutive shards: chain ``c`` holds shards ``[c*L, (c+1)*L)``, starts with
``warmup_steps`` unrecorded steps (so that episodes and curriculum levels are mixed by the first
recorded step) and then records shard after shard, episodes running across shard boundaries
(an episode's first sample in a later shard has ``step > 0``).

* **Determinism.** Chain ``c`` draws everything from ``SeedSequence(seed, spawn_key=(c,))``
  and runs on one process, so the same seed and config give the same shards whatever the
  number of workers (processes, or Ray tasks).
* **Resume.** A shard whose final name exists is complete (the writer renames atomically);
  stale ``*.mcap.tmp*`` files of a killed writer are removed. After each shard the chain saves
  its full state to ``DIR/.sim_state/``; a rerun continues each chain from its checkpoint,
  re-simulating (without rewriting) any complete shard after it, and redoes partial shards.
  A rerun with another config into the same folder is refused.
* **Parallelism.** Chains run on ``workers`` processes (``spawn`` start method) or as Ray tasks
  on an existing cluster (``ray_address``: ``"auto"``, an address, or ``"local"`` for a new
  local instance); Ray workers must see ``DIR`` on a shared filesystem.
* **Labels.** Unless ``label=False``, the finished dataset is labelled with
  :func:`vopdata.labels.dataset.label_dataset` (``LabelConfig`` defaults, robot radius of the recipe).

Per-level episode outcomes are merged into ``DIR/sim_stats.json``.
"""

from __future__ import annotations

import json
import os
import pickle
import time
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from vopdata.collectors.sim.scenario import Scenario, load_scenario
from vopdata.errors import ConfigError
from vopdata.io.outputs import check_output, write_bytes_atomic

if TYPE_CHECKING:
    from vopdata.collectors.sim.env import LevelStats
    from vopdata.labels.dataset import LabelReport

__all__ = [
    "STATE_DIR",
    "STATS_FILE",
    "CollectConfig",
    "RunPlan",
    "CollectResult",
    "plan_run",
    "run_chain",
    "collect",
]

STATE_DIR = ".sim_state"
STATS_FILE = "sim_stats.json"


@dataclass(frozen=True)
class CollectConfig:
    """One collection run. ``None`` fields take the recipe's ``collect`` defaults.

    Attributes:
        scenario: recipe name (``training``) or path to a ``.yaml`` file.
        out: dataset folder to write.
        shards, envs, steps: ``K`` shards of ``E`` envs x ``H`` steps.
        seed: the run's seed.
        workers: local worker processes.
        lidar_noise: overrides ``lidar.noise_sigma``; ``0`` turns all LiDAR noise off
            (dropout too).
        depth: overrides ``depth.enabled`` (record the recipe's depth camera).
        ray_address: run chains as Ray tasks on this cluster (``auto``, an address, ``local``).
        label: label the dataset after collecting.
        driver: overrides the recipe's driver: ``basic``, ``vo`` (with ``predictor``), a
            ``.pt`` TorchScript file, or ``module:function``.
        chain_shards, warmup_steps: see the module docstring.
        initial_level: overrides ``curriculum.initial_level`` (a level or ``"uniform"``).
        replay_data: overrides ``motion.replay.data``, the track file of a ``replay`` scenario.
        predictor: with a TorchScript ``driver``, the VOP-Net export whose prediction the policy
            reads (a ``policy`` driver: see ``collectors/sim/drivers.py``); with ``vo``, the
            region source (a checkpoint, an export, ``gt``, ``baseline:static|cluster``).
        progress: show progress bars.
    """

    scenario: str
    out: str
    shards: int | None = None
    envs: int | None = None
    steps: int | None = None
    seed: int = 0
    workers: int = 1
    lidar_noise: float | None = None
    depth: bool | None = None
    ray_address: str | None = None
    label: bool = True
    driver: str | None = None
    chain_shards: int | None = None
    warmup_steps: int | None = None
    initial_level: int | str | None = None
    replay_data: str | None = None
    predictor: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("shards", "envs", "steps", "chain_shards"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ConfigError(f"--{name.replace('_', '-')}: must be an integer >= 1, got {v!r}")
        if self.warmup_steps is not None and (
            not isinstance(self.warmup_steps, int) or self.warmup_steps < 0
        ):
            raise ConfigError(f"--warmup-steps: must be an integer >= 0, got {self.warmup_steps!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(f"--workers: must be an integer >= 1, got {self.workers!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"--seed: must be an integer >= 0, got {self.seed!r}")
        if self.lidar_noise is not None and not (
            np.isfinite(self.lidar_noise) and self.lidar_noise >= 0
        ):
            raise ConfigError(
                f"--lidar-noise: must be a finite number >= 0, got {self.lidar_noise!r}"
            )
        if not str(self.out):
            raise ConfigError("--out: a dataset folder is required")


@dataclass(frozen=True)
class RunPlan:
    """A resolved run: the effective scenario and sizes, identical for every worker."""

    scenario: Scenario
    out: str
    shards: int
    envs: int
    steps: int
    seed: int
    chain_shards: int
    warmup_steps: int

    @property
    def chains(self) -> int:
        return -(-self.shards // self.chain_shards)

    def chain_shard_range(self, c: int) -> range:
        return range(c * self.chain_shards, min(self.shards, (c + 1) * self.chain_shards))

    def config_dict(self) -> dict:
        """The resolved config recorded in the shards and the manifest."""
        return {
            "scenario": self.scenario.to_dict(),
            "shards": self.shards,
            "envs": self.envs,
            "steps": self.steps,
            "chain_shards": self.chain_shards,
            "warmup_steps": self.warmup_steps,
        }


@dataclass
class CollectResult:
    """What a run did. ``stats`` covers every shard of the dataset (written or kept)."""

    out: Path
    written: list[int] = field(default_factory=list)
    kept: list[int] = field(default_factory=list)
    env_steps: int = 0  # simulated env-steps in this run, warm-up and replays included
    seconds: float = 0.0
    stats: LevelStats | None = None
    label_report: LabelReport | None = None


def plan_run(cfg: CollectConfig) -> RunPlan:
    """Load the recipe, apply the overrides and validate everything (no side effects)."""
    sc = load_scenario(cfg.scenario)
    if cfg.lidar_noise is not None:
        lid = replace(sc.lidar, noise_sigma=float(cfg.lidar_noise))
        if cfg.lidar_noise == 0:
            lid = replace(lid, dropout=0.0)
        sc = replace(sc, lidar=lid)
    if cfg.depth is not None:
        sc = replace(sc, depth=replace(sc.depth, enabled=bool(cfg.depth)))
    if cfg.driver is not None:
        sc = replace(sc, driver=_driver_override(cfg.driver, sc, cfg.predictor))
    elif cfg.predictor is not None:
        raise ConfigError(
            "--predictor: goes with --driver POLICY.pt (the policy that reads it) or --driver vo"
        )
    if cfg.initial_level is not None:
        lv = cfg.initial_level
        if lv != "uniform":
            try:
                lv = int(lv)
            except (TypeError, ValueError):
                lv = -1
            if not 0 <= lv < sc.curriculum.levels:
                raise ConfigError(
                    f"--initial-level: must be 0..{sc.curriculum.levels - 1} or 'uniform', "
                    f"got {cfg.initial_level!r}"
                )
        sc = replace(sc, curriculum=replace(sc.curriculum, initial_level=lv))
    if cfg.replay_data is not None:
        if sc.motion.model != "replay":
            raise ConfigError(
                f"--replay-data: scenario {sc.name!r} uses motion.model {sc.motion.model}, not "
                "replay; pick a replay scenario (eth_replay, zara_replay) or drop the flag"
            )
        path = Path(cfg.replay_data).expanduser().resolve()
        if not path.is_file():
            raise ConfigError(f"--replay-data {cfg.replay_data}: no such file")
        sc = replace(
            sc,
            motion=replace(cast(Any, sc.motion), replay=replace(sc.motion.replay, data=str(path))),
        )
    if sc.motion.model == "replay" and not Path(sc.motion.replay.data).is_file():
        raise ConfigError(
            f"{sc.source}: motion.replay.data: {sc.motion.replay.data}: no such track file; pass "
            "--replay-data PATH (an ETH/UCY `frame ped_id x y` file)"
        )
    d = sc.collect
    plan = RunPlan(
        scenario=sc,
        out=str(cfg.out),
        shards=cfg.shards or d.shards,
        envs=cfg.envs or d.envs,
        steps=cfg.steps or d.steps,
        seed=cfg.seed,
        chain_shards=cfg.chain_shards or d.chain_shards,
        warmup_steps=d.warmup_steps if cfg.warmup_steps is None else cfg.warmup_steps,
    )
    _make_driver(plan)  # fail early on a driver that cannot load
    return plan


def _driver_override(spec: str, sc: Scenario, predictor: str | None = None):
    from vopdata.collectors.sim.scenario import DriverConfig

    if spec == "vo":
        return _vo_override(sc, predictor)
    if predictor is not None:
        if not spec.endswith((".pt", ".pth", ".ts", ".jit")) or not Path(spec).is_file():
            raise ConfigError(
                f"--predictor: needs --driver POLICY.pt (a TorchScript file), got {spec!r}"
            )
        if predictor == "gt":  # the GT ablation's policy reads the exact region
            return DriverConfig("policy", str(Path(spec).resolve()), {"predictor": "gt"})
        if not Path(predictor).is_file():
            raise ConfigError(f"--predictor {predictor}: no such file (or gt, the exact region)")
        return DriverConfig(
            "policy", str(Path(spec).resolve()), {"predictor": str(Path(predictor).resolve())}
        )

    if spec == "basic":
        return DriverConfig(
            "basic", None, dict(sc.driver.params) if sc.driver.kind == "basic" else {}
        )
    if spec.endswith((".pt", ".pth", ".ts", ".jit")) or Path(spec).is_file():
        if not Path(spec).is_file():
            raise ConfigError(f"--driver: no such TorchScript file {spec}")
        return DriverConfig("torchscript", str(Path(spec).resolve()), {})
    if ":" in spec:
        return DriverConfig("callable", spec, {})
    raise ConfigError(
        f"--driver: expected basic, a TorchScript .pt file or module:function, got {spec!r}"
    )


def _vo_override(sc: Scenario, predictor: str | None):
    """``--driver vo --predictor P``; the recipe's own vo params (speed, ...) are kept."""
    from vopdata.collectors.sim.drivers import VO_SOURCES
    from vopdata.collectors.sim.scenario import DriverConfig

    if predictor is None:
        raise ConfigError(
            "--driver vo: needs --predictor P (a checkpoint, an export, gt, baseline:static or "
            "baseline:cluster)"
        )
    if predictor not in VO_SOURCES:
        if predictor.startswith("baseline:"):
            raise ConfigError(f"--predictor {predictor}: unknown; known: {', '.join(VO_SOURCES)}")
        if not Path(predictor).is_file():
            raise ConfigError(f"--predictor {predictor}: no such file (or gt, baseline:static, "
                              "baseline:cluster)")  # fmt: skip
        predictor = str(Path(predictor).resolve())
    params = dict(sc.driver.params) if sc.driver.kind == "vo" else {}
    return DriverConfig("vo", None, params | {"predictor": predictor})


def _make_driver(plan: RunPlan):
    from vopdata.collectors.sim.drivers import make_driver

    sc = plan.scenario
    d = sc.driver
    return make_driver(d.kind, d.path, d.params, envs=plan.envs, dt=sc.dt, radius=sc.robot.radius)


# -- one chain (runs in a worker) ------------------------------------------------------------


def _chain_seed(plan: RunPlan, c: int) -> np.random.SeedSequence:
    return np.random.SeedSequence(plan.seed, spawn_key=(c,))


def run_chain(plan: RunPlan, c: int, progress_queue=None) -> dict:
    """Simulate chain ``c``, writing its missing shards; returns its per-shard stats and counts."""
    from vopdata.collectors.sim.env import LevelStats, SimEnvs
    from vopdata.io import GeneratorInfo, ShardWriter, shard_name
    from vopdata.records import ScanGeometry

    out = Path(plan.out)
    state_dir = out / STATE_DIR
    sc = plan.scenario
    shards = list(plan.chain_shard_range(c))
    complete = {k for k in shards if (out / shard_name(k)).is_file()}
    stats_path = {k: state_dir / f"{shard_name(k)}.stats.json" for k in shards}
    result: dict[str, Any] = {"chain": c, "written": [], "kept": [], "env_steps": 0, "stats": {}}
    if complete == set(shards) and all(p.is_file() for p in stats_path.values()):
        for k in shards:
            result["stats"][k] = json.loads(stats_path[k].read_text())
            result["kept"].append(k)
            _notify(progress_queue)
        return result

    env = SimEnvs(sc, plan.envs, _chain_seed(plan, c), _make_driver(plan))
    ckpt_path = state_dir / f"chain-{c:05d}.pkl"
    first_missing = min((k for k in shards if k not in complete), default=shards[-1] + 1)
    pos = shards[0]
    if ckpt_path.is_file():
        ck = pickle.loads(ckpt_path.read_bytes())
        if ck.get("next_shard", 0) <= first_missing and all(
            stats_path[k].is_file() for k in shards if k < ck.get("next_shard", 0)
        ):
            env.set_state(ck["env"])
            pos = ck["next_shard"]
    if pos == shards[0]:
        env.start()
        for _ in range(plan.warmup_steps):
            env.step()
        result["env_steps"] += plan.warmup_steps * plan.envs

    gen = GeneratorInfo(collector="sim", config=plan.config_dict(), seed=plan.seed)
    geometry = ScanGeometry(beams=sc.lidar.beams, range_min=sc.lidar.range_min,
                            range_max=sc.lidar.range_max)  # fmt: skip
    for k in shards:
        if k < pos:  # complete before the checkpoint we resumed from
            result["kept"].append(k)
            result["stats"][k] = json.loads(stats_path[k].read_text())
            _notify(progress_queue)
            continue
        before = LevelStats.from_dict(sc.curriculum.levels, env.stats.to_dict())
        path = out / shard_name(k)
        if k in complete:  # replay to reach the next shard's state; the file stays as it is
            for _ in range(plan.steps):
                env.step()
            result["kept"].append(k)
        else:
            depth = sc.depth.camera if sc.depth.enabled else None
            with ShardWriter(path, scenario=sc.name, geometry=geometry, generator=gen,
                             robot_radius=sc.robot.radius, depth_geometry=depth) as w:  # fmt: skip
                for _ in range(plan.steps):
                    w.write_step(env.step())
            result["written"].append(k)
        result["env_steps"] += plan.steps * plan.envs
        shard_stats = _stats_diff(env.stats, before)
        write_bytes_atomic(stats_path[k], json.dumps(shard_stats).encode())
        result["stats"][k] = shard_stats
        if k != shards[-1]:
            write_bytes_atomic(ckpt_path, pickle.dumps({"next_shard": k + 1, "env": env.get_state()},
                                                  protocol=pickle.HIGHEST_PROTOCOL))  # fmt: skip
        _notify(progress_queue)
    ckpt_path.unlink(missing_ok=True)  # the chain is complete
    return result


def _stats_diff(now, before) -> dict:
    a, b = now.to_dict(), before.to_dict()
    return {k: [x - y for x, y in zip(a[k], b[k], strict=True)] for k in a}


def _notify(q) -> None:
    if q is not None:
        q.put(1)


# -- the driver of a run ---------------------------------------------------------------------

_QUEUE = None


def _init_worker(q) -> None:
    global _QUEUE
    _QUEUE = q
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _pool_chain(args) -> dict:
    plan, c = args
    return run_chain(plan, c, _QUEUE)


def _check_folder(plan: RunPlan) -> None:
    """Refuse a folder that holds a collection with another config; record this one."""
    out = check_output(plan.out, flag="--out", kind="folder")
    state = out / STATE_DIR
    state.mkdir(parents=True, exist_ok=True)
    cfg_path = state / "config.json"
    mine: dict[str, Any] = {"config": plan.config_dict(), "seed": plan.seed}
    mine["config"]["scenario"].pop("source", None)
    if cfg_path.is_file():
        old = json.loads(cfg_path.read_text())
        if old != json.loads(json.dumps(mine)):
            new = json.loads(json.dumps(mine))
            diff = _first_diff(old.get("config"), new["config"])
            if old.get("seed") != new["seed"]:
                diff = f"seed: {old.get('seed')!r} != {new['seed']!r}"
            raise ConfigError(
                f"--out: {out} holds a collection made with another config ({diff}); "
                "use a new folder, or delete it to start over"
            )
    else:
        write_bytes_atomic(cfg_path, json.dumps(mine, indent=1, sort_keys=True).encode())
    for stale in out.glob("*.mcap.tmp*"):  # left by a killed writer
        stale.unlink(missing_ok=True)


def _first_diff(a, b, path="") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k, None) != b.get(k, None):
                return _first_diff(a.get(k), b.get(k), f"{path}.{k}" if path else k)
    return f"{path}: {a!r} != {b!r}"


def _shard_groups(plan) -> dict[str, str]:
    """Shard file name -> its manifest ``group``: its chain, ``chainC``, as episodes run on
    across the shards of a chain. With one shard per chain (``chain_shards`` 1) no shard is
    tied to another, and a shard without a group is its own: none is written, so the split
    keys stay the shard paths they always were (``vopdata.io.select.shard_groups``)."""
    from vopdata.io import shard_name

    if plan.chain_shards <= 1:
        return {}
    return {shard_name(k): f"chain{c}" for c in range(plan.chains)
            for k in plan.chain_shard_range(c)}  # fmt: skip


def collect(cfg: CollectConfig) -> CollectResult:
    """Run a collection (see the module docstring). Validates everything before writing."""
    from tqdm import tqdm

    from vopdata.collectors.sim.env import LevelStats

    plan = plan_run(cfg)
    _check_folder(plan)
    t0 = time.perf_counter()
    out = Path(plan.out)
    res = CollectResult(out=out)
    chains = list(range(plan.chains))
    bar = tqdm(total=plan.shards, desc=f"collect {plan.scenario.name}", unit="shard",
               disable=not cfg.progress)  # fmt: skip
    results: list[dict] = []
    if cfg.ray_address is not None:
        results = _run_ray(plan, chains, cfg.ray_address, bar)
    elif cfg.workers == 1 or len(chains) == 1:

        class _Bar:
            def put(self, _):
                bar.update()

        for c in chains:
            results.append(run_chain(plan, c, _Bar()))
    else:
        ctx = get_context("spawn")
        q = ctx.Queue()
        with ctx.Pool(
            min(cfg.workers, len(chains)), initializer=_init_worker, initargs=(q,)
        ) as pool:
            pending = pool.map_async(_pool_chain, [(plan, c) for c in chains], chunksize=1)
            done = 0
            while not pending.ready() or done < plan.shards:
                try:
                    q.get(timeout=0.2)
                    done += 1
                    bar.update()
                except Exception:  # queue.Empty
                    if pending.ready():
                        break
            results = pending.get()
    bar.close()

    total = LevelStats(plan.scenario.curriculum.levels)
    for r in sorted(results, key=lambda r: r["chain"]):
        res.written += r["written"]
        res.kept += r["kept"]
        res.env_steps += r["env_steps"]
        for k in sorted(r["stats"]):
            total.add(LevelStats.from_dict(total.levels, r["stats"][k]))
    res.stats = total
    write_bytes_atomic(out / STATS_FILE, json.dumps(total.to_dict(), indent=1).encode())
    res.seconds = time.perf_counter() - t0

    from vopdata.io import GeneratorInfo, write_manifest

    gen = GeneratorInfo(collector="sim", config=plan.config_dict(), seed=plan.seed)
    write_manifest(out, generator=gen, groups=_shard_groups(plan))
    if cfg.label:
        from vopdata.labels import LabelConfig
        from vopdata.labels.dataset import label_dataset

        res.label_report = label_dataset(
            out,
            config=LabelConfig(robot_radius=plan.scenario.robot.radius),
            workers=cfg.workers,
            ray_address=cfg.ray_address,
            progress=cfg.progress,
        )
    return res


def _run_ray(plan: RunPlan, chains, address: str, bar) -> list[dict]:
    from vopdata.ray_init import init_ray

    ray = init_ray(address, log_to_driver=False)
    task = ray.remote(num_cpus=1)(run_chain)
    pending = {task.remote(plan, c): c for c in chains}
    results = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            pending.pop(ref)
            r = ray.get(ref)
            results.append(r)
            bar.update(len(r["written"]) + len(r["kept"]))
    return results
