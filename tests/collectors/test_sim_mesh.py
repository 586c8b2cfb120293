"""Mesh obstacles in the sim: LiDAR against trimesh.ray, rows and footprints, recipe errors,
labels, and a killed office_mesh collection that resumes byte-identically."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("shapely")

from sim_helpers import kill_at_first_checkpoint, shard_digests, write_recipe  # noqa: E402

from vopdata.collectors.sim.collect import CollectConfig, collect  # noqa: E402
from vopdata.collectors.sim.drivers import BasicDriver  # noqa: E402
from vopdata.collectors.sim.env import SimEnvs  # noqa: E402
from vopdata.collectors.sim.scenario import group_footprint, load_scenario  # noqa: E402
from vopdata.errors import ScenarioError  # noqa: E402
from vopdata.io import load_samples  # noqa: E402
from vopdata.labels import LabelConfig, labels_from_records  # noqa: E402
from vopdata.labels.shapes import check_polygons  # noqa: E402
from vopdata.meshes import builtin_mesh  # noqa: E402
from vopdata.meshes.footprint import placed  # noqa: E402
from vopdata.schema import (  # noqa: E402
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_VISIBLE,
    OBS_X,
    ObstacleKind,
)


def _quiet(sc):
    return dataclasses.replace(
        sc, lidar=dataclasses.replace(sc.lidar, noise_sigma=0.0, dropout=0.0)
    )


def _world_meshes(env, e):
    """The env's mesh obstacles as one trimesh scene mesh, world frame, from the slot poses."""
    sc, lay, f = env.sc, env.arena.layout, env.obstacles
    parts = []
    for s in np.flatnonzero(lay.is_mesh & f.present[e]):
        g = sc.obstacles[lay.group[s]]
        m = placed(builtin_mesh(g.mesh), g.scale, g.roll, g.pitch)
        t = trimesh.transformations.rotation_matrix(f.yaw[e, s], [0, 0, 1])
        t[:2, 3] = f.pos[e, s]
        m.apply_transform(t)
        parts.append(m)
    return trimesh.util.concatenate(parts)


def test_lidar_on_meshes_matches_trimesh_ray_within_1cm():
    sc = _quiet(load_scenario("office_mesh"))
    env = SimEnvs(sc, 2, 5, BasicDriver(2, sc.dt))
    env.start()
    mesh_geoms = set(env.arena.slot_geom[env.arena.layout.is_mesh].tolist())
    checked = 0
    for t in range(40):
        b = env.step()
        if t % 10:
            continue
        robot = env.current_robot
        dist, gid = env.lidar.cast(env.batch, robot[:, 0], robot[:, 1], robot[:, 2])
        for e in range(2):
            world = _world_meshes(env, e)
            ang = robot[e, 2] + np.linspace(-np.pi, np.pi, sc.lidar.beams, endpoint=False)
            dirs = np.c_[np.cos(ang), np.sin(ang), np.zeros_like(ang)]
            origin = np.array([robot[e, 0], robot[e, 1], sc.lidar.mount_height])
            rays = trimesh.ray.ray_triangle.RayMeshIntersector(world)
            loc, ray, _ = rays.intersects_location(np.repeat(origin[None], len(dirs), 0), dirs)
            ref = np.full(len(dirs), np.inf)
            np.minimum.at(ref, ray, np.linalg.norm(loc - origin, axis=1))
            on_mesh = np.isin(gid[e], list(mesh_geoms))
            assert on_mesh.sum() > 20
            # Beams MuJoCo ends on a mesh: the same distance; no beam passes through a mesh.
            assert np.abs(dist[e, on_mesh] - ref[on_mesh]).max() < 0.01
            hit = dist[e] >= 0
            assert (ref[hit & ~on_mesh] > dist[e, hit & ~on_mesh] - 0.01).all()
            assert (ref[~hit] > sc.lidar.range_max).all()
            checked += int(on_mesh.sum())
        assert b.footprints is not None
    assert checked > 300


def test_mesh_rows_footprints_and_labels():
    sc = load_scenario("office_mesh")
    env = SimEnvs(sc, 3, 1, BasicDriver(3, sc.dt))
    env.start()
    for _ in range(30):
        b = env.step()
    poly = ~np.isnan(b.obstacles[..., OBS_X]) & (b.obstacles[..., OBS_KIND] == ObstacleKind.POLYGON)
    # 4 L-desks x 2 pieces, a U-counter x 3, 2 tables x 4 legs, 4 chairs, 2 shelves, 1 cart.
    assert (poly.sum(axis=1) == 8 + 3 + 8 + 4 + 2 + 1).all()
    check_polygons(b.footprints[poly][None])
    assert np.isnan(b.footprints[~poly]).all()
    labels = labels_from_records(b.robot, b.obstacles, LabelConfig(), footprints=b.footprints)
    assert np.isfinite(labels).all() and (labels[..., 1] < 4.5).mean() > 0.1
    # The cart moves and its row says so; a desk's pieces stand still.
    cart = int(np.flatnonzero([g.name == "cart" for g in sc.obstacles])[0])
    slot = int(np.flatnonzero(env.arena.layout.group == cart)[0])
    assert np.hypot(*b.obstacles[:, slot, 7:9].T).max() > 0.1


def test_mesh_pieces_share_their_object_and_its_visible_fraction():
    """Each mesh is one object (its pieces' OBS_OBJECT = its slot row's id) whose visible
    fraction, on every piece, is the beams that end on its mesh over the beams whose ray
    crosses the union of its pieces (shapely, the dense reference)."""
    from shapely.geometry import LineString, Point, Polygon
    from shapely.ops import unary_union

    sc = _quiet(load_scenario("office_mesh"))
    env = SimEnvs(sc, 2, 3, BasicDriver(2, sc.dt))
    env.start()
    lay, B = env.arena.layout, sc.lidar.beams
    checked, seen = 0, []
    for t in range(25):
        env.step()
        if t % 8:
            continue
        rows, fp, robot = env.current_obstacles, env.current_footprints, env.current_robot
        dist, gid = env.lidar.cast(env.batch, robot[:, 0], robot[:, 1], robot[:, 2])
        for e in range(2):
            r = rows[e]
            present = ~np.isnan(r[:, OBS_X])
            single = present & (r[:, OBS_KIND] != ObstacleKind.POLYGON)
            np.testing.assert_array_equal(r[single, OBS_OBJECT], r[single, OBS_ID])
            ang = robot[e, 2] + np.linspace(-np.pi, np.pi, B, endpoint=False)
            origin = robot[e, :2]
            for s in np.flatnonzero(lay.is_mesh & env.obstacles.present[e]):
                mine = present & (r[:, OBS_OBJECT] == s)
                assert mine.sum() == len(lay.pieces[s]) and mine[s]
                assert (r[mine, OBS_KIND] == ObstacleKind.POLYGON).all()
                frac = r[mine, OBS_VISIBLE]
                assert np.isfinite(frac).all() and (frac == frac[0]).all()
                shape = unary_union([Polygon(v[~np.isnan(v[:, 0])]) for v in fp[e, mine]])
                if shape.distance(Point(origin)) > sc.lidar.range_max:
                    assert frac[0] == 0.0
                    continue
                far = origin + 100.0 * np.c_[np.cos(ang), np.sin(ang)]
                span = sum(LineString([origin, p]).intersects(shape) for p in far)
                hits = ((gid[e] == env.arena.slot_geom[s]) & (dist[e] >= 0)
                        & (dist[e] <= sc.lidar.range_max)).sum()  # fmt: skip
                want = 0.0 if span == 0 else min(1.0, hits / span)
                assert abs(frac[0] - want) < 1e-9, (s, frac[0], want)  # the same beams
                seen.append(frac[0])
                checked += 1
    assert checked > 20 and 0.0 < np.median(seen) < 1.0  # neither all hidden nor all seen


def test_orca_avoids_a_static_mesh_as_its_objects_pieces():
    """ORCA's static obstacles for a mesh slot: the convex pieces of the rows naming that slot
    as their object, equal to the slot's body-frame pieces placed at its pose."""
    from vopdata.kinds import orca_polygons

    sc = load_scenario("office_mesh")
    env = SimEnvs(sc, 2, 4, BasicDriver(2, sc.dt))
    env.start()
    f, lay = env.obstacles, env.arena.layout
    motion = f.motion
    rows, fp = f.rows(), f.footprints()
    for e in range(2):
        polys = motion._static_polygons(f, e, rows, fp)
        want = [np.array([[x0, y0], [x1, y1]]) for x0, y0, x1, y1 in lay.walls]
        for k in np.flatnonzero(f.active[e] & ~lay.dynamic).tolist():
            if lay.is_mesh[k]:
                c, s_ = np.cos(f.yaw[e, k]), np.sin(f.yaw[e, k])
                rot = np.array([[c, -s_], [s_, c]])
                want += [f.pos[e, k] + v @ rot.T for v in lay.pieces[k]]
            else:
                want += orca_polygons(rows[e, k])
        assert len(polys) == len(want) and sum(lay.is_mesh & f.active[e]) >= 10
        for p, w in zip(polys, want, strict=True):
            np.testing.assert_allclose(p, w, atol=1e-12)


def test_mesh_heights_enter_the_lidar_rule_and_bad_meshes_are_named(tmp_path):
    desk = {"name": "desk", "shape": "mesh", "mesh": "l_desk", "dynamic": False, "max_count": 1,
            "count": "max"}  # fmt: skip
    path = write_recipe(tmp_path, obstacles=[desk], lidar={"mount_height": 0.8})
    with pytest.raises(ScenarioError, match=r"lidar.mount_height: 0.8 m is not below every"):
        load_scenario(path)
    bad = tmp_path / "bad.obj"
    bad.write_text("v 1 2\nf 1 2 3\n")
    path = write_recipe(tmp_path, obstacles=[{**desk, "mesh": "bad.obj"}])
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: obstacles[0].mesh: {bad}: malformed mesh")
    rug = tmp_path / "rug.stl"
    trimesh.creation.box(extents=(1.0, 1.0, 0.01)).export(rug)
    path = write_recipe(tmp_path, obstacles=[{**desk, "mesh": "rug.stl"}],
                        robot={"height_band": [0.05, 0.6]})  # fmt: skip
    with pytest.raises(
        ScenarioError, match=rf"obstacles\[0\].mesh: {rug}: no part of the mesh lies"
    ):
        load_scenario(path)
    path = write_recipe(tmp_path, obstacles=[{**desk, "radius": 0.3}])
    with pytest.raises(ScenarioError, match=r"obstacles\[0\].radius: is not for meshes"):
        load_scenario(path)


def test_band_and_scale_reach_the_footprint(tmp_path):
    table = {"name": "t", "shape": "mesh", "mesh": "table", "dynamic": False, "max_count": 1,
             "count": "max", "scale": [1.0, 1.0, 0.7]}  # fmt: skip
    sc = load_scenario(write_recipe(tmp_path, obstacles=[table], robot={"height_band": [0.0, 0.6]}))
    fp = group_footprint(sc.obstacles[0], sc.robot.height_band)
    assert len(fp.pieces) == 1 and fp.area == pytest.approx(1.2 * 0.8)  # the top, now at 0.5 m
    assert sc.obstacles[0].height == pytest.approx(0.525)


def test_office_mesh_collection_resumes_after_a_kill_byte_identically(tmp_path):
    args = dict(shards=3, envs=4, steps=60, chain_shards=3, warmup_steps=5)
    ref = tmp_path / "ref"
    collect(CollectConfig(scenario="office_mesh", out=str(ref), seed=3, label=True,
                          progress=False, **args))  # fmt: skip
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "vopdata.cli", "collect", "sim", "--scenario", "office_mesh",
           "--out", str(out), "--shards", "3", "--envs", "4", "--steps", "60", "--seed", "3",
           "--chain-shards", "3", "--warmup-steps", "5", "--quiet"]  # fmt: skip
    stderr = kill_at_first_checkpoint(cmd, out)
    assert (out / "shard-00000.mcap").is_file(), stderr
    assert not (out / "shard-00002.mcap").is_file()  # the kill interrupted the run
    res = collect(CollectConfig(scenario="office_mesh", out=str(out), seed=3, label=True,
                                progress=False, **args))  # fmt: skip
    assert 2 in res.written
    assert shard_digests(ref) == shard_digests(out)
    a = load_samples(out, cache=False)
    assert a.footprints is not None and len(a.labels) == 1
    assert np.isfinite(next(iter(a.labels.values()))).all()
    # The CLI's validate passes it, object ids included: 26 pieces in 14 objects (4 L-desks,
    # a U-counter, 2 tables, 4 chairs, 2 shelves, a cart).
    from vopdata.cli import main

    assert main(["validate", str(out)]) == 0
    ob = a.obstacles[0]
    poly = ob[:, OBS_KIND] == ObstacleKind.POLYGON
    assert poly.sum() == 26 and len(np.unique(ob[poly, OBS_OBJECT])) == 14


def test_ground_truth_wrapper_labels_mesh_scenes():
    pytest.importorskip("gymnasium")
    from vopdata.envs import NavEnv, VOPNetWrapper

    sc = load_scenario("office_mesh")
    cfg = LabelConfig(directions=72)
    env = VOPNetWrapper(NavEnv(sc), None, ground_truth=True, label_config=cfg)
    obs, _ = env.reset(seed=2)
    sim = env.unwrapped.sim
    for _ in range(3):
        lab = labels_from_records(sim.current_robot, sim.current_obstacles, cfg,
                                  sim.current_footprints)  # fmt: skip
        np.testing.assert_array_equal(obs[-2 * 72 :], lab.reshape(-1))
        obs, *_ = env.step(np.array([1.0, 0.0, 0.0]))
