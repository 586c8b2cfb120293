"""The optional forward depth camera: a small z-depth image per env, cast with MuJoCo's rays.

The paper's robot carries a depth camera besides its LiDAR (a 22 x 40 image). Here every pixel is
one ray of :meth:`mujoco.batch.Batch.ray`, like the LiDAR's beams, against the arena's geoms and
a floor plane that only this camera sees (``arena.DEPTH_ONLY_GROUP``); the robot's own geoms are
excluded. The pinhole model and mount are a :class:`~vopdata.records.DepthGeometry`.

Frames: the optical frame is x right, y down, z forward; the robot frame is x forward, y left,
z up; the world frame is the arena's. Pixels hold z-depth (the hit distance along the ray times
the cosine between the ray and the optical axis), +inf where nothing is hit within
``range_max``. There is no noise model.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vopdata.collectors.sim.arena import DEPTH_GEOMGROUP, ArenaModel
from vopdata.collectors.sim.lidar import fill_rays
from vopdata.records import DepthGeometry

__all__ = ["DepthCamera", "pixel_rays"]


def pixel_rays(camera: DepthGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions in the robot frame and their cosines to the optical axis.

    Returns:
        ``(dirs, cos_axis)``: (rows, cols, 3) and (rows, cols).
    """
    u = np.arange(camera.cols, dtype=np.float64)
    v = np.arange(camera.rows, dtype=np.float64)
    a = (u[None, :] - camera.cx) / camera.fx  # (1, W) optical x / z
    b = (v[:, None] - camera.cy) / camera.fy  # (H, 1) optical y / z
    norm = np.sqrt(1.0 + a * a + b * b)  # (H, W)
    # Optical (x right, y down, z forward) -> level robot frame (x forward, y left, z up).
    fwd = np.broadcast_to(1.0 / norm, norm.shape)
    left = np.broadcast_to(-a / norm, norm.shape)
    up = np.broadcast_to(-b / norm, norm.shape)
    # Tilt down by pitch: a rotation by +pitch about the robot's y (left) axis.
    p = math.radians(camera.pitch_deg)
    cp, sp = math.cos(p), math.sin(p)
    dirs = np.stack([cp * fwd + sp * up, left, -sp * fwd + cp * up], axis=-1)  # (H, W, 3)
    return np.ascontiguousarray(dirs), np.ascontiguousarray(1.0 / norm)


class DepthCamera:
    """Casts depth images for ``E`` envs of a :class:`mujoco.batch.Batch` over ``arena.model``."""

    def __init__(self, camera: DepthGeometry, arena: ArenaModel, envs: int) -> None:
        self.camera = camera
        dirs, cos_axis = pixel_rays(camera)
        self._dirs = dirs.reshape(-1, 3)  # (P, 3), P = rows * cols
        self._cos = cos_axis.reshape(-1)  # (P,)
        n = self._dirs.shape[0]
        self._pnt = np.zeros((envs, n, 3))
        self._vec = np.zeros((envs, n, 3))
        self._exclude = np.full((envs, n), arena.robot.base_body, dtype=np.int32)

    def cast(self, batch, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """(E, rows, cols) float32 z-depth images of the robots at world poses ``x, y, yaw``."""
        cam = self.camera
        E = x.shape[0]
        fill_rays(x, y, yaw, cam.mount_height, self._dirs, self._pnt[:E], self._vec[:E])
        dist, _ = batch.ray(self._pnt[:E], self._vec[:E], geomgroup=DEPTH_GEOMGROUP,
                            flg_static=True, bodyexclude=self._exclude[:E])  # fmt: skip
        out = np.empty(dist.shape, np.float32)  # (E, P)
        _z_depth(dist, self._cos, float(cam.range_max), out)
        return out.reshape(E, cam.rows, cam.cols)


@numba.njit(cache=True)
def _z_depth(dist, cos_axis, range_max, out):
    """z-depth from hit distances (E, P) (-1 = no hit); +inf for no hit or beyond ``range_max``."""
    for e in range(dist.shape[0]):
        for j in range(dist.shape[1]):
            z = dist[e, j] * cos_axis[j]
            out[e, j] = z if dist[e, j] >= 0.0 and z <= range_max else np.inf
