"""POLYGON obstacles in the views: clearance, evaluation's context, outlines, stills, rerun."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import polygon_batches

from vopdata.evaluate.core import sample_context
from vopdata.io import ShardWriter, load_samples
from vopdata.kinds import KINDS, clearance
from vopdata.records import ScanGeometry
from vopdata.schema import OBS_KIND, OBS_SIZE_X, OBS_X, OBS_Y, OBSTACLE_FIELDS, ObstacleKind
from vopdata.viz import geometry as geo

cv2 = pytest.importorskip("cv2")


def _square_row(x, y, half):
    row = np.full(OBSTACLE_FIELDS, np.nan)
    row[[0, OBS_KIND, OBS_X, OBS_Y, 4, OBS_SIZE_X, 6, 7, 8, 9, 10]] = [
        1, ObstacleKind.POLYGON, x, y, 0.0, 2 * np.sqrt(2) * half, 0, 0, 0, 0, 1,
    ]  # fmt: skip
    verts = np.array([(x + half, y + half), (x - half, y + half), (x - half, y - half),
                      (x + half, y - half)])  # fmt: skip
    return row, verts


def test_polygon_clearance_exact_and_bounded_without_vertices():
    row, verts = _square_row(2.0, 0.0, 0.5)
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [3.5, 1.5]])
    ob = np.repeat(row[None, None], 4, 0)
    fp = np.repeat(verts[None, None], 4, 0)
    d = clearance(pts, ob, fp)[:, 0]
    np.testing.assert_allclose(d, [1.5, -0.5, 1.5, np.hypot(1.0, 1.0)])
    bound = clearance(pts, ob)[:, 0]  # the bounding circle: a lower bound
    assert (bound <= d + 1e-12).all() and bound[0] == pytest.approx(2.0 - np.sqrt(0.5))


def _shard(tmp_path):
    path = tmp_path / "p.mcap"
    with ShardWriter(path, scenario="poly", geometry=ScanGeometry(beams=16)) as w:
        for b in polygon_batches():
            w.write_step(b)
    return path


def test_evaluation_and_outlines_use_the_footprints(tmp_path):
    a = load_samples(_shard(tmp_path), history=1, cache=False)
    rows = np.arange(len(a))
    ctx = sample_context(a, rows, 0.35)
    want = clearance(a.robot[:, :2], a.obstacles, a.footprints)
    np.testing.assert_allclose(ctx["clearance"], np.nanmin(want, axis=1) - 0.35)
    shapes = geo.kind_shapes(a.obstacles, KINDS[ObstacleKind.POLYGON], a.footprints)
    strips, dyn, lens = shapes.strips, shapes.dynamic, shapes.lengths
    poly = (a.obstacles[..., OBS_KIND] == ObstacleKind.POLYGON) & ~np.isnan(a.obstacles[..., OBS_X])
    np.testing.assert_array_equal(lens, poly.sum(axis=1))
    assert strips.shape[1:] == (6, 2) and np.isfinite(strips).all()
    np.testing.assert_array_equal(strips[:, 0], strips[:, -1])  # closed
    assert dyn.any() and not dyn.all()  # the moving pentagon, the static triangle


def test_still_and_recording_draw_polygons(tmp_path):
    from vopdata.viz.episode import load_episode
    from vopdata.viz.record import record_episode
    from vopdata.viz.rerun_adapter import read_recording
    from vopdata.viz.stills import render_frame

    path = _shard(tmp_path)
    ep = load_episode(path, env=2)  # two polygons in every sample
    assert ep.footprints is not None
    img = render_frame(ep, 0)
    blank = render_frame(ep.__class__(**{**ep.__dict__, "footprints": None}), 0)
    assert (img != blank).any()  # the outlines are drawn
    out = tmp_path / "p.rrd"
    record_episode(ep, out)
    rec = read_recording(out)
    strips = rec.temporal["world/obstacles/polygons"].components["LineStrips2D:strips"]
    assert len(strips) == len(ep) and all(len(s) == 2 for s in strips)


def test_a_mesh_is_one_object_in_evaluation_and_the_viewer(tmp_path):
    """Env 2's two polygons are the pieces of object 40: one clearance, one velocity arrow,
    one label, the pieces drawn one after the other; the nearest distance is unchanged."""
    from synthetic import object_batches

    from vopdata.kinds import object_clearance
    from vopdata.schema import OBS_ID, OBS_OBJECT
    from vopdata.viz.episode import load_episode
    from vopdata.viz.record import record_episode
    from vopdata.viz.rerun_adapter import read_recording

    path = tmp_path / "o.mcap"
    with ShardWriter(path, scenario="poly", geometry=ScanGeometry(beams=16)) as w:
        for b in object_batches():
            w.write_step(b)
    a = load_samples(path, history=1, cache=False)
    env2 = np.flatnonzero(a.env == 2)
    ob, fp = a.obstacles[env2], a.footprints[env2]
    row = {int(i): m for m, i in enumerate(ob[0, :, OBS_ID]) if np.isfinite(i)}
    per_row = clearance(a.robot[env2, :2], ob, fp)
    per_obj = object_clearance(a.robot[env2, :2], ob, fp)
    np.testing.assert_allclose(per_obj[:, row[40]], np.minimum(per_row[:, row[40]],
                                                              per_row[:, row[41]]))  # fmt: skip
    assert np.isnan(per_obj[:, row[41]]).all()
    others = [m for i, m in row.items() if i not in (40, 41)]
    np.testing.assert_array_equal(per_obj[:, others], per_row[:, others])
    ctx = sample_context(a, np.arange(len(a)), 0.35)
    want = clearance(a.robot[:, :2], a.obstacles, a.footprints)
    np.testing.assert_allclose(ctx["clearance"], np.nanmin(want, axis=1) - 0.35)
    # The viewer: the two pieces in a row, labelled once; one arrow for the moving object.
    shapes = geo.kind_shapes(ob, KINDS[ObstacleKind.POLYGON], fp)
    assert shapes.lengths.tolist() == [2] * len(env2)
    assert shapes.labels.tolist() == ["object 40", ""] * len(env2)
    _, _, arrows = geo.obstacle_velocity_arrows(ob)
    alone = ob.copy()
    alone[..., OBS_OBJECT] = np.nan  # no objects: every row its own, one arrow per row
    _, _, arrows_by_row = geo.obstacle_velocity_arrows(alone)
    assert (arrows_by_row - arrows == 1).all()  # the second piece has no arrow of its own
    ep = load_episode(path, env=2)
    out = tmp_path / "o.rrd"
    record_episode(ep, out)
    rec = read_recording(out).temporal["world/obstacles/polygons"].components
    assert [list(x) for x in rec["LineStrips2D:labels"]] == [["object 40", ""]] * len(ep)
