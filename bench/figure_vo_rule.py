"""Draws docs/img/vo_rule.png: the ``vo`` driver's rule in the robot's velocity space.

One scene, labelled exactly (``safe_velocity_regions``, 72 directions so the wedges show): a
pedestrian 1.5 m ahead and slightly left, walking towards the robot at 0.3 m/s, and a post to the
right. Green wedges: each direction's safe interval [v_lo, v_hi]; blue arrow: the preferred
velocity (towards the goal, straight ahead, 2 m/s); grey dots: each direction's nearest safe
point; red: the command of the bare rule (margin 0); orange: the command with the default
10-degree margin.

    .venv/bin/python bench/figure_vo_rule.py [--out docs/img/vo_rule.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from vopdata.collectors.sim.drivers import erode_region, nearest_safe_velocity
from vopdata.io.outputs import write_bytes_atomic
from vopdata.labels import LabelConfig, safe_velocity_regions

SIZE, SCALE = 640, 60.0  # px, px per m/s
CENTRE = np.array([SIZE / 2, SIZE / 2])


def _px(v) -> tuple[int, int]:
    """Robot-frame velocity (forward = right, left = up) to pixel coordinates."""
    return int(round(CENTRE[0] + SCALE * v[0])), int(round(CENTRE[1] - SCALE * v[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img/vo_rule.png")
    args = ap.parse_args()
    cfg = LabelConfig(directions=72)
    robots = np.zeros((1, 3))  # world = robot frame here
    circles = np.array([[[1.5, 0.25, 0.3, -0.3, 0.0], [0.9, -1.5, 0.2, 0.0, 0.0]]])
    region = safe_velocity_regions(robots, circles=circles, config=cfg).astype(np.float64)
    pref = np.array([[2.0, 0.0]])
    bare = nearest_safe_velocity(region, pref)[0]
    half = int(round(10.0 / (360.0 / cfg.directions)))
    margin = nearest_safe_velocity(erode_region(region, half), pref)[0]

    img = np.full((SIZE, SIZE, 3), 250, np.uint8)
    for r in (1, 2, 3, 4):  # speed rings, m/s
        cv2.circle(img, _px((0, 0)), int(SCALE * r), (225, 225, 225), 1, cv2.LINE_AA)
    cv2.circle(img, _px((0, 0)), int(SCALE * cfg.v_max), (160, 160, 160), 1, cv2.LINE_AA)
    d = cfg.directions
    step = 2 * np.pi / d
    for j in range(d):
        lo, hi = region[0, j]
        if hi <= lo:
            continue
        a = np.linspace(-np.pi + j * step - step / 2, -np.pi + j * step + step / 2, 6)
        outer = [_px((hi * np.cos(t), hi * np.sin(t))) for t in a]
        inner = [_px((lo * np.cos(t), lo * np.sin(t))) for t in a[::-1]]
        cv2.fillPoly(img, [np.array(outer + inner, np.int32)], (150, 215, 150), cv2.LINE_AA)
    # Each direction's nearest safe point to the preferred velocity.
    lam = -np.pi + np.arange(d) * step
    u = np.stack([np.cos(lam), np.sin(lam)], 1)
    s = np.clip(u @ pref[0], region[0, :, 0], region[0, :, 1])
    for j in range(d):
        if region[0, j, 1] > region[0, j, 0]:
            cv2.circle(img, _px(s[j] * u[j]), 2, (120, 120, 120), -1, cv2.LINE_AA)
    cv2.arrowedLine(img, _px((0, 0)), _px(pref[0]), (200, 90, 20), 2, cv2.LINE_AA, tipLength=0.08)
    cv2.circle(img, _px(bare), 7, (40, 40, 220), -1, cv2.LINE_AA)
    cv2.circle(img, _px(margin), 7, (30, 140, 250), -1, cv2.LINE_AA)
    font = cv2.FONT_HERSHEY_SIMPLEX
    lines = [
        ("green: safe interval [v_lo, v_hi] per direction (exact label)", (60, 140, 60)),
        ("blue arrow: preferred velocity, towards the goal at 2 m/s", (200, 90, 20)),
        ("grey: nearest safe point along each direction", (120, 120, 120)),
        (f"red: command, bare rule ({bare[0]:.2f}, {bare[1]:.2f}) m/s", (40, 40, 220)),
        (f"orange: command, 10 deg margin ({margin[0]:.2f}, {margin[1]:.2f}) m/s", (30, 140, 250)),
        ("robot frame: forward = right, left = up; rings every 1 m/s", (40, 40, 40)),
    ]
    for i, (text, col) in enumerate(lines):
        cv2.putText(img, text, (10, 20 + 18 * i), font, 0.45, col, 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    write_bytes_atomic(Path(args.out), buf.tobytes())
    print(f"wrote {args.out}: bare {bare.round(3)}, margin {margin.round(3)}")


if __name__ == "__main__":
    main()
