"""Depth images from bags into the shard's depth topic (:class:`vopdata.records.DepthGeometry`).

A ``sensor_msgs/msg/Image`` in ``16UC1`` (millimetres) or ``32FC1`` (metres) z-depth (REP 118)
is decoded by its ``step``, ``is_bigendian`` and encoding; invalid pixels (0, NaN, +-inf) are
filled with OpenCV's Navier-Stokes inpainting (``cv2.inpaint``, radius ``INPAINT_RADIUS``), then
the image is averaged down (``cv2.INTER_AREA``) to rows x cols (22 x 40 by default, as in the
paper); pixels beyond range_max become +inf. The field of view comes from the image's
``sensor_msgs/msg/CameraInfo`` (its ``K``), else from the flags. Each sample takes the image
nearest to its stamp; the manifest records the largest offset.
"""

from __future__ import annotations

import math

import numpy as np

from vopdata.errors import ConfigError

__all__ = ["decode_depth", "fill_and_downsample", "fov_from_camera_info"]

DEPTH_ENCODINGS = {"16UC1": ("u2", 1e-3), "mono16": ("u2", 1e-3), "32FC1": ("f4", 1.0)}
INPAINT_RADIUS = 3  # px


def decode_depth(msg) -> tuple[np.ndarray | None, str | None]:
    """(H, W) float32 z-depth, m (NaN where invalid), or None and why it is unusable."""
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        return None, f"encoding {enc} is not 16UC1 or 32FC1"
    kind, scale = DEPTH_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0:
        return None, "empty image"
    itemsize = np.dtype(kind).itemsize
    data = np.asarray(msg.data, np.uint8)
    if step < w * itemsize or len(data) < step * h:
        return None, "truncated data"
    rows = data[: step * h].reshape(h, step)[:, : w * itemsize]
    img = np.ascontiguousarray(rows).view((">" if msg.is_bigendian else "<") + kind)
    z = img.astype(np.float32) * np.float32(scale)  # (H, W) m
    z[~np.isfinite(z) | (z <= 0)] = np.nan
    return z, None


def fill_and_downsample(z: np.ndarray, rows: int, cols: int, range_max: float) -> np.ndarray:
    """Holes inpainted, then averaged to (rows, cols) float32; beyond range_max is +inf.

    An image without a single valid pixel is +inf everywhere (nothing seen within range).
    """
    try:
        import cv2
    except ImportError as exc:
        raise ConfigError(
            "--depth-topic: needs OpenCV; install it with `pip install vopdata[bag]`"
        ) from exc
    holes = np.isnan(z)
    if holes.all():
        return np.full((rows, cols), np.inf, np.float32)
    src: np.ndarray = np.where(holes, 0.0, z).astype(np.float32)
    if holes.any():
        src = cv2.inpaint(src, holes.astype(np.uint8), INPAINT_RADIUS, cv2.INPAINT_NS)
    small = cv2.resize(src, (cols, rows), interpolation=cv2.INTER_AREA)  # (rows, cols)
    return np.where(small > range_max, np.float32(np.inf), small).astype(np.float32)


def fov_from_camera_info(msg) -> tuple[float, float]:
    """(hfov_deg, vfov_deg) of a ``sensor_msgs/CameraInfo`` from its width, height and K."""
    k = np.asarray(msg.k if hasattr(msg, "k") else msg.K, np.float64)
    fx, fy = float(k[0]), float(k[4])
    return (math.degrees(2 * math.atan(0.5 * int(msg.width) / fx)),
            math.degrees(2 * math.atan(0.5 * int(msg.height) / fy)))  # fmt: skip
