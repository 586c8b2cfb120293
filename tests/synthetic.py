"""Tiny synthetic shards written through the real writer (import as ``from synthetic import ...``).

A plain module rather than conftest.py: several conftest.py files exist in the tree, and
``from conftest import`` would resolve to whichever pytest imported last.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from vopdata.io import GeneratorInfo, ShardWriter, shard_name, write_manifest
from vopdata.records import ScanGeometry, StepBatch
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_SIZE_X,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBSTACLE_FIELDS,
    ObstacleKind,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def synthetic_batch(rng, step: int, envs: int, beams: int, m: int, episode_len: int) -> StepBatch:
    """One plausible instant of ``envs`` envs: random scans, a few circles and one wall."""
    obs = np.full((envs, m, OBSTACLE_FIELDS), np.nan, np.float32)
    k = max(m - 1, 0)
    obs[:, :k, 0] = np.arange(k)
    obs[:, :k, 1] = ObstacleKind.CIRCLE
    obs[:, :k, 2:4] = rng.uniform(-4, 4, (envs, k, 2))
    obs[:, :k, 4] = 0.0
    obs[:, :k, 5:7] = 1.0
    obs[:, :k, 7:9] = rng.uniform(-1, 1, (envs, k, 2))
    obs[:, :k, 9] = 1
    obs[:, :k, 10] = 1.0
    obs[:, :k, OBS_OBJECT] = np.arange(k)  # one-piece obstacles: their own object
    if m:
        obs[:, m - 1] = [99, ObstacleKind.SEGMENT, 0.0, 2.5, 0.0, 10.0, 0.0, 0, 0, 0, 1.0, 99]
    return StepBatch(
        time_ns=step * 20_000_000,
        env_ids=np.arange(envs),
        episode_ids=np.arange(envs) * 1000 + step // episode_len,
        steps=np.full(envs, step % episode_len),
        ranges=rng.uniform(0.1, 10, (envs, beams)).astype(np.float32),
        robot=rng.normal(size=(envs, 6)).astype(np.float32),
        command=rng.normal(size=(envs, 3)).astype(np.float32),
        goal=rng.normal(size=(envs, 2)).astype(np.float32),
        obstacles=obs,
        collision=rng.random(envs) < 0.1,
        termination=np.where(step % episode_len == episode_len - 1, 3, 0),
        curriculum_level=np.full(envs, 2),
    )


def write_synthetic(folder: Path, *, shards=2, envs=3, steps=12, beams=36, m=4, seed=0,
                    episode_len=5) -> Path:  # fmt: skip
    rng = np.random.default_rng(seed)
    gen = GeneratorInfo(collector="synthetic", config={"envs": envs}, seed=seed)
    for s in range(shards):
        with ShardWriter(folder / shard_name(s), scenario="synthetic",
                         geometry=ScanGeometry(beams=beams), generator=gen) as w:  # fmt: skip
            for t in range(steps):
                w.write_step(synthetic_batch(rng, t, envs, beams, m, episode_len))
    write_manifest(folder, generator=gen)
    return folder


def polygon_batches(steps=6, envs=3, seed=2, beams=16):
    """Synthetic steps whose envs hold 0, 1 or 2 polygons (a triangle and a pentagon) besides
    the circles and the wall; the pentagon moves."""
    rng = np.random.default_rng(seed)
    tri = np.array([(1.5, 1.0), (2.5, 1.0), (2.0, 2.0)])
    pent = 0.4 * np.stack(
        [np.cos(np.arange(5) * 2 * np.pi / 5), np.sin(np.arange(5) * 2 * np.pi / 5)], 1
    )
    out = []
    for t in range(steps):
        b = synthetic_batch(rng, t, envs, beams, 6, episode_len=4)
        obs = b.obstacles.copy()  # (E, 6, F): rows 0-4 circles, 5 the wall
        fp = np.full(obs.shape[:2] + (5, 2), np.nan, np.float32)
        for e in range(envs):
            for j, (shape, v) in enumerate(((tri, (0.0, 0.0)), (pent, (0.5, -0.3)))):
                if j >= e:
                    continue
                row = 3 + j
                verts = shape + (0.0 if j == 0 else -1.0 + 0.02 * t)
                obs[e, row] = np.nan
                obs[e, row, [OBS_ID, OBS_KIND]] = [40 + j, ObstacleKind.POLYGON]
                obs[e, row, OBS_X : OBS_Y + 1] = verts.mean(0)
                obs[e, row, 4] = 0.0
                obs[e, row, OBS_SIZE_X] = 2.0
                obs[e, row, 6] = 2.0
                obs[e, row, OBS_VX : OBS_VY + 1] = v
                obs[e, row, 9:11] = [j, 1.0]
                fp[e, row, : len(verts)] = verts
        out.append(dataclasses.replace(b, obstacles=obs, footprints=fp))
    return out


def object_batches(beams=16):
    """:func:`polygon_batches` in which env 2's two polygons (ids 40, 41) are the pieces of one
    object, 40 (OBS_OBJECT), with the pentagon's velocity; the other polygons keep OBS_OBJECT NaN (the
    writer stores their own id)."""
    out = []
    for b in polygon_batches(beams=beams):
        obs = b.obstacles.copy()
        obs[2, 3:5, OBS_OBJECT] = 40
        obs[2, 3, [OBS_VX, OBS_VY, OBS_DYNAMIC]] = obs[2, 4, [OBS_VX, OBS_VY, OBS_DYNAMIC]]
        out.append(dataclasses.replace(b, obstacles=obs))
    return out
