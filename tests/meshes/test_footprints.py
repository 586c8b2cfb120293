"""Mesh footprints: analytic shapes, convex pieces, Box agreement, files, errors and the cache."""

from __future__ import annotations

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
shapely = pytest.importorskip("shapely")

from vopdata.errors import MeshError  # noqa: E402
from vopdata.labels import LabelConfig, Polygon, safe_velocity_regions  # noqa: E402
from vopdata.labels.shapes import check_polygons  # noqa: E402
from vopdata.meshes import (  # noqa: E402
    BUILTIN,
    builtin_mesh,
    footprint,
    mesh_footprint,
    place_pieces,
)
from vopdata.meshes.footprint import clear_cache  # noqa: E402
from vopdata.meshes.furniture import L_DESK_OUTLINE  # noqa: E402

BAND = {"z_lo": 0.0, "z_hi": 0.6}


def _union(pieces):
    return shapely.union_all([shapely.Polygon(p) for p in pieces])


def _check_pieces(pieces):
    """Every piece is a valid label polygon, and the pieces do not overlap."""
    for p in pieces:
        check_polygons(p[None, None])
    total = sum(shapely.Polygon(p).area for p in pieces)
    assert total == pytest.approx(_union(pieces).area, rel=1e-9, abs=1e-12)


def test_l_desk_within_a_millimetre_of_its_analytic_shape():
    fp = footprint(builtin_mesh("l_desk"), **BAND)
    want = shapely.Polygon(L_DESK_OUTLINE)
    got = _union(fp.pieces)
    assert got.hausdorff_distance(want) <= 1e-3
    assert got.symmetric_difference(want).area <= 1e-3 * want.length
    assert len(fp.pieces) == 2  # an L is two convex pieces
    _check_pieces(fp.pieces)


def test_u_counter_and_ring_come_out_right():
    u = footprint(builtin_mesh("u_counter"), **BAND)
    want = shapely.union_all(
        [
            shapely.box(-1.0, -0.6, 1.0, -0.1),
            shapely.box(-1, -0.6, -0.5, 0.6),
            shapely.box(0.5, -0.6, 1, 0.6),
        ]
    )
    assert _union(u.pieces).symmetric_difference(want).area < 1e-6 and len(u.pieces) == 3
    _check_pieces(u.pieces)
    ring = trimesh.creation.annulus(r_min=0.3, r_max=0.5, height=0.8, sections=24)
    fp = footprint(ring, **BAND)
    got = _union(fp.pieces)
    # The 24-gon annulus: outer minus inner polygon area, and the hole stays empty.
    poly_area = 0.5 * 24 * np.sin(2 * np.pi / 24) * (0.5**2 - 0.3**2)
    assert got.area == pytest.approx(poly_area, rel=1e-6)
    assert not got.contains(shapely.Point(0, 0)) and got.contains(shapely.Point(0.4, 0))
    assert len(got.interiors if got.geom_type == "Polygon" else []) == 1
    _check_pieces(fp.pieces)


def test_height_band_cuts_the_mesh():
    table = footprint(builtin_mesh("table"), **BAND)
    assert len(table.pieces) == 4 and table.area == pytest.approx(4 * 0.05**2)  # only its legs
    high = footprint(builtin_mesh("table"), z_lo=0.0, z_hi=0.8)  # now the top counts
    assert len(high.pieces) == 1 and high.area == pytest.approx(1.2 * 0.8)
    assert table.height == pytest.approx(0.75)
    for name in BUILTIN:
        _check_pieces(footprint(builtin_mesh(name), **BAND).pieces)


def test_roll_pitch_and_scale():
    slab = trimesh.creation.box(extents=(1.0, 0.6, 0.2))
    fp = footprint(slab, **BAND, roll=np.pi / 2)  # y and z swap: 1.0 x 0.2, 0.6 tall
    lo, hi = np.min(np.concatenate(fp.pieces), 0), np.max(np.concatenate(fp.pieces), 0)
    np.testing.assert_allclose(hi - lo, [1.0, 0.2], atol=1e-9)
    assert fp.height == pytest.approx(0.6)
    fp = footprint(slab, **BAND, pitch=np.pi / 2, scale=2.0)  # x and z swap, doubled
    lo, hi = np.min(np.concatenate(fp.pieces), 0), np.max(np.concatenate(fp.pieces), 0)
    np.testing.assert_allclose(hi - lo, [0.4, 1.2], atol=1e-9)


@pytest.mark.parametrize("moving", [False, True])
def test_a_trimesh_box_gives_box_labels(moving):
    """The box's footprint as Polygon pieces, placed with a yaw, labels like the Box itself."""
    extents, yaw, x, y = (1.1, 0.5, 0.9), 0.7, 2.0, -0.4
    fp = footprint(trimesh.creation.box(extents=extents), **BAND)
    assert len(fp.pieces) == 1
    v = (0.4, -0.9) if moving else (0.0, 0.0)
    (world,) = place_pieces(fp.pieces, x, y, yaw)
    rng = np.random.default_rng(0)
    robots = np.c_[rng.uniform(-1.0, 1.0, (200, 2)), rng.uniform(-np.pi, np.pi, 200)]
    cfg = LabelConfig()
    box = np.array([[[x, y, yaw, extents[0], extents[1], *v]]] * 200)
    want = safe_velocity_regions(robots, boxes=box, config=cfg)
    got = safe_velocity_regions(
        robots, config=cfg, polygons=np.repeat(world[None, None], 200, 0),
        polygon_velocities=np.array([[v]] * 200),
    )  # fmt: skip
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert (want[..., 1] < cfg.v_max).mean() > 0.1
    Polygon(world, *v)  # a valid scalar-API polygon too


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb"])
def test_mesh_files_of_every_format(tmp_path, suffix):
    path = tmp_path / f"desk{suffix}"
    builtin_mesh("l_desk").export(path)
    fp = mesh_footprint(path, **BAND)
    assert _union(fp.pieces).symmetric_difference(shapely.Polygon(L_DESK_OUTLINE)).area < 1e-6


def test_cache_per_mesh_scale_roll_pitch(tmp_path):
    clear_cache()
    a = mesh_footprint("chair", **BAND)
    assert mesh_footprint("chair", **BAND) is a
    assert mesh_footprint("chair", **BAND, scale=1.5) is not a
    assert mesh_footprint("chair", **BAND, roll=0.1) is not a
    path = tmp_path / "c.stl"
    builtin_mesh("chair").export(path)
    b = mesh_footprint(path, **BAND)
    assert mesh_footprint(path, **BAND) is b
    builtin_mesh("shelf").export(path)  # new contents, new footprint
    assert mesh_footprint(path, **BAND).area == pytest.approx(0.9 * 0.35)


@pytest.mark.parametrize(
    ("name", "data", "message"),
    [
        ("bad.obj", b"v 1 2\nf 1 2 3\n", r"bad.obj: malformed mesh file \(.*\); re-export it"),
        ("bad.stl", b"garbage\x00\x01", r"bad.stl: malformed mesh file \(no triangles in it\)"),
        ("bad.glb", b"glTF....", r"bad.glb: malformed mesh file"),
        ("model.txt", b"", r"model.txt: not a mesh file this vopdata reads"),
    ],
)
def test_malformed_mesh_file_is_one_line(tmp_path, name, data, message):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(MeshError, match=message) as err:
        mesh_footprint(path, **BAND)
    assert "\n" not in str(err.value)


def test_mesh_with_nothing_in_the_band_is_one_line(tmp_path):
    path = tmp_path / "rug.stl"
    trimesh.creation.box(extents=(2.0, 1.0, 0.01)).export(path)
    with pytest.raises(MeshError) as err:
        mesh_footprint(path, z_lo=0.05, z_hi=0.6)
    assert str(err.value) == (
        f"{path}: no part of the mesh lies in the robot's height band [0.05, 0.6] m (it spans 0 "
        "to 0.01 m once on the floor); check its scale and units, or leave it out"
    )
    with pytest.raises(MeshError, match=r"'sofa' is neither a built-in"):
        mesh_footprint("sofa", **BAND)
