"""Helpers for the sim collector tests: recipes, an independent analytic ray caster."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[2]
DATASETS = REPO / "datasets"


def shard_digests(folder: Path) -> dict[str, str]:
    """sha256 of every shard of ``folder``, by name."""
    from vopdata.io import list_shards

    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in list_shards(folder)}


def kill_at_first_checkpoint(cmd: list[str], out: Path) -> str:
    """Runs ``cmd`` and SIGKILLs it once ``out``'s first chain checkpoint exists.

    Returns:
        its stderr, for the assertion messages.
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = out / ".sim_state" / "chain-00000.pkl"
    deadline = time.time() + 120
    while not ckpt.is_file() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return proc.stderr.read().decode()


def sim_recipes() -> list[Path]:
    """Every sim scenario recipe under datasets/ (YAML files with an ``arena`` section)."""
    out = []
    for f in sorted(DATASETS.glob("*.yaml")):
        raw = yaml.safe_load(f.read_text())
        if isinstance(raw, dict) and "arena" in raw:
            out.append(f)
    return out


def write_recipe(tmp_path: Path, name: str = "tiny", **overrides) -> Path:
    """The training recipe with sections overridden (dicts merge one level deep)."""
    raw = yaml.safe_load((DATASETS / "training.yaml").read_text())
    raw["name"] = name
    for k, v in overrides.items():
        if isinstance(v, dict) and isinstance(raw.get(k), dict):
            raw[k] = {**raw[k], **v}
        else:
            raw[k] = v
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    return p


# -- an analytic planar ray caster, independent of the collector -------------------------


def _ray_circle(ox, oy, dx, dy, cx, cy, r):
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    c = fx * fx + fy * fy - r * r
    disc = b * b - c
    if disc < 0:
        return np.inf
    s = np.sqrt(disc)
    for t in (-b - s, -b + s):
        if t >= 0:
            return t
    return np.inf


def _ray_segment(ox, oy, dx, dy, x0, y0, x1, y1):
    ex, ey = x1 - x0, y1 - y0
    den = dx * ey - dy * ex
    if abs(den) < 1e-12:
        return np.inf
    wx, wy = x0 - ox, y0 - oy
    t = (wx * ey - wy * ex) / den
    u = (wx * dy - wy * dx) / den
    return t if t >= 0 and -1e-12 <= u <= 1 + 1e-12 else np.inf


def analytic_scan(robot, rows, beams: int, range_max: float) -> np.ndarray:
    """Ranges (B,) of a planar scan from robot (x, y, yaw) against obstacle rows (M, OBSTACLE_FIELDS).

    CIRCLE rows are disks of diameter size_x, BOX rows rectangles (full sides, yaw), SEGMENT
    rows zero-thickness walls (centre, yaw along, length size_x); NaN rows are skipped.
    Returns +inf where nothing is hit within range_max.
    """
    x, y, yaw = float(robot[0]), float(robot[1]), float(robot[2])
    out = np.full(beams, np.inf)
    segs, circles = [], []
    for r in rows:
        if np.isnan(r[2]):
            continue
        kind, cx, cy, oyaw, sx, sy = int(r[1]), r[2], r[3], r[4], r[5], r[6]
        if kind == 0:
            circles.append((cx, cy, 0.5 * sx))
        elif kind == 1:
            c, s = np.cos(oyaw), np.sin(oyaw)
            corners = [(cx + u * c - v * s, cy + u * s + v * c)
                       for u, v in ((-sx / 2, -sy / 2), (sx / 2, -sy / 2), (sx / 2, sy / 2), (-sx / 2, sy / 2))]  # fmt: skip
            segs += [(*corners[i], *corners[(i + 1) % 4]) for i in range(4)]
        else:
            c, s = np.cos(oyaw), np.sin(oyaw)
            segs.append((cx - sx / 2 * c, cy - sx / 2 * s, cx + sx / 2 * c, cy + sx / 2 * s))
    for j in range(beams):
        a = yaw - np.pi + j * 2 * np.pi / beams
        dx, dy = np.cos(a), np.sin(a)
        best = np.inf
        for c in circles:
            best = min(best, _ray_circle(x, y, dx, dy, *c))
        for s in segs:
            best = min(best, _ray_segment(x, y, dx, dy, *s))
        out[j] = best if best <= range_max else np.inf
    return out


def analytic_depth(robot, rows, heights, wall_height: float, camera) -> np.ndarray:
    """z-depth image (rows, cols) of a pinhole ``camera`` (a DepthGeometry) on the robot.

    The scene is the floor (z = 0) plus the obstacle ``rows`` (M, OBSTACLE_FIELDS) as vertical prisms from the
    floor up to ``heights`` (M,) (walls: ``wall_height``); NaN rows are skipped. Only prism sides
    are intersected, which is exact while the camera is below every top. +inf where nothing is
    hit within ``camera.range_max``.
    """
    x, y, yaw = float(robot[0]), float(robot[1]), float(robot[2])
    z0 = camera.mount_height
    p = np.radians(camera.pitch_deg)
    # World <- optical: yaw about z, pitch down about the robot's y, optical axes to robot axes.
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    robot_from_optical = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    rot = rz @ ry @ robot_from_optical
    axis = rot @ np.array([0.0, 0.0, 1.0])
    prisms = []  # (kind, shape args, top)
    for r, h in zip(rows, heights, strict=True):
        if np.isnan(r[2]):
            continue
        kind, cx, cy, oyaw, sx, sy = int(r[1]), r[2], r[3], r[4], r[5], r[6]
        if kind == 0:
            prisms.append(("circle", (cx, cy, 0.5 * sx), h))
            continue
        c, s = np.cos(oyaw), np.sin(oyaw)
        if kind == 1:
            corners = [(cx + u * c - v * s, cy + u * s + v * c)
                       for u, v in ((-sx / 2, -sy / 2), (sx / 2, -sy / 2), (sx / 2, sy / 2), (-sx / 2, sy / 2))]  # fmt: skip
            prisms += [("seg", (*corners[i], *corners[(i + 1) % 4]), h) for i in range(4)]
        else:
            seg = (cx - sx / 2 * c, cy - sx / 2 * s, cx + sx / 2 * c, cy + sx / 2 * s)
            prisms.append(("seg", seg, wall_height))
    out = np.full((camera.rows, camera.cols), np.inf)
    for v in range(camera.rows):
        for u in range(camera.cols):
            d = rot @ np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
            d /= np.linalg.norm(d)
            best = -z0 / d[2] if d[2] < 0 else np.inf  # the floor
            hxy = np.hypot(d[0], d[1])
            if hxy > 1e-12:
                dx, dy = d[0] / hxy, d[1] / hxy
                for kind, args, top in prisms:
                    t2 = (
                        _ray_circle(x, y, dx, dy, *args)
                        if kind == "circle"
                        else _ray_segment(x, y, dx, dy, *args)
                    )
                    t = t2 / hxy  # fmt: skip
                    if t < best and 0.0 <= z0 + t * d[2] <= top:
                        best = t
            z = best * float(d @ axis)
            out[v, u] = z if z <= camera.range_max else np.inf
    return out
