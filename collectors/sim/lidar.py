"""A 360-degree planar LiDAR for every env of a batch at once: exact analytic rays, or MuJoCo's.

Beam ``j`` points at ``yaw - pi + j * 2*pi / beams`` in the world (``-pi + j * inc`` in the robot
frame, the LaserScan convention of :mod:`vopdata.records`), from the robot base at
``mount_height`` above the floor, horizontally. Robot geoms are excluded by their geom group
(``arena.ROBOT_GROUP``), which also covers plug-in robots with many bodies.

Back ends (:meth:`Lidar.cast_envs` picks; every one gives the same scans, tested):

* ``analytic`` (:mod:`vopdata.collectors.sim.raycast`): when every ray-visible geom of the arena
  is a wall face or an obstacle slot, the envs whose present obstacles are all cylinders and
  boxes are cast in closed form with MuJoCo's formulas (agreement with ``mj_multiRay`` within
  1e-4 m on every beam of every scenario, hit ids equal but at ties; tested). Envs with a mesh
  obstacle in the scene fall back to MuJoCo's rays, per env;
* ``multiray``: one ``mujoco.mj_multiRay`` call per env (:meth:`Lidar.cast_each` on one scratch
  ``MjData``, :meth:`Lidar.cast_multiray` on per-env ones);
* ``batch``: :meth:`mujoco.batch.Batch.ray`, every beam of every env in one C call (bit for
  bit ``multiray``'s distances: both intersect every geom with ``mju_rayGeom``).

MuJoCo's rays are ``multiray`` from MuJoCo 4.2 (about 4x faster there than in 4.0: 25 against
100 us per 360-beam scan, Python loop included) and ``batch`` before (``Batch.ray``, which casts
each ray alone, stayed at about 43 us). The environment variable ``VOPDATA_LIDAR`` chooses:
``auto`` (the default: analytic where it applies), or ``mujoco`` (MuJoCo's rays everywhere,
for comparisons and benchmarks); ``Lidar(..., backend=)`` overrides it.

Noise model (all off with ``noise_sigma = dropout = 0``, e.g. ``--lidar-noise 0``): each beam
that returns is dropped with probability ``dropout``, and a kept one gets Gaussian range noise
of standard deviation ``noise_sigma``; noisy ranges are clipped to ``[range_min, range_max]``. A beam
with no hit within ``range_max`` (or dropped) is written as ``+inf`` (the schema policy) or as
``range_max`` (``no_return: max``). Sensor noise uses its own random stream, so the world and the
driver's draws do not depend on whether noise is on.
"""

from __future__ import annotations

import math
import os

import mujoco
import numba
import numpy as np

from vopdata.collectors.sim.arena import RAY_GEOMGROUP, ArenaModel
from vopdata.collectors.sim.raycast import cast_primitives, supported_arena, wall_faces
from vopdata.collectors.sim.scenario import LidarConfig
from vopdata.errors import ConfigError
from vopdata.schema import OBS_ID, OBS_KIND, OBS_OBJECT, OBS_X, ObstacleKind, beam_angles

__all__ = ["BACKENDS", "MULTIRAY_FASTER", "Lidar", "fill_rays"]

_CIRCLE = int(ObstacleKind.CIRCLE)
_BOX = int(ObstacleKind.BOX)
_POLYGON = int(ObstacleKind.POLYGON)


def _version(v: str) -> tuple[int, ...]:
    return tuple(int(p) for p in v.split(".")[:2] if p.isdigit())


#: True where one ``mj_multiRay`` per env beats ``Batch.ray`` (see the module docstring).
MULTIRAY_FASTER = _version(mujoco.__version__) >= (4, 2)

#: Values of ``VOPDATA_LIDAR`` (and ``Lidar(backend=)``): see the module docstring.
BACKENDS = ("auto", "mujoco")


def _backend(given: str | None) -> str:
    b = (given if given is not None else os.environ.get("VOPDATA_LIDAR", "auto")).strip().lower()
    if b not in BACKENDS:
        raise ConfigError(f"VOPDATA_LIDAR={b!r}: must be one of {', '.join(BACKENDS)}")
    return b


class Lidar:
    """Casts scans for ``E`` envs of a :class:`mujoco.batch.Batch` over ``arena.model``."""

    def __init__(self, cfg: LidarConfig, arena: ArenaModel, envs: int,
                 backend: str | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self.arena = arena
        B = cfg.beams
        a = beam_angles(B)
        self._dirs = np.stack([np.cos(a), np.sin(a), np.zeros(B)], axis=-1)  # (B, 3) robot frame
        self._pnt = np.zeros((envs, B, 3))
        self._vec = np.zeros((envs, B, 3))
        self._exclude = np.full((envs, B), arena.robot.base_body, dtype=np.int32)
        self._scratch: mujoco.MjData | None = None  # cast_each's kinematics, made on first use
        self.backend = _backend(backend)
        base = arena.robot.base_body
        #: True where the analytic caster serves this arena (envs with meshes still fall back).
        self.analytic = self.backend == "auto" and supported_arena(
            arena.model, RAY_GEOMGROUP, base, arena.wall_geom, arena.slot_geom
        )
        self._walls = wall_faces(arena.model, arena.wall_geom)
        self._slot_geom = np.ascontiguousarray(arena.slot_geom, dtype=np.int32)
        self._slot_mocap = np.ascontiguousarray(arena.slot_mocap, dtype=np.int64)
        self.fallback_envs = 0  # envs cast by MuJoCo's rays so far while analytic (meshes)

    def _fill(self, x, y, yaw):
        n = x.shape[0]
        fill_rays(x, y, yaw, float(self.cfg.mount_height), self._dirs, self._pnt[:n],
                  self._vec[:n])  # fmt: skip

    def cast(self, batch, x: np.ndarray, y: np.ndarray, yaw: np.ndarray):
        """Raw hits for every env: distances (E, B) (-1 = no hit) and geom ids (E, B)."""
        self._fill(x, y, yaw)
        return batch.ray(self._pnt, self._vec, geomgroup=RAY_GEOMGROUP, flg_static=True,
                         bodyexclude=self._exclude)  # fmt: skip

    def cast_envs(self, batch, models, qpos, mocap_pos, mocap_quat, x, y, yaw, rows=None):
        """Raw hits as :meth:`cast`: analytic where it applies, else MuJoCo's faster rays.

        ``models`` are the envs' models (those given to ``batch.set_models``), ``qpos``,
        ``mocap_pos`` and ``mocap_quat`` the batch's bound state rows, ``rows`` (E, M,
        OBSTACLE_FIELDS) the obstacle rows of this instant (None: MuJoCo's rays). Distances
        beyond ``range_max`` may differ between back ends (a miss or a far hit); every consumer
        treats both as no return.
        """
        if self.analytic and rows is not None:
            return self.cast_analytic(models, qpos, mocap_pos, mocap_quat, x, y, yaw, rows)
        if MULTIRAY_FASTER:
            return self.cast_each(models, qpos, mocap_pos, mocap_quat, x, y, yaw)
        return self.cast(batch, x, y, yaw)

    def cast_analytic(self, models, qpos, mocap_pos, mocap_quat, x, y, yaw, rows):
        """:mod:`~vopdata.collectors.sim.raycast`'s exact rays; envs it flags (a mesh in the
        scene) through :meth:`cast_each`. Arguments as :meth:`cast_envs`."""
        E, B = x.shape[0], self.cfg.beams
        dist = np.empty((E, B))
        gid = np.empty((E, B), dtype=np.int32)
        fb = np.empty(E, dtype=np.bool_)
        f64 = lambda v: np.ascontiguousarray(v, dtype=np.float64)  # noqa: E731
        w = self._walls
        cast_primitives(f64(x), f64(y), f64(yaw), self._dirs, float(self.cfg.mount_height),
                        float(self.cfg.range_max) + 1.0, rows, mocap_pos, mocap_quat,
                        self._slot_mocap, self._slot_geom, w.pos, w.mat, w.size, w.ends, w.geom,
                        dist, gid, fb)  # fmt: skip
        if fb.any():
            idx = np.flatnonzero(fb)
            self.fallback_envs += idx.shape[0]
            self._fill(x, y, yaw)
            self._each(idx, models, qpos, mocap_pos, mocap_quat, dist, gid)
        return dist, gid

    def cast_each(self, models, qpos, mocap_pos, mocap_quat, x, y, yaw):
        """The scans of :meth:`cast` by one ``mj_multiRay`` per env on one scratch ``MjData``.

        Each env's state rows are copied in and ``mj_kinematics`` places its geoms, as
        ``Batch.ray`` does per simulation; the batch's own state is untouched. Hits beyond
        ``range_max + 1`` are cut off (-1, a miss), which every consumer of :meth:`cast` treats
        the same as a hit there (ranges are clipped at ``range_max``).
        """
        E, B = x.shape[0], self.cfg.beams
        self._fill(x, y, yaw)
        dist = np.empty((E, B))
        gid = np.empty((E, B), dtype=np.int32)
        self._each(range(E), models, qpos, mocap_pos, mocap_quat, dist, gid)
        return dist, gid

    def _each(self, envs, models, qpos, mocap_pos, mocap_quat, dist, gid) -> None:
        """:meth:`cast_each` for envs ``envs`` into ``dist``, ``gid`` (rays already filled)."""
        if self._scratch is None:
            self._scratch = mujoco.MjData(self.arena.model)
        d = self._scratch
        B = self.cfg.beams
        base, cut = self.arena.robot.base_body, self.cfg.range_max + 1.0
        pnt, vec = self._pnt, self._vec.reshape(self._vec.shape[0], -1)
        kin, ray = mujoco.mj_kinematics, mujoco.mj_multiRay
        for e in envs:
            m = models[e]
            d.qpos[:] = qpos[e]
            d.mocap_pos[:] = mocap_pos[e]
            d.mocap_quat[:] = mocap_quat[e]
            kin(m, d)
            ray(m, d, pnt[e, 0], vec[e], RAY_GEOMGROUP, 1, base, gid[e], dist[e], None, B, cut)

    def cast_multiray(self, model, datas, x, y, yaw):
        """The same scans through ``mj_multiRay``, one call per env on ``datas[e]``."""
        E, B = x.shape[0], self.cfg.beams
        self._fill(x, y, yaw)
        dist = np.zeros((E, B))
        gid = np.zeros((E, B), dtype=np.int32)
        for e in range(E):
            vec = np.ascontiguousarray(self._vec[e]).reshape(-1)
            mujoco.mj_kinematics(model, datas[e])
            mujoco.mj_multiRay(model, datas[e], self._pnt[e, 0], vec, RAY_GEOMGROUP, 1,
                               self.arena.robot.base_body, gid[e], dist[e], None, B,
                               self.cfg.range_max + 1.0)  # fmt: skip
        return dist, gid

    def ranges(self, dist: np.ndarray, rng: np.random.Generator | None, vector=None, clear=None):
        """Logged ranges (E, B) float32 from raw distances, with noise and the no-return policy.

        Args:
            dist: (E, B) raw distances of :meth:`cast` (-1 = no hit).
            rng: the sensor's random stream (None: no noise). Draws are made only for beams that
                return, in beam order: a dropout draw (when ``dropout > 0``), then a Gaussian
                draw for each kept beam (when ``noise_sigma > 0``).
            vector: optional (E, >= B) float32 array whose first B columns receive the ranges
                with missing returns as ``range_max`` (the drivers' observation).
            clear: optional (E,) array receiving the nearest true (noise-free) return.
        """
        cfg = self.cfg
        E, B = dist.shape
        sigma = float(cfg.noise_sigma) if rng is not None else 0.0
        dropout = float(cfg.dropout) if rng is not None else 0.0
        out = np.empty(dist.shape, dtype=np.float32)
        miss = np.inf if cfg.no_return == "inf" else cfg.range_max
        vec = vector if vector is not None else np.empty((E, B), dtype=np.float32)
        near = clear if clear is not None else np.empty(E)
        gen = rng if rng is not None else _NO_RNG
        _ranges_kernel(dist, gen, sigma, dropout, float(cfg.range_min), float(cfg.range_max),
                       float(miss), out, vec, near)  # fmt: skip
        return out

    def visible(self, dist, gid, x, y, yaw, rows, footprints=None) -> np.ndarray:
        """Visible fraction (E, M) of each obstacle row: beams that hit it / beams it spans.

        The span is the exact angular interval the obstacle's shape covers from the sensor; an
        obstacle entirely beyond ``range_max`` is 0 and absent rows are NaN. A POLYGON row
        carries its *object's* fraction (OBS_OBJECT): the beams that hit the object's geom (a
        mesh is one geom for all its pieces) over the beams its pieces' union spans. POLYGON
        rows are NaN without ``footprints``.

        Args:
            footprints: (E, M, K, 2) world-frame vertices of the POLYGON rows (NaN-padded), as
                :meth:`ObstacleField.footprints`; None: no polygons.
        """
        out = np.full(rows.shape[:2], np.nan)
        fp = _NO_VERTS if footprints is None else np.ascontiguousarray(footprints, np.float64)
        _visible_kernel(dist, gid, self.arena.geom_row, float(self.cfg.range_max), x, y, yaw,
                        rows, fp, out)  # fmt: skip
        return out


_NO_VERTS = np.zeros((1, 1, 0, 2))  # no polygon vertices: POLYGON rows stay NaN
_NO_RNG = np.random.default_rng(0)  # never drawn from: sigma = dropout = 0 without a stream


@numba.njit(cache=True)
def _ranges_kernel(dist, rng, sigma, dropout, rmin, rmax, miss, out, vec, near):
    """Logged ranges: noisy returns clipped to [rmin, rmax]; misses and drops written as miss.

    Noise is drawn here, only for the beams that return: drawing a full (E, B) array with numpy
    cost more than the whole kernel. Also writes the ranges with misses as ``rmax`` into
    ``vec[:, :B]`` and the nearest true return per env into ``near`` (inf when nothing is in
    range).
    """
    E, B = dist.shape
    for e in range(E):
        m = np.inf
        for j in range(B):
            d = dist[e, j]
            if d < 0.0 or d > rmax:
                out[e, j] = miss
                vec[e, j] = rmax
                continue
            if d < m:
                m = d
            if dropout > 0.0 and rng.random() < dropout:
                out[e, j] = miss
                vec[e, j] = rmax
                continue
            if sigma > 0.0:
                d += sigma * rng.standard_normal()
            d = min(max(d, rmin), rmax)
            out[e, j] = d
            vec[e, j] = d
        near[e] = m


def fill_rays(x, y, yaw, z: float, dirs: np.ndarray, pnt: np.ndarray, vec: np.ndarray) -> None:
    """World ray origins and directions (E, R, 3) for robots at world poses ``x, y, yaw`` (E,).

    Every ray starts at the robot's (x, y) at height ``z``; ``dirs`` (R, 3) are unit directions
    in the robot frame (x forward, y left, z up), turned by each robot's yaw.
    """
    f64 = lambda v: np.ascontiguousarray(v, dtype=np.float64)  # noqa: E731
    _fill_rays(f64(x), f64(y), f64(yaw), float(z), dirs, pnt, vec)


@numba.njit(cache=True)
def _fill_rays(x, y, yaw, z, dirs, pnt, vec):
    for e in range(x.shape[0]):
        c, s = math.cos(yaw[e]), math.sin(yaw[e])
        for j in range(dirs.shape[0]):
            pnt[e, j, 0] = x[e]
            pnt[e, j, 1] = y[e]
            pnt[e, j, 2] = z
            vec[e, j, 0] = c * dirs[j, 0] - s * dirs[j, 1]
            vec[e, j, 1] = s * dirs[j, 0] + c * dirs[j, 1]
            vec[e, j, 2] = dirs[j, 2]


@numba.njit(cache=True)
def _span_count(lo, hi, inc, beams):
    """Number of beam angles -pi + j*inc (mod 2 pi) inside [lo, hi] (radians, hi - lo < 2 pi)."""
    t_lo = (lo + math.pi) / inc
    t_hi = (hi + math.pi) / inc
    n = math.floor(t_hi) - math.ceil(t_lo) + 1
    return min(max(n, 0), beams)


@numba.njit(cache=True)
def _rel_angle(px, py, ox, oy, yaw):
    return math.atan2(py - oy, px - ox) - yaw


@numba.njit(cache=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True)
def _polygon_span(vx, vy, k, ox, oy, yaw, inc, beams, cover):
    """Mark in ``cover`` (B,) the beams of a sensor at (ox, oy, yaw) that cross the convex ccw
    polygon ``vx[:k], vy[:k]`` (world frame); returns (inside, distance to it)."""
    inside = True
    near = 1e18
    for i in range(k):
        ax, ay = vx[i], vy[i]
        bx, by = vx[(i + 1) % k], vy[(i + 1) % k]
        ex, ey = bx - ax, by - ay
        qx, qy = ox - ax, oy - ay
        if ex * qy - ey * qx < 0.0:  # right of a ccw edge: outside
            inside = False
        ll = ex * ex + ey * ey
        t = 0.0 if ll <= 0.0 else max(0.0, min(1.0, (qx * ex + qy * ey) / ll))
        near = min(near, math.hypot(qx - t * ex, qy - t * ey))
    if inside:
        return True, 0.0
    mx, my = 0.0, 0.0
    for i in range(k):
        mx += vx[i] / k
        my += vy[i] / k
    mid = _wrap(_rel_angle(mx, my, ox, oy, yaw))
    lo, hi = 1e9, -1e9
    for i in range(k):  # a convex polygon not holding the sensor spans less than pi
        a = _wrap(_rel_angle(vx[i], vy[i], ox, oy, yaw) - mid)
        lo, hi = min(lo, a), max(hi, a)
    j0 = math.ceil((mid + lo + math.pi) / inc)
    j1 = math.floor((mid + hi + math.pi) / inc)
    for j in range(j0, j1 + 1):
        cover[j % beams] = True
    return False, near


@numba.njit(cache=True)
def _visible_kernel(dist, gid, geom_row, range_max, xs, ys, yaws, rows, verts, out):
    E, B = dist.shape
    M = rows.shape[1]
    inc = 2.0 * math.pi / B
    hits = np.zeros(M)
    obj = np.full(M, -1, np.int64)  # per POLYGON row, the row of its object's first piece
    cover = np.zeros((M, B), np.bool_)  # per object row, the beams its pieces span
    obj_full = np.zeros(M, np.bool_)
    obj_near = np.zeros(M)
    obj_hits = np.zeros(M)
    for e in range(E):
        hits[:] = 0.0
        for j in range(B):
            g = gid[e, j]
            if g >= 0 and dist[e, j] <= range_max:
                r = geom_row[g]
                if r >= 0:
                    hits[r] += 1.0
        ox, oy, yaw = xs[e], ys[e], yaws[e]
        # POLYGON rows: one span per object, the union of its pieces' (OBS_OBJECT).
        obj[:] = -1
        cover[:, :] = False
        obj_full[:] = False
        obj_near[:] = 1e18
        obj_hits[:] = 0.0
        if verts.shape[2] > 0:
            for m in range(M):
                if rows[e, m, OBS_X] != rows[e, m, OBS_X] or int(rows[e, m, OBS_KIND]) != _POLYGON:
                    continue
                o = m
                for m0 in range(M):  # the row whose id is this row's object
                    if (
                        rows[e, m0, OBS_X] == rows[e, m0, OBS_X]
                        and rows[e, m0, OBS_ID] == rows[e, m, OBS_OBJECT]
                    ):
                        o = m0
                        break
                obj[m] = o
                obj_hits[o] += hits[m]
                k = 0
                while k < verts.shape[2] and verts[e, m, k, 0] == verts[e, m, k, 0]:
                    k += 1
                if k < 3:
                    continue
                inside, near = _polygon_span(verts[e, m, :k, 0], verts[e, m, :k, 1], k, ox, oy,
                                             yaw, inc, B, cover[o])  # fmt: skip
                obj_full[o] = obj_full[o] or inside
                obj_near[o] = min(obj_near[o], near)
        for m in range(M):
            cx = rows[e, m, 2]
            if cx != cx:  # NaN row: absent
                continue
            cy = rows[e, m, 3]
            kind = int(rows[e, m, OBS_KIND])
            if kind == _POLYGON:
                o = obj[m]
                if o < 0:
                    continue  # no vertices: unknown (NaN)
                if obj_full[o]:
                    span = B
                elif obj_near[o] > range_max:
                    span = 0
                else:
                    span = 0
                    for j in range(B):
                        if cover[o, j]:
                            span += 1
                out[e, m] = 0.0 if span == 0 else min(1.0, obj_hits[o] / span)
                continue
            oyaw = rows[e, m, 4]
            sx, sy = rows[e, m, 5], rows[e, m, 6]
            mid = _wrap(_rel_angle(cx, cy, ox, oy, yaw))
            dc = math.hypot(cx - ox, cy - oy)
            lo, hi, near = 0.0, 0.0, 0.0
            full = False
            if kind == _CIRCLE:
                rad = 0.5 * sx
                if dc <= rad:
                    full = True
                else:
                    h = math.asin(rad / dc)
                    lo, hi, near = mid - h, mid + h, dc - rad
            else:
                if kind == _BOX:
                    c, s = math.cos(oyaw), math.sin(oyaw)
                    ax, ay = 0.5 * sx, 0.5 * sy
                    lo, hi, near = 1e9, -1e9, 1e9
                    # Inside the box (never in a valid scene): treat as full.
                    lx = (ox - cx) * c + (oy - cy) * s
                    ly = -(ox - cx) * s + (oy - cy) * c
                    if abs(lx) <= ax and abs(ly) <= ay:
                        full = True
                    else:
                        for k in range(4):
                            u = ax if k & 1 else -ax
                            v = ay if k & 2 else -ay
                            px, py = cx + u * c - v * s, cy + u * s + v * c
                            a = _wrap(_rel_angle(px, py, ox, oy, yaw) - mid)
                            lo, hi = min(lo, a), max(hi, a)
                        lo, hi = mid + lo, mid + hi
                        # nearest point of the box: clamp in its own frame
                        qx, qy = max(-ax, min(ax, lx)), max(-ay, min(ay, ly))
                        near = math.hypot(lx - qx, ly - qy)
                else:  # SEGMENT
                    c, s = math.cos(oyaw), math.sin(oyaw)
                    hl = 0.5 * sx
                    x0, y0, x1, y1 = cx - hl * c, cy - hl * s, cx + hl * c, cy + hl * s
                    a0 = _wrap(_rel_angle(x0, y0, ox, oy, yaw) - mid)
                    a1 = _wrap(_rel_angle(x1, y1, ox, oy, yaw) - mid)
                    lo, hi = mid + min(a0, a1), mid + max(a0, a1)
                    t = (ox - x0) * c + (oy - y0) * s
                    t = max(0.0, min(sx, t))
                    near = math.hypot(x0 + t * c - ox, y0 + t * s - oy)
            if full:
                span = B
            elif near > range_max:
                span = 0
            else:
                span = _span_count(lo, hi, inc, B)
            out[e, m] = 0.0 if span == 0 else min(1.0, hits[m] / span)
