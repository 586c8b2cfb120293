"""Mesh obstacles: footprints in the robot's height band, as convex pieces for the labels.

>>> from vopdata.meshes import builtin_mesh, footprint
>>> fp = footprint(builtin_mesh("l_desk"), z_lo=0.0, z_hi=0.6)
>>> len(fp.pieces)
2

Needs the ``mesh`` extra (trimesh, shapely).
"""

from vopdata.meshes.footprint import (
    Footprint,
    convex_pieces,
    footprint,
    load_mesh,
    mesh_footprint,
    place_pieces,
)
from vopdata.meshes.furniture import BUILTIN, builtin_mesh

__all__ = [
    "BUILTIN",
    "Footprint",
    "builtin_mesh",
    "convex_pieces",
    "footprint",
    "load_mesh",
    "mesh_footprint",
    "place_pieces",
]
