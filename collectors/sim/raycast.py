"""An exact planar ray caster for arenas of primitives, batched over envs (numba).

The LiDAR's rays are horizontal, at ``mount_height`` above the floor. In an arena whose
ray-visible geoms are only the walls' inner faces (one-sided plane rectangles) and cylinder and
box obstacles standing on the floor, every beam's first hit is a 2-D problem: the beam against
the walls' segments (front side only), circles and turned rectangles. This module solves it in
closed form, with MuJoCo's own formulas (``engine_ray.c``: ``ray_plane``, the round side of
``ray_cylinder``, the side faces of ``ray_box``) written in the same order of operations, on the
same inputs (the geoms' world poses that ``mj_kinematics`` would compute: the mocap rows and the
walls' compiled frames), so it agrees with ``mj_multiRay`` to rounding (tested within 1e-4 m on
every scenario; most beams bit for bit).

Speed comes from angular culling: each primitive is tested only against the beams inside the
angle it subtends from the sensor (plus a margin), so an env costs about the beams its walls and
obstacles span, not ``beams x geoms``.

What is not supported is left to MuJoCo, per env: :func:`cast_primitives` flags an env in which
a present obstacle row is neither a circle nor a box (a mesh's POLYGON piece: its ray-visible
geom is the concave mesh, whose slice at the mount height is not the logged footprint), and the
caller casts those envs with ``mj_multiRay``. :func:`supported_arena` says whether a compiled
arena qualifies at all (every ray-visible geom a wall face or an obstacle slot).

Ties (two geoms at the same distance, e.g. two walls meeting in a corner) go, as in MuJoCo, to
the lower geom id: walls first, then the slots in order, a later hit replacing an earlier one
only when strictly nearer.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np

from vopdata.schema import OBS_KIND, OBS_SIZE_X, OBS_SIZE_Y, OBS_X, ObstacleKind

__all__ = ["WallFaces", "cast_primitives", "supported_arena", "wall_faces"]

_CIRCLE = int(ObstacleKind.CIRCLE)
_BOX = int(ObstacleKind.BOX)
_MINVAL = 1e-15  # MuJoCo's mjMINVAL
_MARGIN = 1e-7  # rad added to each side of a primitive's angular span: culling stays conservative


class WallFaces:
    """The walls' ray-visible faces in the world frame, as ``mj_kinematics`` places them.

    Attributes:
        pos: (W, 3) face centres.
        mat: (W, 9) row-major rotation (local z the front normal, local x along the wall).
        size: (W, 2) half length, half height.
        ends: (W, 4) x0, y0, x1, y1 of the face's bottom edge line (for culling only).
        geom: (W,) int32 geom ids.
    """

    def __init__(self, pos, mat, size, geom) -> None:
        self.pos = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3)
        self.mat = np.ascontiguousarray(mat, dtype=np.float64).reshape(-1, 9)
        self.size = np.ascontiguousarray(size, dtype=np.float64).reshape(-1, 3)[:, :2].copy()
        self.geom = np.ascontiguousarray(geom, dtype=np.int32).reshape(-1)
        ax, ay = self.mat[:, 0], self.mat[:, 3]  # local x in the world (column 0)
        h = self.size[:, 0]
        self.ends = np.stack([self.pos[:, 0] - h * ax, self.pos[:, 1] - h * ay,
                              self.pos[:, 0] + h * ax, self.pos[:, 1] + h * ay], -1)  # fmt: skip


def wall_faces(model: mujoco.MjModel, geoms: np.ndarray) -> WallFaces:
    """The faces ``geoms`` (plane geoms of the world body) placed by ``mj_kinematics``."""
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    g = np.asarray(geoms, dtype=np.int64)
    return WallFaces(d.geom_xpos[g], d.geom_xmat[g], model.geom_size[g], g)


def supported_arena(model: mujoco.MjModel, geomgroup: np.ndarray, exclude_body: int,
                    walls: np.ndarray, slots: np.ndarray) -> bool:  # fmt: skip
    """True when every geom a LiDAR ray can meet is a wall face (plane) or a slot geom.

    ``geomgroup`` is the rays' group filter and ``exclude_body`` their excluded body, as given to
    ``mj_multiRay``; slot geoms may be cylinders, boxes or meshes (meshes are flagged per env by
    :func:`cast_primitives`). A geom of another kind or owner (a plug-in robot's geom outside
    the robot group, say) makes the whole arena MuJoCo's.
    """
    faces, slot_ids = set(np.asarray(walls).tolist()), set(np.asarray(slots).tolist())
    G = mujoco.mjtGeom
    for g in range(model.ngeom):
        group = min(max(int(model.geom_group[g]), 0), len(geomgroup) - 1)
        if not geomgroup[group] or model.geom_bodyid[g] == exclude_body:
            continue
        t = int(model.geom_type[g])
        if g in faces:
            if t != G.mjGEOM_PLANE or model.geom_bodyid[g] != 0:
                return False
        elif g in slot_ids:
            if t not in (G.mjGEOM_CYLINDER, G.mjGEOM_BOX, G.mjGEOM_MESH):
                return False
        else:
            return False
    return True


@numba.njit(cache=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True)
def _window(lo, hi, yaw, inc, beams):
    """First beam and count of the beams whose angle (world, rad) may lie in [lo, hi]."""
    t0 = math.ceil((lo - _MARGIN - yaw + math.pi) / inc)
    t1 = math.floor((hi + _MARGIN - yaw + math.pi) / inc)
    n = int(t1 - t0) + 1
    if n >= beams:
        return 0, beams
    if n <= 0:
        return 0, 0
    return int(t0) % beams, n


@numba.njit(cache=True)
def _disk_window(cx, cy, rad, ox, oy, yaw, inc, beams):
    dx, dy = cx - ox, cy - oy
    d = math.sqrt(dx * dx + dy * dy)
    if d <= rad * (1.0 + 1e-9):  # the sensor inside the bound: every beam
        return 0, beams
    mid = math.atan2(dy, dx)
    h = math.asin(rad / d)
    return _window(mid - h, mid + h, yaw, inc, beams)


@numba.njit(cache=True)
def _segment_window(x0, y0, x1, y1, ox, oy, yaw, inc, beams):
    ex, ey = x1 - x0, y1 - y0
    L2 = ex * ex + ey * ey
    t = 0.0 if L2 == 0.0 else max(0.0, min(1.0, ((ox - x0) * ex + (oy - y0) * ey) / L2))
    qx, qy = x0 + t * ex - ox, y0 + t * ey - oy
    if qx * qx + qy * qy < 1e-18:  # the sensor on the segment: every beam
        return 0, beams
    mid = math.atan2(0.5 * (y0 + y1) - oy, 0.5 * (x0 + x1) - ox)
    a0 = _wrap(math.atan2(y0 - oy, x0 - ox) - mid)
    a1 = _wrap(math.atan2(y1 - oy, x1 - ox) - mid)
    return _window(mid + min(a0, a1), mid + max(a0, a1), yaw, inc, beams)


@numba.njit(cache=True, inline="always")
def _plane_hits(w, pos, mat, size, px, py, pz, vx, vy, j0, n, g, dist, gid):
    """MuJoCo's ``ray_plane`` for horizontal rays (vec z = 0) ``j0 ..`` (``n`` of them, mod B),
    keeping the nearer hit in ``dist``/``gid`` (one env's rows). The sensor's offset in the face
    frame is the same for every beam, so it is computed once, with MuJoCo's operations."""
    B = vx.shape[0]
    d0, d1, d2 = px - pos[w, 0], py - pos[w, 1], pz - pos[w, 2]
    m0, m1, m2, m3, m4, m5 = mat[w, 0], mat[w, 1], mat[w, 2], mat[w, 3], mat[w, 4], mat[w, 5]
    lp0 = m0 * d0 + m3 * d1 + mat[w, 6] * d2
    lp1 = m1 * d0 + m4 * d1 + mat[w, 7] * d2
    lp2 = m2 * d0 + m5 * d1 + mat[w, 8] * d2
    s0, s1 = size[w, 0], size[w, 1]
    for k in range(n):
        j = j0 + k
        if j >= B:
            j -= B
        lv2 = m2 * vx[j] + m5 * vy[j]
        if lv2 > -_MINVAL:  # not towards the front face
            continue
        x = -lp2 / lv2
        if x < 0.0:
            continue
        p0 = lp0 + x * (m0 * vx[j] + m3 * vy[j])
        p1 = lp1 + x * (m1 * vx[j] + m4 * vy[j])
        if (s0 <= 0.0 or abs(p0) <= s0) and (s1 <= 0.0 or abs(p1) <= s1):
            if dist[j] < 0.0 or x < dist[j]:
                dist[j] = x
                gid[j] = g


@numba.njit(cache=True)
def _ray_disk(fx, fy, rad, vx, vy):
    """The round side of MuJoCo's ``ray_cylinder`` (an unturned cylinder): distance or -1.

    ``fx, fy`` = sensor minus centre; the caller has checked the ray's height is on the side.
    """
    a = vx * vx + vy * vy
    b = vx * fx + vy * fy
    c = fx * fx + fy * fy - rad * rad
    det = b * b - a * c
    if det < 0.0 or a < _MINVAL:
        return -1.0
    det = math.sqrt(det)
    x0 = (-b - det) / a
    if x0 >= 0.0:
        return x0
    x1 = (-b + det) / a
    return x1 if x1 >= 0.0 else -1.0


@numba.njit(cache=True)
def _ray_rect(lp0, lp1, cs, sn, hx, hy, vx, vy):
    """The side faces of MuJoCo's ``ray_box`` (a box turned about z): distance or -1.

    ``lp0, lp1`` is the sensor in the box frame, ``cs, sn`` the box's rotation (matrix entries
    0 and 3), ``hx, hy`` its half sides.
    """
    lv0 = cs * vx + sn * vy
    lv1 = -sn * vx + cs * vy
    x = -1.0
    if abs(lv0) > _MINVAL:
        for side in (-1.0, 1.0):
            sol = (side * hx - lp0) / lv0
            if sol >= 0.0 and abs(lp1 + sol * lv1) <= hy:
                if x < 0.0 or sol < x:
                    x = sol
    if abs(lv1) > _MINVAL:
        for side in (-1.0, 1.0):
            sol = (side * hy - lp1) / lv1
            if sol >= 0.0 and abs(lp0 + sol * lv0) <= hx:
                if x < 0.0 or sol < x:
                    x = sol
    return x


@numba.njit(cache=True)
def cast_primitives(x, y, yaw, dirs, mount, cutoff, rows, mocap_pos, mocap_quat, slot_mocap,
                    slot_geom, wpos, wmat, wsize, wends, wgeom, dist, gid, fallback):  # fmt: skip
    """First hits of every beam of every env: walls, then the slots' circles and boxes.

    Args:
        x, y, yaw: (E,) sensor poses (world frame, m, rad).
        dirs: (B, 3) beam directions in the robot frame (z = 0), turned as ``fill_rays`` does.
        mount: the sensor's height above the floor, m.
        cutoff: obstacles entirely farther than this (m) are not tested.
        rows: (E, >= S, OBSTACLE_FIELDS) logged obstacle rows; row ``s < S`` is slot ``s``
            (NaN: absent); kind and full sides are read from them.
        mocap_pos, mocap_quat: (E, nmocap, 3 | 4) the MuJoCo state rows (wxyz) that place
            the slots (``slot_mocap`` (S,) their mocap index); a slot whose body does not
            straddle the mount height (parked below the floor) is not seen.
        slot_geom: (S,) geom ids of the slots; ``w*``: the :class:`WallFaces` arrays.
        dist, gid: (E, B) outputs: distance (-1: no hit) and geom id (-1).
        fallback: (E,) bool output: True where a present row is not a circle or a box (the
            env's outputs are then left unset: cast it with MuJoCo).
    """
    E = x.shape[0]
    B = dirs.shape[0]
    S = slot_geom.shape[0]
    W = wgeom.shape[0]
    inc = 2.0 * math.pi / B
    vx = np.empty(B)
    vy = np.empty(B)
    for e in range(E):
        fallback[e] = False
        for s in range(S):
            if rows[e, s, OBS_X] == rows[e, s, OBS_X]:
                k = int(rows[e, s, OBS_KIND])
                if k != _CIRCLE and k != _BOX:
                    fallback[e] = True
                    break
        if fallback[e]:
            continue
        ox, oy = x[e], y[e]
        c, s_ = math.cos(yaw[e]), math.sin(yaw[e])
        for j in range(B):
            vx[j] = c * dirs[j, 0] - s_ * dirs[j, 1]
            vy[j] = s_ * dirs[j, 0] + c * dirs[j, 1]
            dist[e, j] = -1.0
            gid[e, j] = -1
        de, ge = dist[e], gid[e]
        for w in range(W):
            j0, n = _segment_window(wends[w, 0], wends[w, 1], wends[w, 2], wends[w, 3], ox, oy,
                                    yaw[e], inc, B)  # fmt: skip
            _plane_hits(w, wpos, wmat, wsize, ox, oy, mount, vx, vy, j0, n, wgeom[w], de, ge)
        for s in range(S):
            if rows[e, s, OBS_X] != rows[e, s, OBS_X]:
                continue  # absent
            mi = slot_mocap[s]
            cx, cy, cz = mocap_pos[e, mi, 0], mocap_pos[e, mi, 1], mocap_pos[e, mi, 2]
            # An obstacle stands on the floor, its centre at half its height (mocap rows):
            # the ray's height is on its sides when |mount - centre| <= half height.
            if not abs(mount - cz) <= cz:
                continue
            k = int(rows[e, s, OBS_KIND])
            hx, hy = 0.5 * rows[e, s, OBS_SIZE_X], 0.5 * rows[e, s, OBS_SIZE_Y]
            bound = hx if k == _CIRCLE else math.sqrt(hx * hx + hy * hy)
            fx, fy = ox - cx, oy - cy
            if math.sqrt(fx * fx + fy * fy) - bound > cutoff:
                continue
            j0, n = _disk_window(cx, cy, bound, ox, oy, yaw[e], inc, B)
            if n == 0:
                continue
            g = slot_geom[s]
            if k == _CIRCLE:
                for kk in range(n):
                    j = (j0 + kk) % B
                    t = _ray_disk(fx, fy, hx, vx[j], vy[j])
                    if t >= 0.0 and (dist[e, j] < 0.0 or t < dist[e, j]):
                        dist[e, j] = t
                        gid[e, j] = g
            else:
                # mju_quat2Mat of a turn about z (w, 0, 0, qz): entries 0 = 4 and 3 = -1.
                qw, qz = mocap_quat[e, mi, 0], mocap_quat[e, mi, 3]
                cs = qw * qw - qz * qz
                sn = 2.0 * (qw * qz)
                lp0 = cs * fx + sn * fy
                lp1 = -sn * fx + cs * fy
                for kk in range(n):
                    j = (j0 + kk) % B
                    t = _ray_rect(lp0, lp1, cs, sn, hx, hy, vx[j], vy[j])
                    if t >= 0.0 and (dist[e, j] < 0.0 or t < dist[e, j]):
                        dist[e, j] = t
                        gid[e, j] = g
