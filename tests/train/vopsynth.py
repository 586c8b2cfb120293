"""Tiny, physically consistent datasets for the trainer, eval and baseline tests.

Scenes are a 10 x 5 m arena: two walls (segments at y = +-2.5), moving circles of radius 0.5
and a static post. Scans are an exact analytic ray cast of the logged obstacle states, labels
come from the real labeller (:func:`vopdata.labels.labels_from_records`), and shards are written
through the real :class:`vopdata.io.ShardWriter`. Imported as ``train.vopsynth`` (``tests/`` is
on ``sys.path`` through its conftest).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vopdata.io import GeneratorInfo, ShardWriter, shard_name, write_manifest
from vopdata.records import ScanGeometry, StepBatch
from vopdata.schema import OBSTACLE_FIELDS, ObstacleKind

DT_NS = 20_000_000  # 50 Hz

# A VOP-Net small enough for a CPU step in milliseconds (36 beams, 24 directions).
TINY_MODEL = {"width": 0.25, "stem_channels": 8, "head_channels": 4, "hidden": 32}


def tiny_config(**changes):
    """A TrainConfig for the tiny model: a handful of CPU steps in about a second."""
    from vopdata.train import TrainConfig

    base = dict(
        model=TINY_MODEL,
        batch_size=16,
        max_steps=6,
        warmup_steps=2,
        eval_every=3,
        ckpt_every=3,
        log_every=2,
        num_threads=1,
        device="cpu",
        seed=0,
    )
    base.update(changes)
    return TrainConfig(**base)


def raycast(robot: np.ndarray, obstacles: np.ndarray, beams: int, range_max: float) -> np.ndarray:
    """Exact planar ray cast of circles and segments from robot poses.

    Args:
        robot: (E, >=3) world x, y, yaw.
        obstacles: (E, M, OBSTACLE_FIELDS) circles and segments (NaN rows absent).
    Returns:
        (E, beams) float32 ranges, +inf where nothing is hit within range_max.
    """
    e = robot.shape[0]
    ang = -np.pi + np.arange(beams) * 2 * np.pi / beams  # (N,) robot frame
    phi = robot[:, 2:3] + ang[None]  # (E, N) world frame
    ux, uy = np.cos(phi), np.sin(phi)
    best = np.full((e, beams), np.inf)
    for m in range(obstacles.shape[1]):
        ob = obstacles[:, m]  # (E, F)
        present = ~np.isnan(ob[:, 2])
        cx = (ob[:, 2] - robot[:, 0])[:, None]  # (E, 1) relative centre
        cy = (ob[:, 3] - robot[:, 1])[:, None]
        kind = ob[:, 1]
        # circles
        r = (0.5 * ob[:, 5])[:, None]
        b = ux * cx + uy * cy
        disc = b * b - (cx * cx + cy * cy - r * r)
        t = b - np.sqrt(np.maximum(disc, 0.0))
        hit = (disc >= 0) & (t > 0) & ((kind == ObstacleKind.CIRCLE) & present)[:, None]
        best = np.where(hit & (t < best), t, best)
        # segments: centre, yaw along, size_x = length
        half = (0.5 * ob[:, 5])[:, None]
        dx, dy = np.cos(ob[:, 4])[:, None], np.sin(ob[:, 4])[:, None]
        ax, ay = cx - half * dx, cy - half * dy  # one end, relative
        # solve t*u = a + s*(2*half*d): cross products
        den = ux * dy - uy * dx
        with np.errstate(divide="ignore", invalid="ignore"):
            t_s = (ax * dy - ay * dx) / den
            s_s = (ax * uy - ay * ux) / den
        hit = (np.abs(den) > 1e-12) & (t_s > 0) & (s_s >= 0) & (s_s <= 2 * half)
        hit &= ((kind == ObstacleKind.SEGMENT) & present)[:, None]
        best = np.where(hit & (t_s < best), t_s, best)
    best[best >= range_max] = np.inf
    return best.astype(np.float32)


def _new_obstacles(rng, e: int, n_circles: int, moving: bool) -> np.ndarray:
    m = n_circles + 3
    obs = np.full((e, m, OBSTACLE_FIELDS), np.nan, np.float32)
    obs[:, :, 0] = np.arange(m)
    obs[:, :n_circles, 1] = ObstacleKind.CIRCLE
    obs[:, :n_circles, 2] = rng.uniform(-4.5, 4.5, (e, n_circles))
    obs[:, :n_circles, 3] = rng.uniform(-2.0, 2.0, (e, n_circles))
    obs[:, :n_circles, 4] = 0
    obs[:, :n_circles, 5:7] = 1.0  # diameter
    speed = rng.uniform(0.3, 1.5, (e, n_circles)) if moving else np.zeros((e, n_circles))
    heading = rng.uniform(-np.pi, np.pi, (e, n_circles))
    obs[:, :n_circles, 7] = speed * np.cos(heading)
    obs[:, :n_circles, 8] = speed * np.sin(heading)
    obs[:, :n_circles, 9] = 1
    obs[:, :n_circles, 10] = 1
    k = n_circles  # a static post r = 0.2
    obs[:, k, 1:11] = [ObstacleKind.CIRCLE, 0, 0, 0, 0.4, 0.4, 0, 0, 0, 1]
    obs[:, k, 2] = rng.uniform(-4, 4, e)
    obs[:, k, 3] = rng.uniform(-2, 2, e)
    for j, y in ((k + 1, 2.5), (k + 2, -2.5)):  # the two long walls
        obs[:, j, 1:11] = [ObstacleKind.SEGMENT, 0.0, y, 0.0, 10.0, 0.0, 0, 0, 0, 1]
    return obs


def write_dataset(
    folder: Path,
    *,
    shards: int = 3,
    envs: int = 4,
    steps: int = 30,
    beams: int = 36,
    directions: int = 24,
    n_circles: int = 4,
    episode_len: int = 15,
    seed: int = 0,
    moving: bool = True,
    scenario: str = "synth",
    label: bool = True,
    unlabelled_every: int = 0,
    chain_shards: int = 1,
) -> Path:
    """Write ``shards`` labelled shards of ``envs`` x ``steps`` samples into ``folder``.

    Args:
        unlabelled_every: if > 0, every such step is written without a label (NaN rows).
        chain_shards: shards per chain (rollouts that run on through that many consecutive
            shards): each shard's manifest ``group`` names its chain, and the generator config
            records ``chain_shards`` as the sim collector does; the scenes do not chain.
    Returns:
        The dataset folder.
    """
    from vopdata.labels import LabelConfig, labels_from_records

    cfg = LabelConfig(directions=directions)
    meta = cfg.to_meta()
    geometry = ScanGeometry(beams=beams, range_max=10.0)
    gen = GeneratorInfo(
        collector="vopsynth",
        config={"envs": envs, "steps": steps, "chain_shards": chain_shards},
        seed=seed,
    )
    rng = np.random.default_rng(seed)
    for s in range(shards):
        with ShardWriter(
            folder / shard_name(s), scenario=scenario, geometry=geometry, generator=gen
        ) as w:
            obs = robot = None
            for t in range(steps):
                ep, st = divmod(t, episode_len)
                if st == 0:
                    robot = np.zeros((envs, 6), np.float32)
                    robot[:, 0] = rng.uniform(-4.5, 4.5, envs)
                    robot[:, 1] = rng.uniform(-1.5, 1.5, envs)
                    robot[:, 2] = rng.uniform(-np.pi, np.pi, envs)
                    robot[:, 3:5] = rng.uniform(-1, 1, (envs, 2))
                    robot[:, 5] = rng.uniform(-0.5, 0.5, envs)
                    obs = _new_obstacles(rng, envs, n_circles, moving)
                    # Keep spawns clear of the robot (a LiDAR inside an obstacle sees nothing).
                    for _ in range(100):
                        gap = np.hypot(
                            obs[:, :-2, 2] - robot[:, :1], obs[:, :-2, 3] - robot[:, 1:2]
                        )
                        bad = gap < 1.6
                        if not bad.any():
                            break
                        fresh = _new_obstacles(rng, envs, n_circles, moving)
                        obs[:, :-2][bad] = fresh[:, :-2][bad]
                else:
                    dt = DT_NS * 1e-9
                    obs[:, :, 2] += dt * np.nan_to_num(obs[:, :, 7])
                    obs[:, :, 3] += dt * np.nan_to_num(obs[:, :, 8])
                    robot[:, 0] += dt * robot[:, 3]
                    robot[:, 1] += dt * robot[:, 4]
                    robot[:, 2] += dt * robot[:, 5]
                ranges = raycast(robot.astype(np.float64), obs.astype(np.float64), beams, 10.0)
                time_ns = (t + 1) * DT_NS
                w.write_step(
                    StepBatch(
                        time_ns=time_ns,
                        env_ids=np.arange(envs),
                        episode_ids=np.arange(envs) * 1000 + ep,
                        steps=np.full(envs, st),
                        ranges=ranges,
                        robot=robot.copy(),
                        command=np.zeros((envs, 3), np.float32),
                        goal=np.zeros((envs, 2), np.float32),
                        obstacles=obs.copy(),
                        collision=np.zeros(envs, bool),
                        termination=np.where(st == episode_len - 1, 3, 0),
                        curriculum_level=(np.arange(envs) + ep) % 3,
                    )
                )
                if label and not (unlabelled_every and t % unlabelled_every == 0):
                    lab = labels_from_records(robot.astype(np.float64), obs.astype(np.float64), cfg)
                    w.write_labels(np.arange(envs), np.full(envs, time_ns), meta, lab)
    # Each shard's group, as the collector contract has it: chain c holds [c*L, (c+1)*L).
    groups = {shard_name(s): f"chain{s // chain_shards}" for s in range(shards)}
    write_manifest(folder, generator=gen, groups=groups if chain_shards > 1 else None)
    return folder
