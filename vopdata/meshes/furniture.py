"""Built-in furniture meshes, generated from trimesh primitives (nothing is downloaded).

Each is a ``trimesh.Trimesh`` in metres, z up, standing on z = 0, its floor-plane bounding box
centred on the origin. Several are unions of overlapping closed parts (not one watertight
shell); footprints and MuJoCo's ray casts treat them as solids all the same.

=========  =====================================  ==============================================
name       size (x, y, height), m                 footprint in the built-in band [0, 0.6] m
=========  =====================================  ==============================================
chair      0.45 x 0.45 x 0.91                     the seat's square (legs, seat, backrest base)
table      1.2 x 0.8 x 0.75                       the four legs (the top is above the band)
l_desk     1.6 x 1.4 x 0.75                       an L: 1.6 x 0.7 plus 0.7 x 0.7
u_counter  2.0 x 1.2 x 0.9                        a U opening towards +y, arms 0.5 wide
cart       0.8 x 0.5 x 1.0                        the body's rectangle
shelf      0.9 x 0.35 x 1.8                       the carcass' rectangle
=========  =====================================  ==============================================
"""

from __future__ import annotations

import functools

import numpy as np

from vopdata.errors import MeshError

__all__ = ["BUILTIN", "builtin_mesh", "L_DESK_OUTLINE"]


def _box(lo, hi):
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=_move(0.5 * (lo + hi)))


def _move(p):
    t = np.eye(4)
    t[:3, 3] = p
    return t


def _legs(hx, hy, inset, side, height):
    """Four square legs of ``side`` inset from the corners of the rectangle [-hx, hx] x [-hy, hy]."""
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (hx - inset - side / 2), sy * (hy - inset - side / 2)
            out.append(
                _box((cx - side / 2, cy - side / 2, 0), (cx + side / 2, cy + side / 2, height))
            )
    return out


def _chair():
    parts = _legs(0.225, 0.225, 0.0, 0.04, 0.42)
    parts.append(_box((-0.225, -0.225, 0.42), (0.225, 0.225, 0.46)))  # seat
    parts.append(_box((-0.225, -0.225, 0.46), (0.225, -0.185, 0.91)))  # backrest
    return parts


def _table():
    return [*_legs(0.6, 0.4, 0.05, 0.05, 0.71), _box((-0.6, -0.4, 0.71), (0.6, 0.4, 0.75))]


# The L-desk's outline in its own frame (ccw), for tests and docs: two overlapping blocks.
L_DESK_OUTLINE = ((-0.8, -0.7), (0.8, -0.7), (0.8, 0.0), (-0.1, 0.0), (-0.1, 0.7), (-0.8, 0.7))


def _l_desk():
    return [_box((-0.8, -0.7, 0), (0.8, 0.0, 0.75)), _box((-0.8, -0.7, 0), (-0.1, 0.7, 0.75))]


def _u_counter():
    return [
        _box((-1.0, -0.6, 0), (1.0, -0.1, 0.9)),
        _box((-1.0, -0.6, 0), (-0.5, 0.6, 0.9)),
        _box((0.5, -0.6, 0), (1.0, 0.6, 0.9)),
    ]


def _cart():
    import trimesh

    parts = [_box((-0.4, -0.25, 0.2), (0.4, 0.25, 0.5))]  # the body
    for sx in (-1, 1):
        for sy in (-1, 1):  # casters under the body's corners
            wheel = trimesh.creation.cylinder(radius=0.06, height=0.2, sections=16)
            wheel.apply_translation((sx * 0.32, sy * 0.17, 0.1))
            parts.append(wheel)
    parts += [_box((-0.4, y - 0.015, 0.5), (-0.37, y + 0.015, 1.0)) for y in (-0.2, 0.2)]
    parts.append(_box((-0.4, -0.215, 0.97), (-0.37, 0.215, 1.0)))  # the handle bar
    return parts


def _shelf():
    parts = [
        _box((-0.45, -0.175, 0), (-0.43, 0.175, 1.8)),
        _box((0.43, -0.175, 0), (0.45, 0.175, 1.8)),
        _box((-0.43, 0.155, 0), (0.43, 0.175, 1.8)),  # back panel
    ]
    parts += [_box((-0.43, -0.175, z), (0.43, 0.155, z + 0.02)) for z in (0.0, 0.6, 1.2, 1.78)]
    return parts


BUILTIN = {
    "chair": _chair,
    "table": _table,
    "l_desk": _l_desk,
    "u_counter": _u_counter,
    "cart": _cart,
    "shelf": _shelf,
}


@functools.cache
def _built(name: str):
    import trimesh

    return trimesh.util.concatenate(BUILTIN[name]())


def builtin_mesh(name: str):
    """A fresh copy of the built-in furniture mesh ``name`` (see :data:`BUILTIN`).

    Raises:
        MeshError: an unknown name, listing the known ones.
    """
    if name not in BUILTIN:
        raise MeshError(
            f"mesh {name!r} is neither a built-in ({', '.join(BUILTIN)}) nor a mesh file "
            "(.obj, .stl, .ply, .glb)"
        )
    return _built(name).copy()
