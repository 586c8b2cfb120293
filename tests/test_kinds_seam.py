"""Kinds are one seam: a kind registered in ``vopdata.kinds.KINDS`` reaches every consumer.

A fake kind is registered (``monkeypatch`` restores the table after each test) and run through
each consumer outside the label kernel: the row checks, clearance and bounding radius, the
viewer's layers and styles, the stills, the velocity-obstacle outlines and the ORCA crowd's
static obstacles. Each one either handles it (from its ``KindInfo`` alone) or refuses it in one
line naming it; a code that is not in the table is refused everywhere.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from synthetic import polygon_batches

from vopdata import kinds
from vopdata.collectors.sim.motion import OrcaMotion
from vopdata.errors import ConfigError, VopdataError
from vopdata.io import ShardWriter
from vopdata.kinds import KINDS, KindInfo
from vopdata.records import ScanGeometry
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_SIZE_X,
    OBS_X,
    OBS_Y,
    OBS_YAW,
    OBSTACLE_FIELDS,
    ObstacleKind,
)
from vopdata.viz import geometry as geo

FAKE = 9  # a code no real kind uses
SIDES = 6


def _hexagon_outline(ob, verts=None):
    """(K, 7, 2) closed hexagons of circumradius size_x / 2 about x, y."""
    a = np.linspace(0.0, 2.0 * np.pi, SIDES + 1)[None, :]
    r = 0.5 * ob[:, OBS_SIZE_X, None]
    return np.stack([ob[:, OBS_X, None] + r * np.cos(a), ob[:, OBS_Y, None] + r * np.sin(a)], -1)


def _bare(**kw) -> KindInfo:
    """A hexagon kind with only what every kind must have (columns, distance, radius)."""
    base = kinds.KINDS[ObstacleKind.CIRCLE]
    fields = dict(kind=FAKE, name="hexagon", uses=base.uses, sizes=base.sizes,
                  shape="a hexagon", distance=lambda p, ob, v=None: np.full(ob.shape[:-1], 7.0),
                  radius=lambda ob: 0.5 * ob[..., OBS_SIZE_X])  # fmt: skip
    return KindInfo(**{**fields, **kw})


FULL = dict(outline=_hexagon_outline, draw="outline", layer="world/obstacles/hexagons", vo=True,
            orca=lambda row, pieces=None: [_hexagon_outline(row[None])[0, :SIDES]])  # fmt: skip


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """An episode of circles, a wall and two polygons (env 2 of the polygon batches)."""
    from vopdata.viz.episode import load_episode

    path = tmp_path_factory.mktemp("seam") / "p.mcap"
    with ShardWriter(path, scenario="poly", geometry=ScanGeometry(beams=16)) as w:
        for b in polygon_batches():
            w.write_step(b)
    return load_episode(path, env=2)


def _with_code(ep, code):
    """The episode with its first circle row recoded as ``code``, everything else as it was."""
    ob = ep.obstacles.copy()
    first = int(np.flatnonzero(ob[0, :, OBS_KIND] == ObstacleKind.CIRCLE)[0])
    ob[:, first, OBS_KIND] = code
    ob[:, first, OBS_DYNAMIC] = 0.0
    return dataclasses.replace(ep, obstacles=ob), first


def _one_line(exc: pytest.ExceptionInfo, *words: str) -> None:
    msg = str(exc.value)
    assert isinstance(exc.value, VopdataError) and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


def _orca_field(code):
    """The smallest field OrcaMotion reads its static obstacles from: one static slot."""
    row = np.full((1, 1, OBSTACLE_FIELDS), np.nan)
    row[0, 0, [OBS_ID, OBS_OBJECT, OBS_KIND, OBS_X, OBS_Y, OBS_YAW, OBS_SIZE_X]] = [
        0, 0, code, 1.0, 2.0, 0.0, 1.0,
    ]  # fmt: skip
    layout = SimpleNamespace(walls=np.array([[-5.0, 0.0, 5.0, 0.0]]), dynamic=np.array([False]))
    field = SimpleNamespace(active=np.array([[True]]))
    motion = OrcaMotion.__new__(OrcaMotion)  # no scenario needed to read static obstacles
    motion.layout = layout
    return motion, field, row


def test_a_fully_registered_kind_reaches_every_consumer(episode, monkeypatch):
    from vopdata.viz.record import build_layers, static_entities
    from vopdata.viz.stills import render_frame

    ep, j = _with_code(episode, FAKE)
    blank = render_frame(dataclasses.replace(ep, obstacles=np.delete(ep.obstacles, j, 1),
                                             footprints=np.delete(ep.footprints, j, 1)), 0)  # fmt: skip
    monkeypatch.setitem(kinds.KINDS, FAKE, _bare(**FULL))
    kinds.check_rows(ep.obstacles)  # the row checks know it
    np.testing.assert_array_equal(kinds.clearance(ep.robot[:, :2], ep.obstacles)[:, j], 7.0)
    np.testing.assert_array_equal(
        kinds.bounding_radius(ep.obstacles)[:, j], 0.5 * ep.obstacles[:, j, OBS_SIZE_X]
    )
    # The viewer: its own layer, with the style of an outline kind, one hexagon per sample.
    layers = {ly.entity: ly for ly in build_layers(ep, vo=True)}
    hexes = layers["world/obstacles/hexagons"]
    assert hexes.lengths.tolist() == [1] * len(ep) and hexes.fields["strips"].shape[1:] == (7, 2)
    assert "world/obstacles/hexagons" in dict(static_entities(ep, set(layers)))
    # Its VO outline is drawn (vo=True): one more cone per sample than without it.
    with_vo = geo.vo_outlines(ep.robot, ep.obstacles, 0.3, 2.0, 5.0)[1]
    monkeypatch.setitem(kinds.KINDS, FAKE, _bare(**{**FULL, "vo": False}))
    without = geo.vo_outlines(ep.robot, ep.obstacles, 0.3, 2.0, 5.0)[1]
    assert (with_vo - without).tolist() == [1] * len(ep)
    # The stills draw it: the frame differs from the same frame without the row.
    assert (render_frame(ep, 0) != blank).any()
    # ORCA: a static slot of the kind becomes its polygon, after the arena's wall.
    motion, field, row = _orca_field(FAKE)
    polys = motion._static_polygons(field, 0, row)
    assert [p.shape for p in polys] == [(2, 2), (SIDES, 2)]
    np.testing.assert_allclose(np.linalg.norm(polys[1] - [1.0, 2.0], axis=1), 0.5)


def test_a_bare_kind_is_checked_and_measured_but_refused_where_it_lacks_a_part(
    episode, monkeypatch
):
    from vopdata.viz.record import build_layers
    from vopdata.viz.stills import render_frame

    ep, j = _with_code(episode, FAKE)
    monkeypatch.setitem(kinds.KINDS, FAKE, _bare())
    kinds.check_rows(ep.obstacles)
    assert np.isfinite(kinds.clearance(ep.robot[:, :2], ep.obstacles)[:, j]).all()
    geo.vo_outlines(ep.robot, ep.obstacles, 0.3, 2.0, 5.0)  # vo=False: skipped, as walls are
    for call in (lambda: build_layers(ep), lambda: render_frame(ep, 0),
                 lambda: geo.obstacle_shapes(ep.obstacles, ep.footprints)):  # fmt: skip
        with pytest.raises(ConfigError) as err:
            call()
        _one_line(err, "the viewer", "kind 9 (hexagon)", "KindInfo.draw")
    with pytest.raises(ConfigError) as err:
        kinds.outlines(ep.obstacles[0, j : j + 1], FAKE)
    _one_line(err, "kind 9 (hexagon)", "KindInfo.outline")
    motion, field, row = _orca_field(FAKE)
    with pytest.raises(ConfigError) as err:
        motion._static_polygons(field, 0, row)
    _one_line(err, "ORCA obstacles", "kind 9 (hexagon)", "KindInfo.orca")
    # A drawn kind must say where and how: refused when the entry is made, not when drawn.
    with pytest.raises(ConfigError, match="a drawn kind needs a layer and an outline"):
        _bare(draw="outline")


def test_an_unregistered_code_is_refused_by_every_consumer(episode):
    from vopdata.viz.record import build_layers
    from vopdata.viz.stills import render_frame

    assert FAKE not in KINDS  # the earlier tests' registrations were undone
    ep, j = _with_code(episode, FAKE)
    with pytest.raises(ConfigError) as err:
        kinds.check_rows(ep.obstacles)
    _one_line(err, "unknown kind 9", "known: 0 circle, 1 box, 2 segment, 3 polygon")
    motion, field, row = _orca_field(FAKE)
    calls = {
        "the viewer": lambda: build_layers(ep),
        "the viewer ": lambda: render_frame(ep, 0),
        "velocity obstacles": lambda: geo.vo_outlines(ep.robot, ep.obstacles, 0.3, 2.0, 5.0),
        "outlines": lambda: kinds.outlines(ep.obstacles[0, j : j + 1], FAKE),
        "ORCA obstacles": lambda: motion._static_polygons(field, 0, row),
    }
    for where, call in calls.items():
        with pytest.raises(ConfigError) as err:
            call()
        _one_line(err, where.strip(), "unknown obstacle kind 9", "known: 0 circle")
