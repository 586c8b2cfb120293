"""ORCA crowds (van den Berg et al. 2011) as the RVO2 library computes them, in numpy and numba.

Two entry points compute the same thing, one ``computeNewVelocity`` of RVO2 per agent:

* :func:`orca_velocities`: one scene, plain Python on floats, the readable reference;
* :func:`orca_step`: E scenes (envs) x n agents at once, one compiled kernel, for the sim.
  Tests hold the two to 1e-9 m/s of each other.

Everything is in the WORLD frame: positions in metres, velocities in m/s, times in seconds.

What RVO2 does and we do the same way, per agent:

1. **Obstacle neighbours**: every obstacle edge the agent is strictly on the right of (the
   outside of a CCW polygon) and whose segment is nearer than ``time_horizon_obst * max_speed +
   radius``, sorted by that distance (stable).
2. **Obstacle ORCA lines** (``time_horizon_obst``), in that order: the "already covered" check
   against the lines so far, collisions with the left vertex, right vertex or segment, legs
   (both from one vertex when seen obliquely; a non-convex vertex's leg extends the cut-off
   line), foreign legs (a leg that would point into the neighbouring edge is replaced by it and
   adds no line if the velocity projects on it), then the projection on the left or right
   cut-off circle, the cut-off line or a leg.
3. **Agent neighbours**: the ``max_neighbors`` nearest agents strictly within
   ``neighbor_dist`` (none if ``max_neighbors`` is 0). Their ORCA lines (``time_horizon``, or
   ``time_step`` when already overlapping) are reciprocal: each agent takes half, ``u / 2``.
4. **The linear program**: ``linearProgram2`` towards the preferred velocity inside the
   ``max_speed`` disk; if infeasible, ``linearProgram3`` minimises the largest violation of the
   agent lines while the obstacle lines stay hard.

Decisions and deviations from RVO2:

* **Precision.** float64 throughout (RVO2 uses float32), with RVO2's epsilon (1e-5) where it
  tests for parallel lines and "already covered".
* **No kd-tree.** Neighbours are found by brute force with the kd-tree's selection rules. Ties
  in distance are broken by index (agents in index order, then the robot; edges in the order the
  vertices were given), where RVO2 breaks them by tree order; for edges this matters at a
  corner both edges are nearest at, where the order decides which one is "already covered".
  RVO2's obstacle tree also splits edges that straddle its split lines; we keep edges whole.
* **The robot** (``robot=``) is a disk that never reciprocates. A reactive agent sees it as one
  more agent neighbour (within ``neighbor_dist``, counting toward ``max_neighbors``) and takes
  full responsibility for avoiding it (``u``, not ``u / 2``); a non-reactive agent ignores it.
* **Static cylinders** (posts, trees) are obstacles, given as the polygon that circumscribes
  the circle (:func:`circle_polygon`: vertex radius ``r / cos(pi / sides)``). The polygon
  contains the circle, so an agent that keeps off the polygon never overlaps the true circle; it
  costs ``sides`` edges, of which only those facing the agent within range become neighbours.
  :func:`box_polygon` gives a box's 4 corners.
* **Degenerate inputs RVO2 turns into NaN** (two agents at the same point with the same
  velocity, an agent exactly on an obstacle vertex): an agent pair is pushed apart along the
  line between them (along x by index order if they coincide); an obstacle line with no
  defined direction is left out.
* **Speed limit.** The result lies in the ``max_speed`` disk up to rounding; a last rescale
  removes that rounding so that ``|v| <= max_speed`` holds exactly.

Fidelity: on agents-only scenes the reference equals RVO2 2.0 (its C++ built from source, in
double precision for the comparison) to the last digits; with obstacles too, except where
RVO2's tree splits an edge or orders two edges at the same distance (the corner they share)
the other way round: in random cluttered scenes about 1 agent in 100.
``tests/crowd/test_orca.py`` keeps 19 fixed scenes of RVO2's own (float32) output.

Cost (``bench/bench_orca.py``): ``orca_step`` is one compiled pass, no allocation per agent,
brute-force neighbours. The neighbour search is most of it (its insertion sort mispredicts);
an :class:`OrcaWorkspace` passed every step keeps each agent's candidates sorted from the last
step, which makes it several times cheaper. An agent line computes both of its projections and
selects one, as a mispredicted branch would cost more than the arithmetic.

Obstacles follow RVO2's convention: a (k, 2) vertex array with k >= 3 is a closed polygon listed
counter-clockwise (non-convex is fine, self-intersecting is not), k == 2 a segment (a wall,
blocking from both sides). :func:`pack_obstacles` turns E envs' lists of them into one padded
:class:`ObstacleSet` with RVO2's per-vertex precomputation; it is vectorised over all polygons
(1024 envs x 30 boxes in a few tens of ms), and :meth:`ObstacleSet.replace_envs` repacks only
the envs whose obstacles changed (an episode reset) into a new set.
"""

from __future__ import annotations

import functools
import math
import operator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from vopdata.errors import ConfigError

__all__ = [
    "ObstacleSet",
    "OrcaWorkspace",
    "box_polygon",
    "circle_polygon",
    "orca_step",
    "orca_velocities",
    "pack_obstacles",
]

RVO_EPSILON = 1e-5  # RVO2's tolerance for parallel lines and "already covered"
_ROBOT_FIELDS = 5  # robot rows of orca_step: x, y (m), vx, vy (m/s), radius (m)


# ----------------------------------------------------------------------------------------------
# Input checks


def _frozen(a: np.ndarray) -> np.ndarray:
    """Read-only contiguous array, so a frozen dataclass is frozen all the way down."""
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _scalar(value, name: str, *, positive: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}={value!r}: must be a number") from None
    if not math.isfinite(x) or x < 0.0 or (positive and x == 0.0):
        raise ConfigError(
            f"{name}={value!r}: must be a finite number {'>' if positive else '>='} 0"
        )
    return x


def _count(value, name: str) -> int:
    try:
        k = operator.index(value)
    except TypeError:
        raise ConfigError(f"{name}={value!r}: must be an integer >= 0") from None
    if k < 0:
        raise ConfigError(f"{name}={value!r}: must be an integer >= 0")
    return int(k)


def _array(value, name: str, shape: tuple) -> np.ndarray:
    """float64 C array of exactly ``shape`` (``None`` entries match any size), finite."""
    try:
        a = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{name}: must be a numeric array of shape {_shape_text(shape)}"
        ) from None
    if a.ndim != len(shape) or any(
        s is not None and s != t for s, t in zip(shape, a.shape, strict=True)
    ):
        raise ConfigError(f"{name}: must have shape {_shape_text(shape)}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ConfigError(f"{name}: must be finite")
    return a


def _shape_text(shape: tuple) -> str:
    text = ", ".join("?" if s is None else str(s) for s in shape)
    return f"({text},)" if len(shape) == 1 else f"({text})"


def _per_agent(value, name: str, shape: tuple) -> np.ndarray:
    """A scalar or an array of ``shape``, as a float64 array of that shape, finite and >= 0."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: must be a number or an array of shape {shape}") from None
    if a.ndim != 0 and a.shape != shape:
        raise ConfigError(f"{name}: must be a number or an array of shape {shape}, got {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ConfigError(f"{name}: must be finite and >= 0")
    return np.ascontiguousarray(np.broadcast_to(a, shape))


def _bools(value, name: str, shape: tuple) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype != np.bool_ or a.shape != shape:
        raise ConfigError(f"{name}: must be a bool array of shape {shape}, got {a.dtype} {a.shape}")
    return np.ascontiguousarray(a)


# ----------------------------------------------------------------------------------------------
# Obstacles


def circle_polygon(x: float, y: float, r: float, sides: int = 8) -> np.ndarray:
    """The regular polygon that circumscribes a circle: a static cylinder as an ORCA obstacle.

    Its edges touch the circle (vertex radius ``r / cos(pi / sides)``), so it contains the
    circle and an agent that keeps off the polygon never overlaps the true circle.

    Args:
        x, y: World-frame centre, m.
        r: Circle radius, m (> 0).
        sides: Number of vertices, >= 3.

    Returns:
        (sides, 2) float64 vertices, counter-clockwise, world frame, m.
    """
    cx, cy = _finite(x, "x"), _finite(y, "y")
    r = _scalar(r, "r", positive=True)
    sides = _count(sides, "sides")
    if sides < 3:
        raise ConfigError(f"sides={sides}: must be an integer >= 3")
    a = 2.0 * np.pi * np.arange(sides) / sides
    rv = r / math.cos(math.pi / sides)
    return np.stack([cx + rv * np.cos(a), cy + rv * np.sin(a)], axis=-1)


def box_polygon(x: float, y: float, yaw: float, size_x: float, size_y: float) -> np.ndarray:
    """A box's footprint as an ORCA obstacle.

    Args:
        x, y: World-frame centre, m.
        yaw: Rotation about z, rad.
        size_x, size_y: Full side lengths along the box's own x and y, m (> 0).

    Returns:
        (4, 2) float64 corners, counter-clockwise, world frame, m.
    """
    cx, cy, yaw = _finite(x, "x"), _finite(y, "y"), _finite(yaw, "yaw")
    hx = 0.5 * _scalar(size_x, "size_x", positive=True)
    hy = 0.5 * _scalar(size_y, "size_y", positive=True)
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])  # (4, 2) box frame, CCW
    return np.stack(
        [cx + c * local[:, 0] - s * local[:, 1], cy + s * local[:, 0] + c * local[:, 1]], -1
    )


def _finite(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}={value!r}: must be a number") from None
    if not math.isfinite(x):
        raise ConfigError(f"{name}={value!r}: must be finite")
    return x


@dataclass(frozen=True, eq=False)
class _Flat:
    """Polygons of several envs, validated, with RVO2's per-vertex data; global indices."""

    point: np.ndarray  # (N, 2) world-frame vertices, m
    unit_dir: np.ndarray  # (N, 2) unit vector from each vertex to the next
    next_vertex: np.ndarray  # (N,) int64
    prev_vertex: np.ndarray  # (N,) int64
    convex: np.ndarray  # (N,) bool
    size: np.ndarray  # (P,) int64 vertices per polygon
    start: np.ndarray  # (P,) int64 first vertex of each polygon
    env: np.ndarray  # (P,) int64 env of each polygon
    center: np.ndarray  # (P, 2) vertex mean, m
    radius: np.ndarray  # (P,) largest vertex distance from the centre, m


def _flatten(per_env: list, names: list) -> _Flat:
    """Validate and precompute ``per_env[e]``: a list of (k, 2) vertex arrays per env.

    ``names[e]`` names env ``e``'s list in messages (``"polygons[3]"``; its polygons are
    ``"polygons[3][p]"``). Python touches each polygon once (its shape); everything else is
    vectorised over all of them.
    """
    arrays: list[np.ndarray] = []
    env_list: list[int] = []
    for e, polys in enumerate(per_env):
        if polys is None:
            continue
        if isinstance(polys, np.ndarray) and polys.ndim == 2:
            raise ConfigError(f"{names[e]}: must be a list of (k, 2) vertex arrays")
        for p, verts in enumerate(polys):
            try:
                a = np.asarray(verts, dtype=np.float64)
            except (TypeError, ValueError):
                raise ConfigError(f"{names[e]}[{p}]: must be a (k, 2) numeric array") from None
            if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 2:
                raise ConfigError(
                    f"{names[e]}[{p}]: must be a (k, 2) vertex array with k >= 2, got shape "
                    f"{a.shape}"
                )
            arrays.append(a)
            env_list.append(e)
    size = np.array([a.shape[0] for a in arrays], dtype=np.int64)
    env = np.array(env_list, dtype=np.int64)
    P = size.shape[0]
    if P == 0:
        z2, z1, zi = np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64)
        return _Flat(z2, z2, zi, zi, np.zeros(0, bool), zi, zi, zi, z2, z1)
    point = np.concatenate(arrays)  # (N, 2)
    start = np.concatenate([[0], np.cumsum(size)[:-1]])
    owner = np.repeat(np.arange(P), size)  # (N,) polygon of each vertex
    local = np.arange(point.shape[0]) - start[owner]
    k = size[owner]
    nxt = start[owner] + (local + 1) % k
    prv = start[owner] + (local - 1) % k

    def name_of(bad_vertex_mask):
        q = int(owner[np.flatnonzero(bad_vertex_mask)[0]])
        return f"{names[env[q]]}[{q - np.flatnonzero(env == env[q])[0]}]"

    if not np.isfinite(point).all():
        raise ConfigError(f"{name_of(~np.isfinite(point).all(axis=1))}: vertices must be finite")
    edge = point[nxt] - point  # (N, 2)
    length = np.hypot(edge[:, 0], edge[:, 1])
    if (length == 0).any():
        raise ConfigError(f"{name_of(length == 0)}: has two equal consecutive vertices")
    cross = point[:, 0] * point[nxt, 1] - point[nxt, 0] * point[:, 1]
    area2 = np.add.reduceat(cross, start)  # (P,) twice the signed area
    bad = (size >= 3) & ~(area2 > 0)
    if bad.any():
        raise ConfigError(
            f"{name_of(bad[owner])}: vertices must be listed counter-clockwise (RVO2's "
            "convention), got a clockwise or zero-area polygon"
        )
    # RVO2: a vertex is convex iff leftOf(prev, this, next) >= 0; a segment's two both are.
    a, c = point[prv], point[nxt]
    left = (a[:, 0] - c[:, 0]) * (point[:, 1] - a[:, 1]) - (a[:, 1] - c[:, 1]) * (
        point[:, 0] - a[:, 0]
    )
    convex = (left >= 0.0) | (k == 2)
    center = np.add.reduceat(point, start, axis=0) / size[:, None]
    dist = np.hypot(*(point - center[owner]).T)
    return _Flat(
        point, edge / length[:, None], nxt, prv, convex, size, start, env, center,
        np.maximum.reduceat(dist, start),
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """Static obstacles of E envs, padded, with RVO2's per-vertex precomputation.

    Env ``e`` owns vertices ``0 .. n_vertices[e] - 1`` and polygons ``0 .. n_polygons[e] - 1``;
    the rest is padding. Vertex indices (``next_vertex``, ``prev_vertex``, ``poly_start``) are
    within the env. Build with :func:`pack_obstacles`; arrays are read-only.

    Attributes:
        point: (E, V, 2) world-frame vertices, m.
        unit_dir: (E, V, 2) unit vector from each vertex to the next.
        next_vertex: (E, V) int64 the next vertex (CCW; a segment's two vertices point at
            each other).
        prev_vertex: (E, V) int64 the previous vertex.
        convex: (E, V) bool, RVO2's ``isConvex_`` (always True for a segment).
        n_vertices: (E,) int64.
        poly_start: (E, P) int64 first vertex of each polygon.
        poly_size: (E, P) int64 vertices of each polygon.
        poly_center: (E, P, 2) vertex mean, m (a bounding circle, to skip far polygons fast).
        poly_radius: (E, P) largest distance of a vertex from ``poly_center``, m.
        n_polygons: (E,) int64.
    """

    point: np.ndarray
    unit_dir: np.ndarray
    next_vertex: np.ndarray
    prev_vertex: np.ndarray
    convex: np.ndarray
    n_vertices: np.ndarray
    poly_start: np.ndarray
    poly_size: np.ndarray
    poly_center: np.ndarray
    poly_radius: np.ndarray
    n_polygons: np.ndarray

    @property
    def envs(self) -> int:
        return self.point.shape[0]

    def replace_envs(self, env_idx, polygons: list) -> ObstacleSet:
        """A new set: these envs' obstacles replaced, every other env's copied.

        Repacks only ``len(env_idx)`` envs (an episode reset), so it costs about
        ``len(env_idx) / E`` of :func:`pack_obstacles` plus one copy of the arrays. The set grows
        if the new obstacles need more vertex or polygon slots.

        Args:
            env_idx: (m,) distinct env indices.
            polygons: list (len m) of lists of (k, 2) vertex arrays, as for
                :func:`pack_obstacles`.
        """
        idx = np.asarray(env_idx)
        if idx.ndim != 1 or idx.dtype.kind not in "iu":
            raise ConfigError(f"env_idx: must be a 1-D integer array, got {idx.dtype} {idx.shape}")
        if ((idx < 0) | (idx >= self.envs)).any() or np.unique(idx).size != idx.size:
            raise ConfigError(f"env_idx: must be distinct env indices in [0, {self.envs})")
        if not isinstance(polygons, list | tuple) or len(polygons) != idx.size:
            raise ConfigError(f"polygons: must be a list of {idx.size} lists of vertex arrays")
        flat = _flatten(polygons, [f"polygons[{i}]" for i in range(idx.size)])
        V = max(self.point.shape[1], _max_per_env(flat.size, flat.env, idx.size))
        P = max(
            self.poly_start.shape[1], int(np.bincount(flat.env, minlength=idx.size).max(initial=0))
        )
        out = _empty_arrays(self.envs, V, P)
        for name, a in out.items():  # copy every env, then overwrite the replaced ones
            src = getattr(self, name)
            a[(slice(None),) + tuple(slice(0, s) for s in src.shape[1:])] = src
        for name in out:
            if name not in ("n_vertices", "n_polygons"):
                out[name][idx] = 0
        _scatter(out, flat, idx)
        return ObstacleSet(**{k: _frozen(v) for k, v in out.items()})


def _max_per_env(size: np.ndarray, env: np.ndarray, envs: int) -> int:
    return int(np.bincount(env, weights=size, minlength=envs).max(initial=0))


def _empty_arrays(E: int, V: int, P: int) -> dict:
    return {
        "point": np.zeros((E, V, 2)),
        "unit_dir": np.zeros((E, V, 2)),
        "next_vertex": np.zeros((E, V), np.int64),
        "prev_vertex": np.zeros((E, V), np.int64),
        "convex": np.zeros((E, V), bool),
        "n_vertices": np.zeros(E, np.int64),
        "poly_start": np.zeros((E, P), np.int64),
        "poly_size": np.zeros((E, P), np.int64),
        "poly_center": np.zeros((E, P, 2)),
        "poly_radius": np.zeros((E, P)),
        "n_polygons": np.zeros(E, np.int64),
    }


def _scatter(out: dict, flat: _Flat, rows: np.ndarray) -> None:
    """Write ``flat`` (env ``j`` of it into row ``rows[j]``) into the padded arrays ``out``."""
    m = rows.shape[0]
    nv = np.bincount(flat.env, weights=flat.size, minlength=m).astype(np.int64)  # (m,)
    npoly = np.bincount(flat.env, minlength=m).astype(np.int64)
    out["n_vertices"][rows] = nv
    out["n_polygons"][rows] = npoly
    if flat.size.shape[0] == 0:
        return
    v_base = np.concatenate([[0], np.cumsum(nv)[:-1]])  # first global vertex of each env
    p_base = np.concatenate([[0], np.cumsum(npoly)[:-1]])
    owner = np.repeat(np.arange(flat.size.shape[0]), flat.size)
    v_env = flat.env[owner]  # (N,)
    v_row = rows[v_env]
    v_col = np.arange(owner.shape[0]) - v_base[v_env]
    out["point"][v_row, v_col] = flat.point
    out["unit_dir"][v_row, v_col] = flat.unit_dir
    out["next_vertex"][v_row, v_col] = flat.next_vertex - v_base[v_env]
    out["prev_vertex"][v_row, v_col] = flat.prev_vertex - v_base[v_env]
    out["convex"][v_row, v_col] = flat.convex
    p_row = rows[flat.env]
    p_col = np.arange(flat.size.shape[0]) - p_base[flat.env]
    out["poly_start"][p_row, p_col] = flat.start - v_base[flat.env]
    out["poly_size"][p_row, p_col] = flat.size
    out["poly_center"][p_row, p_col] = flat.center
    out["poly_radius"][p_row, p_col] = flat.radius


def pack_obstacles(polygons: list) -> ObstacleSet:
    """Pack E envs' static obstacles for :func:`orca_step`.

    Args:
        polygons: list (len E) of lists of (k, 2) world-frame vertex arrays, m: k >= 3 a closed
            counter-clockwise polygon, k == 2 a segment (RVO2's convention). An env's list may
            be empty (or None).

    Returns:
        An :class:`ObstacleSet`, padded to the largest env. Vectorised over all polygons;
        :meth:`ObstacleSet.replace_envs` repacks a few envs only.

    Raises:
        ConfigError: a vertex array of the wrong shape, non-finite, with two equal consecutive
            vertices, or a polygon that is not counter-clockwise; the message names it as
            ``polygons[e][p]``.
    """
    if not isinstance(polygons, list | tuple):
        raise ConfigError("polygons: must be a list (one per env) of lists of (k, 2) vertex arrays")
    E = len(polygons)
    flat = _flatten(polygons, [f"polygons[{e}]" for e in range(E)])
    V = _max_per_env(flat.size, flat.env, E)
    P = int(np.bincount(flat.env, minlength=E).max(initial=0))
    out = _empty_arrays(E, V, P)
    _scatter(out, flat, np.arange(E))
    return ObstacleSet(**{k: _frozen(v) for k, v in out.items()})


# ----------------------------------------------------------------------------------------------
# The reference: one scene, plain Python on floats, structured as RVO2's Agent


def orca_velocities(
    positions,
    velocities,
    pref_velocities,
    radius,
    max_speed,
    time_horizon: float,
    time_horizon_obst: float,
    time_step: float,
    neighbor_dist: float,
    max_neighbors: int,
    obstacles: list | None = None,
    robot: tuple | None = None,
    reactive=None,
) -> np.ndarray:
    """Each agent's new velocity, as one RVO2 ``computeNewVelocity``: the reference, one scene.

    Args:
        positions: (n, 2) world-frame agent centres, m.
        velocities: (n, 2) current velocities, m/s.
        pref_velocities: (n, 2) preferred velocities, m/s.
        radius: agent radius, m (>= 0): a number or (n,).
        max_speed: m/s (>= 0): a number or (n,).
        time_horizon: s (> 0): how far ahead agents avoid each other (and the robot).
        time_horizon_obst: s (> 0): the same for obstacles.
        time_step: s (> 0): the step of the sim (RVO2 uses it for agents already overlapping).
        neighbor_dist: m (>= 0): agents this far or farther are ignored.
        max_neighbors: how many of the nearest agents count (>= 0).
        obstacles: list of (k, 2) world-frame vertex arrays, m: k >= 3 a closed CCW polygon,
            k == 2 a segment (RVO2's convention); :func:`circle_polygon` for cylinders.
        robot: ``(position (2,), velocity (2,), radius)`` of a disk that never reciprocates.
        reactive: (n,) bool, the agents that avoid the robot (None: all).

    Returns:
        (n, 2) float64 new velocities, m/s, ``|v| <= max_speed``.

    Raises:
        ConfigError: bad shapes, non-finite values, a negative radius or speed, a non-positive
            time, ``max_neighbors < 0``, or an obstacle that is not a valid CCW polygon or
            segment; one line naming the argument.
    """
    out, _ = _orca_velocities_relaxed(
        positions, velocities, pref_velocities, radius, max_speed, time_horizon,
        time_horizon_obst, time_step, neighbor_dist, max_neighbors, obstacles, robot, reactive,
    )  # fmt: skip
    return out


def _orca_velocities_relaxed(
    positions, velocities, pref_velocities, radius, max_speed, time_horizon, time_horizon_obst,
    time_step, neighbor_dist, max_neighbors, obstacles=None, robot=None, reactive=None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """:func:`orca_velocities`, and (n,) bool: whose linear program was infeasible (LP3 ran)."""
    p = _array(positions, "positions", (None, 2))
    n = p.shape[0]
    v = _array(velocities, "velocities", (n, 2))
    pv = _array(pref_velocities, "pref_velocities", (n, 2))
    r = _per_agent(radius, "radius", (n,))
    vmax = _per_agent(max_speed, "max_speed", (n,))
    tau = _scalar(time_horizon, "time_horizon", positive=True)
    tau_o = _scalar(time_horizon_obst, "time_horizon_obst", positive=True)
    dt = _scalar(time_step, "time_step", positive=True)
    nd = _scalar(neighbor_dist, "neighbor_dist")
    mn = _count(max_neighbors, "max_neighbors")
    if obstacles is not None and not isinstance(obstacles, list | tuple):
        raise ConfigError("obstacles: must be a list of (k, 2) vertex arrays or None")
    flat = _flatten([obstacles], ["obstacles"])
    bot = None if robot is None else _robot_tuple(robot)
    react = np.ones(n, bool) if reactive is None else _bools(reactive, "reactive", (n,))
    if bot is None:
        react = np.zeros(n, bool)

    scene = _Scene(
        p.tolist(), v.tolist(), r.tolist(), flat.point.tolist(), flat.unit_dir.tolist(),
        flat.next_vertex.tolist(), flat.prev_vertex.tolist(), flat.convex.tolist(), bot,
        1.0 / tau, 1.0 / tau_o, 1.0 / dt,
    )  # fmt: skip
    return _reference(scene, pv, r, vmax, tau_o, nd, mn, react)


def _reference(scene, pv, r, vmax, tau_o, nd, mn, react) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) new velocities and (n,) bool: whose linear program was infeasible (LP3 used)."""
    n = pv.shape[0]
    out = np.zeros((n, 2))
    relaxed = np.zeros(n, bool)
    for i in range(n):
        lines, n_obst = _orca_lines(scene, i, tau_o * vmax[i] + r[i], nd, mn, bool(react[i]))
        opt = (float(pv[i, 0]), float(pv[i, 1]))
        vm = float(vmax[i])
        fail, res = _linear_program2(lines, vm, opt, False)
        if fail < len(lines):
            res = _linear_program3(lines, n_obst, fail, vm, res)
            relaxed[i] = True
        out[i] = _cap_speed(res[0], res[1], vm)
    return out, relaxed


def _robot_tuple(robot) -> tuple:
    try:
        rp, rv, rr = robot
    except (TypeError, ValueError):
        raise ConfigError("robot: must be (position (2,), velocity (2,), radius) or None") from None
    rp = _array(rp, "robot position", (2,))
    rv = _array(rv, "robot velocity", (2,))
    rr = _scalar(rr, "robot radius")
    return (float(rp[0]), float(rp[1]), float(rv[0]), float(rv[1]), rr)


@dataclass(frozen=True, eq=False)
class _Scene:
    """One scene as Python lists, for the reference."""

    pos: list
    vel: list
    radius: list
    point: list
    unit_dir: list
    next_vertex: list
    prev_vertex: list
    convex: list
    robot: tuple | None
    inv_tau: float
    inv_tau_obst: float
    inv_dt: float


def _cap_speed(x: float, y: float, vmax: float) -> tuple[float, float]:
    """Remove the rounding that can leave the LP's result a hair outside the speed disk."""
    s2 = x * x + y * y
    if s2 > vmax * vmax:
        k = vmax / math.sqrt(s2)
        x, y = x * k, y * k
        if x * x + y * y > vmax * vmax:  # still an ulp out
            x, y = x * (1.0 - 1e-15), y * (1.0 - 1e-15)
    return x, y


def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


def _orca_lines(sc: _Scene, i: int, obst_range: float, nd: float, mn: int, sees_robot: bool):
    """Agent ``i``'s ORCA lines ``(point x, point y, direction x, direction y)``, obstacles first.

    Returns:
        (lines, number of obstacle lines).
    """
    px, py = sc.pos[i]
    # Obstacle neighbours: edges the agent is strictly right of, nearer than the range.
    range_sq = obst_range * obst_range
    cands = []
    for k in range(len(sc.point)):
        ax, ay = sc.point[k]
        bx, by = sc.point[sc.next_vertex[k]]
        if (ax - px) * (by - ay) - (ay - py) * (bx - ax) < 0.0:
            d = _dist_sq_segment(ax, ay, bx, by, px, py)
            if d < range_sq:
                cands.append((d, k))
    cands.sort(key=lambda c: c[0])  # stable: ties keep edge order
    lines: list[tuple[float, float, float, float]] = []
    for _, k in cands:
        line = _obstacle_line(sc, i, k, lines)
        if line is not None:
            lines.append(line)
    n_obst = len(lines)

    # Agent neighbours: the mn nearest strictly within nd; the robot is index n.
    n = len(sc.pos)
    # j == n (the robot) is reached only when sees_robot, which needs a robot (react is all
    # False without one).
    robot: tuple[Any, ...] = () if sc.robot is None else sc.robot
    near = []
    for j in range(n + 1):
        if j == i or (j == n and not sees_robot):
            continue
        ox, oy = sc.pos[j] if j < n else robot[:2]
        d = (px - ox) ** 2 + (py - oy) ** 2
        if d < nd * nd:
            near.append((d, j))
    near.sort()  # by distance, then index: what RVO2's shrinking-range insertion keeps
    for _, j in near[:mn]:
        if j < n:
            other = (*sc.pos[j], *sc.vel[j], sc.radius[j])
        else:
            other = robot
        lines.append(_agent_line(sc, i, j, other, 0.5 if j < n else 1.0))
    return lines, n_obst


def _dist_sq_segment(ax, ay, bx, by, cx, cy) -> float:
    """Squared distance from point c to segment ab (RVO2's distSqPointLineSegment)."""
    ex, ey = bx - ax, by - ay
    t = ((cx - ax) * ex + (cy - ay) * ey) / (ex * ex + ey * ey)
    if t < 0.0:
        return (cx - ax) ** 2 + (cy - ay) ** 2
    if t > 1.0:
        return (cx - bx) ** 2 + (cy - by) ** 2
    return (cx - (ax + t * ex)) ** 2 + (cy - (ay + t * ey)) ** 2


def _unit(x: float, y: float):
    n = math.sqrt(x * x + y * y)
    return None if n == 0.0 else (x / n, y / n)


def _tangent(rx: float, ry: float, rad: float, dsq: float, left: bool) -> tuple[float, float]:
    """Unit direction of the left (right) tangent from the agent to a disk ``rad`` at r."""
    leg = math.sqrt(dsq - rad * rad)
    if left:
        return ((rx * leg - ry * rad) / dsq, (rx * rad + ry * leg) / dsq)
    return ((rx * leg + ry * rad) / dsq, (-rx * rad + ry * leg) / dsq)


def _obstacle_line(sc: _Scene, i: int, k1: int, lines: list):
    """The ORCA line of obstacle edge ``k1 -> next``, or None (covered, ignored or foreign)."""
    px, py = sc.pos[i]
    vx, vy = sc.vel[i]
    ri = sc.radius[i]
    inv = sc.inv_tau_obst
    k2 = sc.next_vertex[k1]
    r1x, r1y = sc.point[k1][0] - px, sc.point[k1][1] - py
    r2x, r2y = sc.point[k2][0] - px, sc.point[k2][1] - py

    # Already covered: both cut-off vertices beyond an earlier obstacle line by the radius.
    for lpx, lpy, ldx, ldy in lines:
        if (
            _det(inv * r1x - lpx, inv * r1y - lpy, ldx, ldy) - inv * ri >= -RVO_EPSILON
            and _det(inv * r2x - lpx, inv * r2y - lpy, ldx, ldy) - inv * ri >= -RVO_EPSILON
        ):
            return None

    d1 = r1x * r1x + r1y * r1y
    d2 = r2x * r2x + r2y * r2y
    rsq = ri * ri
    ox, oy = r2x - r1x, r2y - r1y
    s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
    dline = (-r1x - s * ox) ** 2 + (-r1y - s * oy) ** 2
    cvx = sc.convex
    ud = sc.unit_dir

    # Already colliding: the line through the origin, away from the vertex or along the edge.
    if s < 0.0 and d1 <= rsq:
        u = _unit(-r1y, r1x) if cvx[k1] else None
        return None if u is None else (0.0, 0.0, u[0], u[1])
    if s > 1.0 and d2 <= rsq:
        if cvx[k2] and _det(r2x, r2y, ud[k2][0], ud[k2][1]) >= 0.0:
            u = _unit(-r2y, r2x)
            return None if u is None else (0.0, 0.0, u[0], u[1])
        return None  # non-convex, or the neighbouring edge takes care of it
    if 0.0 <= s <= 1.0 and dline <= rsq:
        return (0.0, 0.0, -ud[k1][0], -ud[k1][1])

    # Legs. Seen obliquely, both come from one vertex; a non-convex vertex's leg extends the
    # cut-off line.
    if s < 0.0 and dline <= rsq:
        if not cvx[k1]:
            return None
        k2 = k1
        lx, ly = _tangent(r1x, r1y, ri, d1, True)
        rx_, ry_ = _tangent(r1x, r1y, ri, d1, False)
    elif s > 1.0 and dline <= rsq:
        if not cvx[k2]:
            return None
        k1 = k2
        lx, ly = _tangent(r2x, r2y, ri, d2, True)
        rx_, ry_ = _tangent(r2x, r2y, ri, d2, False)
    else:
        lx, ly = _tangent(r1x, r1y, ri, d1, True) if cvx[k1] else (-ud[k1][0], -ud[k1][1])
        rx_, ry_ = _tangent(r2x, r2y, ri, d2, False) if cvx[k2] else (ud[k1][0], ud[k1][1])

    # A leg pointing into the neighbouring edge is replaced by that edge: a "foreign" leg.
    kl = sc.prev_vertex[k1]
    left_foreign = right_foreign = False
    if cvx[k1] and _det(lx, ly, -ud[kl][0], -ud[kl][1]) >= 0.0:
        lx, ly = -ud[kl][0], -ud[kl][1]
        left_foreign = True
    if cvx[k2] and _det(rx_, ry_, ud[k2][0], ud[k2][1]) <= 0.0:
        rx_, ry_ = ud[k2][0], ud[k2][1]
        right_foreign = True

    # Cut-off centres, and where the velocity projects.
    lcx, lcy = inv * (sc.point[k1][0] - px), inv * (sc.point[k1][1] - py)
    rcx, rcy = inv * (sc.point[k2][0] - px), inv * (sc.point[k2][1] - py)
    cx, cy = rcx - lcx, rcy - lcy
    same = k1 == k2
    t = 0.5 if same else ((vx - lcx) * cx + (vy - lcy) * cy) / (cx * cx + cy * cy)
    t_left = (vx - lcx) * lx + (vy - lcy) * ly
    t_right = (vx - rcx) * rx_ + (vy - rcy) * ry_

    if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
        w = _unit(vx - lcx, vy - lcy)  # left cut-off circle
        if w is None:
            return None
        return (lcx + ri * inv * w[0], lcy + ri * inv * w[1], w[1], -w[0])
    if t > 1.0 and t_right < 0.0:
        w = _unit(vx - rcx, vy - rcy)  # right cut-off circle
        if w is None:
            return None
        return (rcx + ri * inv * w[0], rcy + ri * inv * w[1], w[1], -w[0])

    inf = math.inf
    d_cut = (
        inf if (t < 0.0 or t > 1.0 or same) else (vx - lcx - t * cx) ** 2 + (vy - lcy - t * cy) ** 2
    )
    d_left = inf if t_left < 0.0 else (vx - lcx - t_left * lx) ** 2 + (vy - lcy - t_left * ly) ** 2
    d_right = (
        inf if t_right < 0.0 else (vx - rcx - t_right * rx_) ** 2 + (vy - rcy - t_right * ry_) ** 2
    )
    if d_cut <= d_left and d_cut <= d_right:  # cut-off line
        dx, dy = -ud[k1][0], -ud[k1][1]
        return (lcx - ri * inv * dy, lcy + ri * inv * dx, dx, dy)
    if d_left <= d_right:  # left leg
        if left_foreign:
            return None
        return (lcx - ri * inv * ly, lcy + ri * inv * lx, lx, ly)
    if right_foreign:  # right leg
        return None
    dx, dy = -rx_, -ry_
    return (rcx - ri * inv * dy, rcy + ri * inv * dx, dx, dy)


def _agent_line(sc: _Scene, i: int, j: int, other: tuple, share: float):
    """Agent ``i``'s ORCA line for ``other = (x, y, vx, vy, radius)``; it takes ``share`` of u."""
    px, py = sc.pos[i]
    vx, vy = sc.vel[i]
    rpx, rpy = other[0] - px, other[1] - py
    rvx, rvy = vx - other[2], vy - other[3]
    dsq = rpx * rpx + rpy * rpy
    cr = sc.radius[i] + other[4]
    crsq = cr * cr
    if dsq > crsq:
        inv = sc.inv_tau
        wx, wy = rvx - inv * rpx, rvy - inv * rpy  # from the cut-off centre to the velocity
        wlsq = wx * wx + wy * wy
        dot1 = wx * rpx + wy * rpy
        if dot1 < 0.0 and dot1 * dot1 > crsq * wlsq:  # project on the cut-off circle
            wl = math.sqrt(wlsq)
            iw = 1.0 / wl
            ux, uy = wx * iw, wy * iw
            dx, dy = uy, -ux
            k = cr * inv - wl
            u = (k * ux, k * uy)
        else:  # project on a leg (one division: the kernel's arithmetic, term for term)
            leg = math.sqrt(dsq - crsq)
            idsq = 1.0 / dsq
            if _det(rpx, rpy, wx, wy) > 0.0:  # left leg
                dx, dy = (rpx * leg - rpy * cr) * idsq, (rpx * cr + rpy * leg) * idsq
            else:  # right leg, reversed
                dx, dy = -((rpx * leg + rpy * cr) * idsq), -((-rpx * cr + rpy * leg) * idsq)
            dot2 = rvx * dx + rvy * dy
            u = (dot2 * dx - rvx, dot2 * dy - rvy)
    else:  # overlapping: the cut-off circle of one time step
        inv = sc.inv_dt
        wx, wy = rvx - inv * rpx, rvy - inv * rpy
        wl = math.sqrt(wx * wx + wy * wy)
        if wl > 0.0:
            ux, uy = wx / wl, wy / wl
        else:  # RVO2 divides by zero here; push apart
            ux, uy = _apart(rpx, rpy, i < j)
        dx, dy = uy, -ux
        k = cr * inv - wl
        u = (k * ux, k * uy)
    return (vx + share * u[0], vy + share * u[1], dx, dy)


def _apart(rpx: float, rpy: float, lower: bool) -> tuple[float, float]:
    """Unit direction away from a neighbour at ``rp``; along -x or +x by index if coincident."""
    d = math.sqrt(rpx * rpx + rpy * rpy)
    if d > 0.0:
        return (-rpx / d, -rpy / d)
    return (-1.0, 0.0) if lower else (1.0, 0.0)


def _linear_program1(lines, no: int, radius: float, opt, dir_opt: bool):
    """Optimum on line ``no`` subject to lines ``< no`` and the disk; None if infeasible."""
    lpx, lpy, ldx, ldy = lines[no]
    dot = lpx * ldx + lpy * ldy
    disc = dot * dot + radius * radius - (lpx * lpx + lpy * lpy)
    if disc < 0.0:
        return None  # the disk misses the line
    sq = math.sqrt(disc)
    t_left, t_right = -dot - sq, -dot + sq
    for k in range(no):
        qpx, qpy, qdx, qdy = lines[k]
        den = _det(ldx, ldy, qdx, qdy)
        num = _det(qdx, qdy, lpx - qpx, lpy - qpy)
        if abs(den) <= RVO_EPSILON:  # (almost) parallel
            if num < 0.0:
                return None
            continue
        t = num / den
        if den >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if dir_opt:
        t = t_right if opt[0] * ldx + opt[1] * ldy > 0.0 else t_left
    else:
        t = ldx * (opt[0] - lpx) + ldy * (opt[1] - lpy)
        t = min(max(t, t_left), t_right)
    return (lpx + t * ldx, lpy + t * ldy)


def _linear_program2(lines, radius: float, opt, dir_opt: bool):
    """(index of the first infeasible line or len(lines), result), RVO2's linearProgram2."""
    if dir_opt:
        res = (opt[0] * radius, opt[1] * radius)
    elif opt[0] * opt[0] + opt[1] * opt[1] > radius * radius:
        norm = math.sqrt(opt[0] * opt[0] + opt[1] * opt[1])
        res = (opt[0] / norm * radius, opt[1] / norm * radius)
    else:
        res = (opt[0], opt[1])
    for k, (lpx, lpy, ldx, ldy) in enumerate(lines):
        if _det(ldx, ldy, lpx - res[0], lpy - res[1]) > 0.0:  # res violates line k
            new = _linear_program1(lines, k, radius, opt, dir_opt)
            if new is None:
                return k, res
            res = new
    return len(lines), res


def _linear_program3(lines, n_obst: int, begin: int, radius: float, res):
    """RVO2's linearProgram3: minimise the largest violation of the agent lines."""
    distance = 0.0
    for k in range(begin, len(lines)):
        lpx, lpy, ldx, ldy = lines[k]
        if _det(ldx, ldy, lpx - res[0], lpy - res[1]) > distance:
            proj = list(lines[:n_obst])  # obstacle lines stay hard
            for j in range(n_obst, k):
                qpx, qpy, qdx, qdy = lines[j]
                dt = _det(ldx, ldy, qdx, qdy)
                if abs(dt) <= RVO_EPSILON:
                    if ldx * qdx + ldy * qdy > 0.0:
                        continue  # same direction: line j adds nothing
                    point = (0.5 * (lpx + qpx), 0.5 * (lpy + qpy))
                else:
                    f = _det(qdx, qdy, lpx - qpx, lpy - qpy) / dt
                    point = (lpx + f * ldx, lpy + f * ldy)
                d = _unit(qdx - ldx, qdy - ldy)
                proj.append((point[0], point[1], d[0], d[1]))
            fail, new = _linear_program2(proj, radius, (-ldy, ldx), True)
            if fail >= len(proj):  # else rounding: keep the current result
                res = new
            distance = _det(ldx, ldy, lpx - res[0], lpy - res[1])
    return res


# ----------------------------------------------------------------------------------------------
# The batched kernel: E envs x n agents, one compiled loop, no allocation per agent


def orca_step(
    pos,
    vel,
    pref,
    radius,
    max_speed,
    active,
    time_horizon: float,
    time_horizon_obst: float,
    time_step: float,
    neighbor_dist: float,
    max_neighbors: int,
    obstacles: ObstacleSet | None = None,
    robot=None,
    reactive=None,
    out: np.ndarray | None = None,
    workspace: OrcaWorkspace | None = None,
) -> np.ndarray:
    """New velocities of E envs x n agents, one RVO2 ``computeNewVelocity`` each (compiled).

    Agrees with :func:`orca_velocities` run on each env's active agents. One thread.

    Args:
        pos: (E, n, 2) world-frame agent centres, m.
        vel: (E, n, 2) current velocities, m/s.
        pref: (E, n, 2) preferred velocities, m/s.
        radius: (E, n) agent radii, m (>= 0); a number is broadcast.
        max_speed: (E, n) m/s (>= 0); a number is broadcast.
        active: (E, n) bool: inactive agents are neither moved nor seen (output 0); their
            other inputs may be anything, NaN included.
        time_horizon, time_horizon_obst, time_step, neighbor_dist, max_neighbors: as for
            :func:`orca_velocities`, the same for every agent.
        obstacles: from :func:`pack_obstacles`, E envs, or None.
        robot: (E, 5) ``x, y (m), vx, vy (m/s), radius (m)`` of each env's robot, or None.
        reactive: (E, n) bool, the agents that avoid the robot (None: all).
        out: optional (E, n, 2) float64 C-contiguous array to write into.
        workspace: an :class:`OrcaWorkspace` to pass again every step: it makes the neighbour
            search several times cheaper when agents move little between calls. Results
            never depend on it.

    Returns:
        (E, n, 2) float64 new velocities, m/s (``out`` if given).
    """
    act = np.ascontiguousarray(active)
    if act.dtype != np.bool_ or act.ndim != 2:
        raise ConfigError(f"active: must be an (E, n) bool array, got {act.dtype} {act.shape}")
    E, n = act.shape
    p = _shaped(pos, "pos", (E, n, 2))
    v = _shaped(vel, "vel", (E, n, 2))
    pv = _shaped(pref, "pref", (E, n, 2))
    r = _shaped(radius, "radius", (E, n), scalar_ok=True)
    vm = _shaped(max_speed, "max_speed", (E, n), scalar_ok=True)
    # Read-only views, whatever the caller's flags: numba compiles one specialisation only.
    p, v, pv, r, vm, act = (_readonly(a) for a in (p, v, pv, r, vm, act))
    bad = _first_bad(p, v, pv, r, vm, act)
    if bad:
        name = ("pos", "vel", "pref", "radius", "max_speed")[bad - 1]
        rule = "finite" if bad <= 3 else "finite and >= 0"
        raise ConfigError(f"{name}: must be {rule} for every active agent")
    tau = _scalar(time_horizon, "time_horizon", positive=True)
    tau_o = _scalar(time_horizon_obst, "time_horizon_obst", positive=True)
    dt = _scalar(time_step, "time_step", positive=True)
    nd = _scalar(neighbor_dist, "neighbor_dist")
    mn = _count(max_neighbors, "max_neighbors")
    obs = _no_obstacles(E) if obstacles is None else obstacles
    if not isinstance(obs, ObstacleSet) or obs.envs != E:
        raise ConfigError(f"obstacles: must be an ObstacleSet of {E} envs (pack_obstacles) or None")
    if robot is None:
        bot, react = _no_robot(E, n)
    else:
        bot = _array(robot, "robot", (E, _ROBOT_FIELDS))
        if (bot[:, 4] < 0).any():
            raise ConfigError("robot: radius (column 4) must be >= 0")
        react = np.ones((E, n), bool) if reactive is None else _bools(reactive, "reactive", (E, n))
        bot, react = _readonly(bot), _readonly(react)
    out = _writable(out, "out", (E, n, 2), np.float64)
    if workspace is None:
        order = _NO_ORDER
    elif isinstance(workspace, OrcaWorkspace):
        order = workspace._order_for(E, n)
    else:
        raise ConfigError(f"workspace: must be an OrcaWorkspace or None, got {type(workspace)}")
    _orca_kernel(
        p, v, pv, r, vm, act, tau, tau_o, dt, nd, mn,
        obs.point, obs.unit_dir, obs.next_vertex, obs.prev_vertex, obs.convex,
        obs.n_polygons, obs.poly_start, obs.poly_size, obs.poly_center, obs.poly_radius,
        bot, robot is not None, react, order, workspace is not None, out,
    )  # fmt: skip
    return out


_NO_ORDER = np.zeros((0, 0, 0), np.int32)


class OrcaWorkspace:
    """What :func:`orca_step` may keep between calls: pass the same one every step.

    It holds, per env and agent, the neighbour candidates (agents, then the robot as index n)
    sorted by distance at the last call. When agents move little between steps the next call
    visits them almost sorted, which makes the neighbour search several times cheaper; the
    neighbours found, and so the velocities, never depend on it. It resizes itself (and starts
    over) when E or n changes; one workspace per stream of calls.
    """

    def __init__(self) -> None:
        self._order = _NO_ORDER

    def _order_for(self, E: int, n: int) -> np.ndarray:
        """(E, n, n + 1) int32: row (e, i) is a permutation of 0..n."""
        if self._order.shape != (E, n, n + 1):
            self._order = np.empty((E, n, n + 1), np.int32)
            self._order[...] = np.arange(n + 1, dtype=np.int32)
        return self._order


def _shaped(value, name: str, shape: tuple, *, scalar_ok: bool = False) -> np.ndarray:
    """float64 C array of ``shape`` (a number broadcast if ``scalar_ok``); no copy if it is one."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: must be a numeric array of shape {shape}") from None
    if scalar_ok and a.ndim == 0:
        return np.full(shape, float(a))
    if a.shape != shape:
        what = "a number or an array" if scalar_ok else "an array"
        raise ConfigError(f"{name}: must be {what} of shape {shape}, got {a.shape}")
    return np.ascontiguousarray(a)


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


def _writable(a, name: str, shape: tuple, dtype) -> np.ndarray:
    if a is None:
        return np.empty(shape, dtype)
    if (
        not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != dtype
        or not a.flags.c_contiguous or not a.flags.writeable
    ):  # fmt: skip
        what = np.dtype(dtype).name
        raise ConfigError(f"{name}: must be a writeable C-contiguous {what} array of shape {shape}")
    return a


@functools.lru_cache(maxsize=4)
def _no_obstacles(E: int) -> ObstacleSet:
    return ObstacleSet(**{k: _frozen(v) for k, v in _empty_arrays(E, 0, 0).items()})


@functools.lru_cache(maxsize=4)
def _no_robot(E: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    return _frozen(np.zeros((E, _ROBOT_FIELDS))), _frozen(np.zeros((E, n), bool))


@njit(cache=True, error_model="numpy")
def _first_bad(pos, vel, pref, radius, vmax, active):
    """0 if every active agent's inputs are finite (radius, speed >= 0), else 1 + which not."""
    E, n = active.shape
    for e in range(E):
        for i in range(n):
            if not active[e, i]:
                continue
            if not (np.isfinite(pos[e, i, 0]) and np.isfinite(pos[e, i, 1])):
                return 1
            if not (np.isfinite(vel[e, i, 0]) and np.isfinite(vel[e, i, 1])):
                return 2
            if not (np.isfinite(pref[e, i, 0]) and np.isfinite(pref[e, i, 1])):
                return 3
            if not (np.isfinite(radius[e, i]) and radius[e, i] >= 0.0):
                return 4
            if not (np.isfinite(vmax[e, i]) and vmax[e, i] >= 0.0):
                return 5
    return 0


@njit(cache=True, inline="always", error_model="numpy")
def _lp1(px, py, dx, dy, no, radius, optx, opty, dir_opt):
    """linearProgram1 on lines stored as four arrays: (feasible, result x, result y)."""
    dot = px[no] * dx[no] + py[no] * dy[no]
    disc = dot * dot + radius * radius - (px[no] * px[no] + py[no] * py[no])
    if disc < 0.0:
        return False, 0.0, 0.0
    sq = math.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for k in range(no):
        den = dx[no] * dy[k] - dy[no] * dx[k]
        num = dx[k] * (py[no] - py[k]) - dy[k] * (px[no] - px[k])
        if abs(den) <= RVO_EPSILON:
            if num < 0.0:
                return False, 0.0, 0.0
            continue
        t = num / den
        if den >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False, 0.0, 0.0
    if dir_opt:
        t = t_right if optx * dx[no] + opty * dy[no] > 0.0 else t_left
    else:
        t = dx[no] * (optx - px[no]) + dy[no] * (opty - py[no])
        t = min(max(t, t_left), t_right)
    return True, px[no] + t * dx[no], py[no] + t * dy[no]


@njit(cache=True, inline="always", error_model="numpy")
def _lp2(px, py, dx, dy, nl, radius, optx, opty, dir_opt):
    """linearProgram2: (first infeasible line or nl, result x, result y)."""
    if dir_opt:
        rx, ry = optx * radius, opty * radius
    elif optx * optx + opty * opty > radius * radius:
        norm = math.sqrt(optx * optx + opty * opty)
        rx, ry = optx / norm * radius, opty / norm * radius
    else:
        rx, ry = optx, opty
    for k in range(nl):
        if dx[k] * (py[k] - ry) - dy[k] * (px[k] - rx) > 0.0:
            ok, nx, ny = _lp1(px, py, dx, dy, k, radius, optx, opty, dir_opt)
            if not ok:
                return k, rx, ry
            rx, ry = nx, ny
    return nl, rx, ry


@njit(cache=True, inline="always", error_model="numpy")
def _lp3(px, py, dx, dy, nl, n_obst, begin, radius, rx, ry, qpx, qpy, qdx, qdy):
    """linearProgram3, projected lines in the scratch arrays ``q*``: the result."""
    distance = 0.0
    for k in range(begin, nl):
        if dx[k] * (py[k] - ry) - dy[k] * (px[k] - rx) > distance:
            for m in range(n_obst):  # obstacle lines stay hard
                qpx[m], qpy[m], qdx[m], qdy[m] = px[m], py[m], dx[m], dy[m]
            nq = n_obst
            for j in range(n_obst, k):
                dt = dx[k] * dy[j] - dy[k] * dx[j]
                if abs(dt) <= RVO_EPSILON:
                    if dx[k] * dx[j] + dy[k] * dy[j] > 0.0:
                        continue
                    qx, qy = 0.5 * (px[k] + px[j]), 0.5 * (py[k] + py[j])
                else:
                    f = (dx[j] * (py[k] - py[j]) - dy[j] * (px[k] - px[j])) / dt
                    qx, qy = px[k] + f * dx[k], py[k] + f * dy[k]
                ex, ey = dx[j] - dx[k], dy[j] - dy[k]
                norm = math.sqrt(ex * ex + ey * ey)
                qpx[nq], qpy[nq], qdx[nq], qdy[nq] = qx, qy, ex / norm, ey / norm
                nq += 1
            fail, nx, ny = _lp2(qpx, qpy, qdx, qdy, nq, radius, -dy[k], dx[k], True)
            if fail >= nq:
                rx, ry = nx, ny
            distance = dx[k] * (py[k] - ry) - dy[k] * (px[k] - rx)
    return rx, ry


@njit(cache=True, inline="always", error_model="numpy")
def _obstacle_line_nb(e, k1, point, unit_dir, nxt, prv, cvx, px, py, vx, vy, ri, inv,
                      lpx, lpy, ldx, ldy, nl):  # fmt: skip
    """The compiled twin of ``_obstacle_line``: (add, point x, point y, direction x, y)."""
    k2 = nxt[e, k1]
    r1x, r1y = point[e, k1, 0] - px, point[e, k1, 1] - py
    r2x, r2y = point[e, k2, 0] - px, point[e, k2, 1] - py
    for m in range(nl):  # already covered by an earlier obstacle line?
        c1 = (inv * r1x - lpx[m]) * ldy[m] - (inv * r1y - lpy[m]) * ldx[m] - inv * ri
        c2 = (inv * r2x - lpx[m]) * ldy[m] - (inv * r2y - lpy[m]) * ldx[m] - inv * ri
        if c1 >= -RVO_EPSILON and c2 >= -RVO_EPSILON:
            return False, 0.0, 0.0, 0.0, 0.0
    d1 = r1x * r1x + r1y * r1y
    d2 = r2x * r2x + r2y * r2y
    rsq = ri * ri
    ox, oy = r2x - r1x, r2y - r1y
    s = (-r1x * ox - r1y * oy) / (ox * ox + oy * oy)
    dline = (-r1x - s * ox) ** 2 + (-r1y - s * oy) ** 2

    if s < 0.0 and d1 <= rsq:
        norm = math.sqrt(d1)
        if cvx[e, k1] and norm > 0.0:
            return True, 0.0, 0.0, -r1y / norm, r1x / norm
        return False, 0.0, 0.0, 0.0, 0.0
    if s > 1.0 and d2 <= rsq:
        norm = math.sqrt(d2)
        if cvx[e, k2] and r2x * unit_dir[e, k2, 1] - r2y * unit_dir[e, k2, 0] >= 0.0 and norm > 0.0:
            return True, 0.0, 0.0, -r2y / norm, r2x / norm
        return False, 0.0, 0.0, 0.0, 0.0
    if 0.0 <= s <= 1.0 and dline <= rsq:
        return True, 0.0, 0.0, -unit_dir[e, k1, 0], -unit_dir[e, k1, 1]

    if s < 0.0 and dline <= rsq:
        if not cvx[e, k1]:
            return False, 0.0, 0.0, 0.0, 0.0
        k2 = k1
        leg = math.sqrt(d1 - rsq)
        lx, ly = (r1x * leg - r1y * ri) / d1, (r1x * ri + r1y * leg) / d1
        rx, ry = (r1x * leg + r1y * ri) / d1, (-r1x * ri + r1y * leg) / d1
    elif s > 1.0 and dline <= rsq:
        if not cvx[e, k2]:
            return False, 0.0, 0.0, 0.0, 0.0
        k1 = k2
        leg = math.sqrt(d2 - rsq)
        lx, ly = (r2x * leg - r2y * ri) / d2, (r2x * ri + r2y * leg) / d2
        rx, ry = (r2x * leg + r2y * ri) / d2, (-r2x * ri + r2y * leg) / d2
    else:
        if cvx[e, k1]:
            leg = math.sqrt(d1 - rsq)
            lx, ly = (r1x * leg - r1y * ri) / d1, (r1x * ri + r1y * leg) / d1
        else:
            lx, ly = -unit_dir[e, k1, 0], -unit_dir[e, k1, 1]
        if cvx[e, k2]:
            leg = math.sqrt(d2 - rsq)
            rx, ry = (r2x * leg + r2y * ri) / d2, (-r2x * ri + r2y * leg) / d2
        else:
            rx, ry = unit_dir[e, k1, 0], unit_dir[e, k1, 1]

    kl = prv[e, k1]
    left_foreign = False
    right_foreign = False
    nlx, nly = -unit_dir[e, kl, 0], -unit_dir[e, kl, 1]
    if cvx[e, k1] and lx * nly - ly * nlx >= 0.0:
        lx, ly = nlx, nly
        left_foreign = True
    if cvx[e, k2] and rx * unit_dir[e, k2, 1] - ry * unit_dir[e, k2, 0] <= 0.0:
        rx, ry = unit_dir[e, k2, 0], unit_dir[e, k2, 1]
        right_foreign = True

    lcx, lcy = inv * (point[e, k1, 0] - px), inv * (point[e, k1, 1] - py)
    rcx, rcy = inv * (point[e, k2, 0] - px), inv * (point[e, k2, 1] - py)
    cx, cy = rcx - lcx, rcy - lcy
    same = k1 == k2
    t = 0.5 if same else ((vx - lcx) * cx + (vy - lcy) * cy) / (cx * cx + cy * cy)
    t_left = (vx - lcx) * lx + (vy - lcy) * ly
    t_right = (vx - rcx) * rx + (vy - rcy) * ry

    if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
        wx, wy = vx - lcx, vy - lcy
        norm = math.sqrt(wx * wx + wy * wy)
        if norm == 0.0:
            return False, 0.0, 0.0, 0.0, 0.0
        wx, wy = wx / norm, wy / norm
        return True, lcx + ri * inv * wx, lcy + ri * inv * wy, wy, -wx
    if t > 1.0 and t_right < 0.0:
        wx, wy = vx - rcx, vy - rcy
        norm = math.sqrt(wx * wx + wy * wy)
        if norm == 0.0:
            return False, 0.0, 0.0, 0.0, 0.0
        wx, wy = wx / norm, wy / norm
        return True, rcx + ri * inv * wx, rcy + ri * inv * wy, wy, -wx

    inf = math.inf
    d_cut = inf
    if not (t < 0.0 or t > 1.0 or same):
        d_cut = (vx - lcx - t * cx) ** 2 + (vy - lcy - t * cy) ** 2
    d_left = inf if t_left < 0.0 else (vx - lcx - t_left * lx) ** 2 + (vy - lcy - t_left * ly) ** 2
    d_right = inf
    if not t_right < 0.0:
        d_right = (vx - rcx - t_right * rx) ** 2 + (vy - rcy - t_right * ry) ** 2
    if d_cut <= d_left and d_cut <= d_right:
        dx, dy = -unit_dir[e, k1, 0], -unit_dir[e, k1, 1]
        return True, lcx - ri * inv * dy, lcy + ri * inv * dx, dx, dy
    if d_left <= d_right:
        if left_foreign:
            return False, 0.0, 0.0, 0.0, 0.0
        return True, lcx - ri * inv * ly, lcy + ri * inv * lx, lx, ly
    if right_foreign:
        return False, 0.0, 0.0, 0.0, 0.0
    dx, dy = -rx, -ry
    return True, rcx - ri * inv * dy, rcy + ri * inv * dx, dx, dy


@njit(cache=True, inline="always", error_model="numpy")
def _agent_u(px, py, vx, vy, ri, ox, oy, ovx, ovy, orad, inv_tau, inv_dt, lower):
    """The compiled twin of ``_agent_line`` before sharing: (u x, u y, direction x, y).

    Without overlap, both candidate projections are computed and one is selected: a
    mispredicted branch costs more than the arithmetic. The values are the reference's.
    """
    rpx, rpy = ox - px, oy - py
    rvx, rvy = vx - ovx, vy - ovy
    dsq = rpx * rpx + rpy * rpy
    cr = ri + orad
    crsq = cr * cr
    if dsq > crsq:
        wx, wy = rvx - inv_tau * rpx, rvy - inv_tau * rpy
        wlsq = wx * wx + wy * wy
        dot1 = wx * rpx + wy * rpy
        # Cut-off circle (wl > 0 whenever it is selected).
        wl = math.sqrt(wlsq)
        iw = 1.0 / wl
        cux, cuy = wx * iw, wy * iw
        kc = cr * inv_tau - wl
        # Legs.
        leg = math.sqrt(dsq - crsq)
        idsq = 1.0 / dsq
        left = rpx * wy - rpy * wx > 0.0
        lx, ly = (rpx * leg - rpy * cr) * idsq, (rpx * cr + rpy * leg) * idsq
        rx, ry = -((rpx * leg + rpy * cr) * idsq), -((-rpx * cr + rpy * leg) * idsq)
        dx = lx if left else rx
        dy = ly if left else ry
        dot2 = rvx * dx + rvy * dy
        cut = dot1 < 0.0 and dot1 * dot1 > crsq * wlsq
        if cut:
            return kc * cux, kc * cuy, cuy, -cux
        return dot2 * dx - rvx, dot2 * dy - rvy, dx, dy
    wx, wy = rvx - inv_dt * rpx, rvy - inv_dt * rpy
    wl = math.sqrt(wx * wx + wy * wy)
    if wl > 0.0:
        ux, uy = wx / wl, wy / wl
    else:
        d = math.sqrt(dsq)
        if d > 0.0:
            ux, uy = -rpx / d, -rpy / d
        else:
            ux, uy = (-1.0, 0.0) if lower else (1.0, 0.0)
    k = cr * inv_dt - wl
    return k * ux, k * uy, uy, -ux


@njit(cache=True, inline="always", error_model="numpy")
def _nearest(e, i, pos, active, robot, sees_robot, nd_sq, cap, nb_d, nb_j):
    """RVO2's insertion in index order, the robot last (index n), with a range that shrinks
    to the farthest kept once ``cap`` are kept. Fills ``nb_j[:nn]`` nearest first; -> nn."""
    n = pos.shape[1]
    px, py = pos[e, i, 0], pos[e, i, 1]
    nn = 0
    if cap == 0:
        return 0
    range_sq = nd_sq
    for j in range(n + 1):
        if j == n:
            if not sees_robot:
                continue
            d = (px - robot[e, 0]) ** 2 + (py - robot[e, 1]) ** 2
        else:
            if j == i or not active[e, j]:
                continue
            d = (px - pos[e, j, 0]) ** 2 + (py - pos[e, j, 1]) ** 2
        if d < range_sq:
            if nn < cap:
                nn += 1
            m = nn - 1
            while m > 0 and d < nb_d[m - 1]:
                nb_d[m], nb_j[m] = nb_d[m - 1], nb_j[m - 1]
                m -= 1
            nb_d[m], nb_j[m] = d, j
            if nn == cap:
                range_sq = nb_d[nn - 1]
    return nn


@njit(cache=True, inline="always", error_model="numpy")
def _nearest_ordered(e, i, pos, active, robot, sees_robot, nd_sq, cap, order, sd, sj, nb_j):
    """The same neighbours as ``_nearest``, visiting candidates in the workspace's order.

    Sorts every candidate by (distance, index) and writes that order back (``order[e, i]``
    stays a permutation of 0..n, the robot being n), so that the next step, with agents moved
    a little, visits them almost sorted: the insertion then rarely shifts and its branches
    predict well.
    """
    n = pos.shape[1]
    px, py = pos[e, i, 0], pos[e, i, 1]
    cnt = 0
    sd[0] = -1.0  # sentinel: squared distances are >= 0
    skipped = n + 2  # sj[1..cnt] sorted candidates, then the skipped ones from the end
    for t in range(n + 1):
        j = order[e, i, t]
        if j == n:
            if not sees_robot:
                skipped -= 1
                sj[skipped] = j
                continue
            d = (px - robot[e, 0]) ** 2 + (py - robot[e, 1]) ** 2
        else:
            if j == i or not active[e, j]:
                skipped -= 1
                sj[skipped] = j
                continue
            d = (px - pos[e, j, 0]) ** 2 + (py - pos[e, j, 1]) ** 2
        cnt += 1
        m = cnt
        while d < sd[m - 1] or (d == sd[m - 1] and j < sj[m - 1]):
            sd[m], sj[m] = sd[m - 1], sj[m - 1]
            m -= 1
        sd[m], sj[m] = d, j
    for t in range(n + 1):
        order[e, i, t] = sj[t + 1]
    nn = 0
    for t in range(min(cnt, cap)):
        if not sd[t + 1] < nd_sq:
            break
        nb_j[t] = sj[t + 1]
        nn += 1
    return nn


@njit(cache=True, error_model="numpy")
def _orca_kernel(pos, vel, pref, radius, vmax, active, tau, tau_o, dt, nd, mn,
                 point, unit_dir, nxt, prv, cvx, n_poly, p_start, p_size, p_center, p_radius,
                 robot, has_robot, reactive, order, use_order, out):  # fmt: skip
    E, n = pos.shape[0], pos.shape[1]
    V = point.shape[1]
    cap = min(mn, n)  # n - 1 other agents + the robot
    cand_d = np.empty(max(V, 1))  # obstacle neighbours: squared distance, edge
    cand_k = np.empty(max(V, 1), np.int64)
    nb_d = np.empty(max(cap, 1))  # agent neighbours: squared distance, index (n: the robot)
    nb_j = np.empty(max(cap, 1), np.int64)
    sd = np.empty(n + 2)  # the workspace's full sorted candidate list, 1-based (0: sentinel)
    sj = np.empty(n + 2, np.int64)
    L = max(V + cap, 1)
    lpx, lpy, ldx, ldy = np.empty(L), np.empty(L), np.empty(L), np.empty(L)  # ORCA lines
    qpx, qpy, qdx, qdy = np.empty(L), np.empty(L), np.empty(L), np.empty(L)  # LP3's projections
    inv_tau, inv_tau_o, inv_dt = 1.0 / tau, 1.0 / tau_o, 1.0 / dt
    nd_sq = nd * nd
    for e in range(E):
        for i in range(n):
            if not active[e, i]:
                out[e, i, 0] = 0.0
                out[e, i, 1] = 0.0
                continue
            px, py = pos[e, i, 0], pos[e, i, 1]
            vx, vy = vel[e, i, 0], vel[e, i, 1]
            ri, vm = radius[e, i], vmax[e, i]

            # Obstacle neighbours, sorted by distance (stable); a polygon whose bounding circle
            # is out of range is skipped whole (with a margin, so no edge in range is lost).
            o_range = tau_o * vm + ri
            o_range_sq = o_range * o_range
            nc = 0
            for q in range(n_poly[e]):
                cx, cy = p_center[e, q, 0] - px, p_center[e, q, 1] - py
                far = o_range * (1.0 + 1e-9) + 1e-9 + p_radius[e, q]
                if cx * cx + cy * cy > far * far:
                    continue
                for k in range(p_start[e, q], p_start[e, q] + p_size[e, q]):
                    k2 = nxt[e, k]
                    ax, ay = point[e, k, 0], point[e, k, 1]
                    bx, by = point[e, k2, 0], point[e, k2, 1]
                    if (ax - px) * (by - ay) - (ay - py) * (bx - ax) < 0.0:
                        ex, ey = bx - ax, by - ay
                        t = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
                        if t < 0.0:
                            d = (px - ax) ** 2 + (py - ay) ** 2
                        elif t > 1.0:
                            d = (px - bx) ** 2 + (py - by) ** 2
                        else:
                            d = (px - (ax + t * ex)) ** 2 + (py - (ay + t * ey)) ** 2
                        if d < o_range_sq:
                            m = nc
                            while m > 0 and d < cand_d[m - 1]:
                                cand_d[m], cand_k[m] = cand_d[m - 1], cand_k[m - 1]
                                m -= 1
                            cand_d[m], cand_k[m] = d, k
                            nc += 1
            nl = 0
            for c in range(nc):
                add, qx, qy, ddx, ddy = _obstacle_line_nb(
                    e, cand_k[c], point, unit_dir, nxt, prv, cvx, px, py, vx, vy, ri, inv_tau_o,
                    lpx, lpy, ldx, ldy, nl,
                )  # fmt: skip
                if add:
                    lpx[nl], lpy[nl], ldx[nl], ldy[nl] = qx, qy, ddx, ddy
                    nl += 1
            n_obst = nl

            # Agent neighbours: the cap nearest strictly within nd, by (distance, index).
            sees_robot = has_robot and reactive[e, i]
            if use_order and cap > 0:
                nn = _nearest_ordered(e, i, pos, active, robot, sees_robot, nd_sq, cap, order,
                                      sd, sj, nb_j)  # fmt: skip
            else:
                nn = _nearest(e, i, pos, active, robot, sees_robot, nd_sq, cap, nb_d, nb_j)
            for c in range(nn):
                j = nb_j[c]
                if j == n:  # the robot never reciprocates: full responsibility
                    ux, uy, ddx, ddy = _agent_u(
                        px, py, vx, vy, ri, robot[e, 0], robot[e, 1], robot[e, 2], robot[e, 3],
                        robot[e, 4], inv_tau, inv_dt, True,
                    )  # fmt: skip
                    share = 1.0
                else:
                    ux, uy, ddx, ddy = _agent_u(
                        px, py, vx, vy, ri, pos[e, j, 0], pos[e, j, 1], vel[e, j, 0],
                        vel[e, j, 1], radius[e, j], inv_tau, inv_dt, i < j,
                    )  # fmt: skip
                    share = 0.5
                lpx[nl], lpy[nl] = vx + share * ux, vy + share * uy
                ldx[nl], ldy[nl] = ddx, ddy
                nl += 1

            fail, rx, ry = _lp2(lpx, lpy, ldx, ldy, nl, vm, pref[e, i, 0], pref[e, i, 1], False)
            if fail < nl:
                rx, ry = _lp3(lpx, lpy, ldx, ldy, nl, n_obst, fail, vm, rx, ry, qpx, qpy, qdx, qdy)
            s2 = rx * rx + ry * ry
            if s2 > vm * vm:  # rounding only: the LP keeps to the disk
                k = vm / math.sqrt(s2)
                rx, ry = rx * k, ry * k
                if rx * rx + ry * ry > vm * vm:
                    rx, ry = rx * (1.0 - 1e-15), ry * (1.0 - 1e-15)
            out[e, i, 0] = rx
            out[e, i, 1] = ry
