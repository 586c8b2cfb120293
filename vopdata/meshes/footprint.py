"""A mesh's footprint in the robot's height band and its convex pieces.

The footprint is the floor-plane shadow of the part of the mesh with z in [z_lo, z_hi]: what a
robot of that height can touch. The mesh is first scaled, then rolled (about x) and pitched
(about y), then set on the floor (its lowest point at z = 0). Its yaw only turns the footprint,
so footprints are computed per (mesh, scale, roll, pitch, band) and cached.

Computation: the projection of a solid's part in the band is the projection of that part's
boundary, which is the mesh surface cut to the band (trimesh's plane slicing) plus the two caps
where the band's planes cut the solid (trimesh sections at z_lo and z_hi, their polygons with
holes). The projected triangles and caps are unioned with shapely. Vertical faces project to
nothing and are skipped.

Convex pieces: a convex polygon is one piece; any other (concave, or with holes) is triangulated
(shapely's constrained Delaunay triangulation) and the triangles merged greedily across their
shared edges while the merge stays convex (Hertel-Mehlhorn), longest shared edge first. The
pieces' union is the footprint, and along any direction the safe interval of a union of static
pieces is the intersection of the pieces' intervals, so labels over the pieces are exact.

Frames and units: the mesh's own frame, metres, z up; pieces are (k, 2) counter-clockwise
vertex arrays in that frame (after roll, pitch and scale), before the obstacle's yaw and x, y.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vopdata.errors import MeshError

__all__ = [
    "Footprint",
    "MESH_SUFFIXES",
    "convex_pieces",
    "footprint",
    "load_mesh",
    "mesh_footprint",
    "place_pieces",
]

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb")
# Footprint vertices closer than this to the line through their neighbours are dropped (m).
_SIMPLIFY = 1e-6
# A projected triangle smaller than this (m^2) is a vertical face seen edge-on.
_MIN_AREA = 1e-12


@dataclass(frozen=True)
class Footprint:
    """A mesh's footprint in one height band.

    Attributes:
        pieces: convex pieces, each a (k, 2) float64 counter-clockwise vertex array, mesh frame.
        area: the footprint's area (m^2).
        height: the placed mesh's top above the floor (m).
        radius: the largest distance of a footprint vertex from the mesh frame's origin (m).
    """

    pieces: tuple[np.ndarray, ...]
    area: float
    height: float
    radius: float


def _trimesh():
    try:
        import trimesh
    except ImportError:  # pragma: no cover - the extra is missing
        raise MeshError(
            "mesh obstacles need trimesh and shapely: pip install 'vopdata[mesh]'"
        ) from None
    return trimesh


def load_mesh(path: str | Path):
    """Reads an OBJ, STL, PLY or GLB file into one ``trimesh.Trimesh`` (a scene is merged).

    Raises:
        MeshError: one line naming the file: missing, of another format, unreadable or empty.
    """
    trimesh = _trimesh()
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(
            f"{path}: not a mesh file this vopdata reads (use {', '.join(MESH_SUFFIXES)})"
        )
    if not path.is_file():
        raise MeshError(f"{path}: no such mesh file")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds on bad bytes
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshError(f"{path}: malformed mesh file ({reason}); re-export it") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{path}: malformed mesh file (no triangles in it); re-export it")
    if not np.isfinite(loaded.vertices).all():
        raise MeshError(f"{path}: malformed mesh file (NaN or inf vertices); re-export it")
    return loaded


def placed(mesh, scale=1.0, roll: float = 0.0, pitch: float = 0.0):
    """A copy of ``mesh`` scaled, rolled (about x), pitched (about y) and set on the floor."""
    trimesh = _trimesh()
    m = mesh.copy()
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,))
    m.apply_transform(np.diag([s[0], s[1], s[2], 1.0]))
    rot = trimesh.transformations.euler_matrix(roll, pitch, 0.0, axes="sxyz")  # x, then y
    m.apply_transform(rot)
    m.apply_translation([0.0, 0.0, -m.bounds[0, 2]])
    return m


def _band_region(m, z_lo: float, z_hi: float):
    """The shapely region that the part of ``m`` with z in [z_lo, z_hi] covers, seen from above."""
    import shapely

    trimesh = _trimesh()
    top = float(m.bounds[1, 2])
    lo, hi = max(z_lo, 0.0), min(z_hi, top)
    if lo > hi:
        return shapely.Polygon()
    parts = []
    cut = m
    if lo > 0.0:
        cut = trimesh.intersections.slice_mesh_plane(cut, [0, 0, 1.0], [0, 0, lo], cap=False)
    if hi < top and len(cut.faces):
        cut = trimesh.intersections.slice_mesh_plane(cut, [0, 0, -1.0], [0, 0, hi], cap=False)
    if len(cut.faces):
        tri = cut.triangles[:, :, :2]  # (n, 3, 2) projected
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        parts.extend(shapely.polygons(tri[area > _MIN_AREA]))
    # The caps, taken just inside the band so that a face lying in a band plane does not make
    # the section degenerate; what lies in that sliver is covered by the projected faces.
    eps = 1e-7 * max(1.0, top)
    for z in (lo + eps, hi - eps):
        if 0.0 < z < top:
            parts.extend(_cap(m, z))
    if not parts:
        return shapely.Polygon()
    region = shapely.union_all(parts).buffer(0)
    return region.simplify(_SIMPLIFY, preserve_topology=True)


def _cap(m, z: float) -> list:
    """The polygons where the plane at height z cuts the solid bounded by ``m``.

    Each cut segment is oriented with the solid on its left (along z x the face's outward
    normal); the noded segments' faces are kept where their winding number is positive. This
    holds for holes (a ring) and for overlapping closed parts (the built-in furniture) alike.
    """
    import shapely

    trimesh = _trimesh()
    segs, faces = trimesh.intersections.mesh_plane(m, [0, 0, 1.0], [0, 0, z], return_faces=True)
    if len(segs) == 0:
        return []
    a, b = segs[:, 0, :2].copy(), segs[:, 1, :2].copy()  # (S, 2)
    n = m.face_normals[faces]  # (S, 3) outward
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)  # z x n, in the plane
    flip = np.einsum("ij,ij->i", b - a, t) < 0.0
    a[flip], b[flip] = b[flip], a[flip].copy()
    noded = shapely.union_all(shapely.linestrings(np.stack([a, b], axis=1)))
    cells = list(shapely.polygonize(list(getattr(noded, "geoms", [noded]))).geoms)
    if not cells:
        return []
    pts = np.array([c.point_on_surface().coords[0] for c in cells])  # (P, 2)
    da = a[None] - pts[:, None]  # (P, S, 2)
    db = b[None] - pts[:, None]
    ang = np.arctan2(
        da[..., 0] * db[..., 1] - da[..., 1] * db[..., 0], np.einsum("psi,psi->ps", da, db)
    )
    winding = ang.sum(axis=1) / (2.0 * np.pi)  # (P,)
    return [c for c, w in zip(cells, winding, strict=True) if w > 0.5]


def _is_convex_ccw(v: np.ndarray, tol: float) -> bool:
    e = np.roll(v, -1, axis=0) - v
    turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool((turn >= -tol).all())


def _drop_collinear(v: np.ndarray, tol: float) -> np.ndarray:
    """Removes vertices where the outline goes straight on (or doubles back onto itself)."""
    changed = True
    while changed and len(v) > 3:
        changed = False
        e_in = v - np.roll(v, 1, axis=0)
        e_out = np.roll(v, -1, axis=0) - v
        turn = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
        scale = np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1)
        straight = np.abs(turn) <= tol * np.maximum(scale, 1e-300)
        straight |= scale == 0.0
        if straight.any():
            v = np.delete(v, int(np.argmax(straight)), axis=0)
            changed = True
    return v


def _ccw(coords) -> np.ndarray:
    v = np.asarray(coords, dtype=np.float64)[:-1, :2]  # shapely rings repeat the first point
    area2 = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    return v if area2 > 0 else v[::-1]


def _merge(a: tuple, b: tuple, i: int, j: int) -> tuple:
    """Polygon a (its edge i: a[i] -> a[i+1]) glued to b along b's edge j (the same, reversed)."""
    na, nb = len(a), len(b)
    out = [a[(i + 1 + t) % na] for t in range(na)]  # a from a[i+1] round to a[i]
    out += [b[(j + 2 + t) % nb] for t in range(nb - 2)]  # b without the shared edge's ends
    return tuple(out)


def _hertel_mehlhorn(triangles: list[tuple], tol: float) -> list[tuple]:
    """Greedy convex merging of a triangulation (vertex tuples, ccw), longest shared edge first."""
    pieces = dict(enumerate(triangles))
    while True:
        edges: dict[tuple, tuple[int, int]] = {}
        best = None
        for pid, poly in pieces.items():
            n = len(poly)
            for i in range(n):
                a, b = poly[i], poly[(i + 1) % n]
                other = edges.get((b, a))
                if other is not None:
                    length = math.dist(a, b)
                    if best is None or length > best[0]:
                        merged = _merge(poly, pieces[other[0]], i, other[1])
                        if _is_convex_ccw(np.asarray(merged), tol):
                            best = (length, pid, other[0], merged)
                edges[(a, b)] = (pid, i)
        if best is None:
            return list(pieces.values())
        _, p, q, merged = best
        del pieces[p], pieces[q]
        pieces[min(p, q)] = merged


def convex_pieces(region) -> list[np.ndarray]:
    """Convex pieces whose union is the shapely ``region`` (polygons, holes allowed).

    Returns:
        (k, 2) float64 counter-clockwise vertex arrays, collinear vertices removed.
    """
    import shapely

    out = []
    polys = list(getattr(region, "geoms", [region]))
    for poly in polys:
        if poly.is_empty or poly.geom_type != "Polygon" or poly.area <= _MIN_AREA:
            continue
        size = math.sqrt(poly.area)
        tol = 1e-9 * size * size
        ring = _drop_collinear(_ccw(poly.exterior.coords), 1e-9)
        if not poly.interiors and _is_convex_ccw(ring, tol):
            out.append(ring)
            continue
        tris = shapely.constrained_delaunay_triangles(poly)
        triangles = []
        for t in getattr(tris, "geoms", []):
            v = _ccw(t.exterior.coords)
            triangles.append(tuple(map(tuple, v.tolist())))
        for piece in _hertel_mehlhorn(triangles, tol):
            out.append(_drop_collinear(np.asarray(piece, dtype=np.float64), 1e-9))
    return out


def footprint(mesh, *, z_lo: float, z_hi: float, scale=1.0, roll: float = 0.0,
              pitch: float = 0.0, name: str = "mesh") -> Footprint:  # fmt: skip
    """The footprint of ``mesh`` (a ``trimesh.Trimesh``) in the band [z_lo, z_hi], uncached.

    Raises:
        MeshError: one line naming ``name`` when no part of the mesh lies in the band.
    """
    if not z_hi > z_lo:
        raise MeshError(f"{name}: height band [{z_lo}, {z_hi}] is empty; need z_hi > z_lo")
    m = placed(mesh, scale, roll, pitch)
    region = _band_region(m, float(z_lo), float(z_hi))
    pieces = convex_pieces(region)
    if not pieces:
        raise MeshError(
            f"{name}: no part of the mesh lies in the robot's height band [{z_lo:g}, {z_hi:g}] m "
            f"(it spans 0 to {float(m.bounds[1, 2]):g} m once on the floor); check its scale and "
            "units, or leave it out"
        )
    radius = max(float(np.hypot(p[:, 0], p[:, 1]).max()) for p in pieces)
    return Footprint(tuple(pieces), float(region.area), float(m.bounds[1, 2]), radius)


_CACHE: dict[tuple, Footprint] = {}


def _source_key(source: str | Path) -> tuple[str, str]:
    from vopdata.meshes.furniture import BUILTIN

    if isinstance(source, str) and source in BUILTIN:
        return ("builtin", source)
    path = Path(source)
    if not path.is_file():
        return ("path", str(path))  # load_mesh names the missing file
    return ("file", hashlib.sha256(path.read_bytes()).hexdigest())


def mesh_footprint(source: str | Path, *, z_lo: float, z_hi: float, scale=1.0,
                   roll: float = 0.0, pitch: float = 0.0) -> Footprint:  # fmt: skip
    """The footprint of a built-in furniture name or a mesh file, cached per (mesh contents,
    scale, roll, pitch, band) for the life of the process. A yaw only turns it:
    :func:`place_pieces`.
    """
    from vopdata.meshes.furniture import BUILTIN, builtin_mesh

    s = tuple(np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)).tolist())
    key = (_source_key(source), s, float(roll), float(pitch), float(z_lo), float(z_hi))
    hit = _CACHE.get(key)
    if hit is None:
        # A bare name (no suffix) means a built-in; builtin_mesh names the known ones.
        by_name = isinstance(source, str) and (source in BUILTIN or not Path(source).suffix)
        mesh = builtin_mesh(str(source)) if by_name else load_mesh(source)  # by_name: a str
        hit = _CACHE[key] = footprint(
            mesh, z_lo=z_lo, z_hi=z_hi, scale=s, roll=roll, pitch=pitch, name=str(source)
        )
    return hit


def clear_cache() -> None:
    """Empties the in-process footprint cache (the bench's cold timings use it)."""
    _CACHE.clear()


def place_pieces(pieces, x: float, y: float, yaw: float) -> list[np.ndarray]:
    """Mesh-frame pieces turned by ``yaw`` and moved to (x, y): world-frame (k, 2) arrays."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot = R(yaw) p
    return [p @ rot + np.array([x, y]) for p in pieces]
