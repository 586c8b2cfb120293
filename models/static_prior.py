"""VOP-Net with the static-world prior inside: the geometry-aware variant ``vopnet-static``.

Baseline 3 (:func:`vopdata.evaluate.baselines.static_world_regions`) turns the newest scan into
a safe region for free: every return is a static point obstacle, and along direction ``u`` the
robot disk (radius r_A) first touches return ``p`` after ``s(p, u) = p.u - sqrt(r_A^2 -
(p x u)^2)``, so ``v_hi(u) = min(v_max, min_p s(p, u) / tau)`` and ``v_lo = 0``. This module
computes that region in torch, from the same scans the network sees, and lets the paper's
network (:class:`~vopdata.models.VOPNet`, unchanged) predict a bounded correction on top::

    prior_hi = static_prior(scans[:, -1])                      # (B, d), baseline 3 exactly
    v_hi     = clamp(prior_hi + correction * tanh(b), 0, v_max)
    v_lo     = v_hi * sigmoid(a)

The decoder's last layer starts at zero weights, with the ``a`` bias at
:data:`LOW_BIAS` (sigmoid = 3e-4), so an untrained model outputs baseline 3's region (v_hi
exactly, v_lo within 3e-4 of v_hi) and training learns motion on top of it. The ordering
``0 <= v_lo <= v_hi <= v_max`` holds exactly, as in the paper's head.

The prior runs in float64 with the baseline's trigonometric tables as non-persistent
buffers: it matches the numba baseline to float rounding and exports to TorchScript and
``.pt2`` with no numba. :func:`static_prior_dense` is the reference: every (beam, direction)
pair, over chunks of beams. :func:`static_prior` gives the same bits faster. A return at range
rho > r_A can only touch directions within ``asin(r_A / rho)`` of its own, so every beam is
paired with the :data:`PRIOR_WINDOW` directions nearest it, and only the few beams closer
than the window covers (``rho < r_A / sin(window)``, about 0.95 m at 1 degree per direction)
are paired with every direction. The minimum over the same pair values is the same, bit for
bit (tested). ``torch.export`` traces the dense reference instead, since a ``.pt2`` program
wants static shapes (same numbers); under ``torch.compile`` the windowed prior runs eagerly,
outside the compiled graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from torch import nn

from vopdata.errors import ConfigError

from .vopnet import VOPNet, VOPNetConfig

__all__ = [
    "LOW_BIAS",
    "StaticPriorConfig",
    "StaticPriorVOPNet",
    "static_prior",
    "static_prior_dense",
    "vopnet_static",
]

LOW_BIAS = -8.0  # initial bias of the v_lo logit: sigmoid(-8) = 3.4e-4, v_lo starts at ~0
PRIOR_CHUNK = 45  # beams per chunk of the dense prior's (B, chunk, d) table
PRIOR_WINDOW = 20  # directions each side of a beam that the windowed prior pairs it with


@dataclass(frozen=True)
class StaticPriorConfig(VOPNetConfig):
    """A :class:`VOPNetConfig` plus the label geometry the static prior needs.

    Attributes:
        robot_radius: r_A of the label set, metres.
        horizon: tau of the label set, seconds.
        correction: bound of the learned change to the prior's v_hi, m/s (None: v_max).
    """

    robot_radius: float = 0.3
    horizon: float = 2.0
    correction: float | None = None

    def validate(self) -> None:
        super().validate()
        for name in ("robot_radius", "horizon"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"{name}: must be a finite number > 0, got {value!r}")
        c = self.correction
        if c is not None and (not isinstance(c, (int, float)) or not math.isfinite(c) or c <= 0):
            raise ConfigError(f"correction: must be a finite number > 0 m/s or null, got {c!r}")


def _trig_tables(beams: int, directions: int) -> tuple[torch.Tensor, ...]:
    """cos/sin of beam and direction angles, computed as the numba baseline computes them."""
    from vopdata.schema import beam_angles

    ang = beam_angles(beams)  # (N,) robot frame, float64, beam 0 at -pi
    inc = 2.0 * math.pi / directions
    phi = np.array([-math.pi + k * inc for k in range(directions)])  # (d,) as the kernel does
    return tuple(
        torch.from_numpy(np.ascontiguousarray(v, np.float64))
        for v in (np.cos(ang), np.sin(ang), np.cos(phi), np.sin(phi))
    )


def _pairs(
    px: torch.Tensor,
    py: torch.Tensor,
    hit: torch.Tensor,
    cos_u: torch.Tensor,
    sin_u: torch.Tensor,
    r2: float,
    reach: float,
) -> torch.Tensor:
    """Metres to first contact of every (point, direction) pair; ``reach`` where none.

    The same float64 operations, in the same order, as :func:`static_prior_dense`, so a pair
    gets the same bits whichever function computes it. Shapes broadcast: px, py and hit are
    (..., 1) points, cos_u and sin_u (..., k) directions.
    """
    along = px * cos_u + py * sin_u  # p.u
    across = px * sin_u - py * cos_u  # p x u
    c2 = r2 - across * across
    touch = (along > 0.0) & (c2 > 0.0) & hit
    s = along - torch.sqrt(torch.clamp(c2, min=0.0))
    return torch.where(touch, s, torch.full_like(s, reach))


def _speeds(
    h: torch.Tensor, hit: torch.Tensor, rho: torch.Tensor, horizon: float, v_max: float,
    robot_radius: float,
) -> torch.Tensor:  # fmt: skip
    """(B, d) metres to first contact -> float32 v_hi in m/s; 0 where a return lies within r_A."""
    overlap = (hit & (rho <= robot_radius)).any(dim=1, keepdim=True)  # (B, 1)
    v = torch.clamp(h / horizon, max=v_max)  # (B, d) m/s
    v = torch.where(overlap | (v <= 0.0), torch.zeros_like(v), v)  # (B, d)
    return v.to(torch.float32)


def static_prior_dense(
    scan: torch.Tensor,
    cos_b: torch.Tensor,
    sin_b: torch.Tensor,
    cos_u: torch.Tensor,
    sin_u: torch.Tensor,
    range_max: float,
    v_max: float,
    horizon: float,
    robot_radius: float,
    chunk: int = PRIOR_CHUNK,
) -> torch.Tensor:
    """Baseline 3's v_hi per direction, in torch (float64 inside): every pair, the reference.

    Args:
        scan: (B, N) current ranges in metres; inf/NaN/<= 0/>= range_max mean no return.
        cos_b, sin_b: (N,) float64 beam directions; cos_u, sin_u: (d,) output directions.
        range_max: LiDAR range, metres. v_max: m/s. horizon: tau, s. robot_radius: r_A, m.
        chunk: beams per (B, chunk, d) table (memory only; the result does not depend on it).

    Returns:
        (B, d) float32 v_hi in [0, v_max]; every direction is 0 when a return lies within r_A.
    """
    rho = scan.to(torch.float64)  # (B, N) metres
    hit = (rho > 0.0) & (rho < range_max)  # (B, N); False for NaN and inf too
    reach = v_max * horizon
    r2 = robot_radius * robot_radius
    h = torch.full((scan.shape[0], cos_u.shape[0]), reach, dtype=torch.float64, device=scan.device)
    n = scan.shape[1]
    for s0 in range(0, n, chunk):
        s1 = min(n, s0 + chunk)
        r = torch.where(hit[:, s0:s1], rho[:, s0:s1], torch.zeros_like(rho[:, s0:s1]))
        px = (r * cos_b[s0:s1]).unsqueeze(-1)  # (B, c, 1) robot frame, metres
        py = (r * sin_b[s0:s1]).unsqueeze(-1)
        s = _pairs(px, py, hit[:, s0:s1].unsqueeze(-1), cos_u, sin_u, r2, reach)  # (B, c, d)
        h = torch.minimum(h, s.amin(dim=1))  # (B, d)
    return _speeds(h, hit, rho, horizon, v_max, robot_radius)


def static_prior(
    scan: torch.Tensor,
    cos_b: torch.Tensor,
    sin_b: torch.Tensor,
    cos_u: torch.Tensor,
    sin_u: torch.Tensor,
    range_max: float,
    v_max: float,
    horizon: float,
    robot_radius: float,
    window: int = PRIOR_WINDOW,
    chunk: int = PRIOR_CHUNK,
) -> torch.Tensor:
    """Baseline 3's v_hi per direction: :func:`static_prior_dense`'s bits, from fewer pairs.

    Args:
        scan: (B, N) current ranges in metres; inf/NaN/<= 0/>= range_max mean no return.
        cos_b, sin_b: (N,) float64 beam directions; cos_u, sin_u: (d,) output directions.
        range_max: LiDAR range, metres. v_max: m/s. horizon: tau, s. robot_radius: r_A, m.
        window: directions each side of a beam's nearest one that it is always paired with.
        chunk: near pairs per (chunk * B, d) table, as the dense path's beams per chunk.

    Returns:
        (B, d) float32 v_hi in [0, v_max]; every direction is 0 when a return lies within r_A.
    """
    d = cos_u.shape[0]
    inc = 2.0 * math.pi / d
    # A window that reaches a quarter turn covers every touching pair: nothing to save.
    if 2 * window + 1 >= d or (window - 1.5) * inc >= 0.5 * math.pi:
        return static_prior_dense(scan, cos_b, sin_b, cos_u, sin_u, range_max, v_max, horizon,
                                  robot_radius)  # fmt: skip
    if not torch.jit.is_scripting():
        if torch.compiler.is_exporting():  # a .pt2 program wants static shapes: every pair
            return static_prior_dense(scan, cos_b, sin_b, cos_u, sin_u, range_max, v_max,
                                      horizon, robot_radius)  # fmt: skip
        if torch.compiler.is_compiling():  # the near pairs' count varies: run it eagerly
            return _outside_graph()(scan, cos_b, sin_b, cos_u, sin_u, range_max, v_max, horizon,
                                  robot_radius, window, chunk)  # fmt: skip
    b, n = scan.shape
    rho = scan.to(torch.float64)  # (B, N) metres
    hit = (rho > 0.0) & (rho < range_max)  # (B, N); False for NaN and inf too
    reach = v_max * horizon
    r2 = robot_radius * robot_radius
    r = torch.where(hit, rho, torch.zeros_like(rho))  # (B, N)
    px = (r * cos_b).unsqueeze(-1)  # (B, N, 1) robot frame, metres
    py = (r * sin_b).unsqueeze(-1)
    # Beam j (angle -pi + 2 pi j / N) is within inc/2 of direction round(j d / N): its window
    # reaches (window - 1/2) inc either side, which covers asin(r_A / rho) with one direction to
    # spare (float rounding at the edge) for every rho >= near.
    beam = torch.arange(n, device=scan.device)
    k0 = torch.div(2 * beam * d + n, 2 * n, rounding_mode="floor")  # (N,) round(j d / N)
    offsets = torch.arange(-window, window + 1, device=scan.device)
    kidx = torch.remainder(k0.unsqueeze(1) + offsets, d)  # (N, 2w+1) direction indices
    s = _pairs(px, py, hit.unsqueeze(-1), cos_u[kidx], sin_u[kidx], r2, reach)  # (B, N, 2w+1)
    h = torch.full((b, d), reach, dtype=torch.float64, device=scan.device)
    h = h.scatter_reduce(1, kidx.reshape(1, -1).expand(b, -1), s.reshape(b, -1), "amin")
    near = r2**0.5 / math.sin((window - 1.5) * inc)  # metres; closer beams pair with all
    close = hit & (rho > robot_radius) & (rho < near)  # (B, N); <= r_A zeroes the sample below
    pairs = torch.nonzero(close)  # (P, 2) (sample, beam)
    step = max(1, chunk * b)  # pairs per (step, d) table: the dense path's memory
    for p0 in range(0, pairs.shape[0], step):
        bi = pairs[p0 : p0 + step, 0]
        bj = pairs[p0 : p0 + step, 1]
        sp = _pairs(px[bi, bj], py[bi, bj], hit[bi, bj].unsqueeze(-1), cos_u, sin_u, r2, reach)
        flat = (bi.unsqueeze(1) * d + torch.arange(d, device=scan.device)).reshape(-1)
        h = h.reshape(-1).scatter_reduce(0, flat, sp.reshape(-1), "amin").reshape(b, d)
    return _speeds(h, hit, rho, horizon, v_max, robot_radius)


_EAGER: list = []  # static_prior wrapped by torch.compiler.disable, made on first use


def _outside_graph():
    """:func:`static_prior` behind ``torch.compiler.disable``: under ``torch.compile``, a graph
    break, then the windowed prior runs eagerly. Made on first use, since the wrapper imports
    ``torch._dynamo`` (1.3 s), which only a compile needs."""
    if not _EAGER:
        _EAGER.append(torch.compiler.disable(static_prior))
    return _EAGER[0]


class StaticPriorVOPNet(VOPNet):
    """VOP-Net predicting a bounded correction to the static-world prior (module docstring).

    Args:
        config: the :class:`StaticPriorConfig`.
    """

    if TYPE_CHECKING:
        # The trig tables, buffers registered in __init__. Declared for the type checker only:
        # TorchScript reads class annotations and cannot resolve these (postponed) strings.
        cos_b: torch.Tensor
        sin_b: torch.Tensor
        cos_u: torch.Tensor
        sin_u: torch.Tensor

    def __init__(self, config: StaticPriorConfig) -> None:
        super().__init__(config)
        self.robot_radius = float(config.robot_radius)
        self.horizon = float(config.horizon)
        self.correction = float(config.v_max if config.correction is None else config.correction)
        cos_b, sin_b, cos_u, sin_u = _trig_tables(config.beams, config.directions)
        # Constants of the layout, not weights: rebuilt from the config, never checkpointed.
        self.register_buffer("cos_b", cos_b, persistent=False)
        self.register_buffer("sin_b", sin_b, persistent=False)
        self.register_buffer("cos_u", cos_u, persistent=False)
        self.register_buffer("sin_u", sin_u, persistent=False)
        last = cast(nn.Linear, self.decoder[-1])
        nn.init.zeros_(last.weight)
        with torch.no_grad():
            last.bias.view(config.directions, 2)[:, 0] = LOW_BIAS
            last.bias.view(config.directions, 2)[:, 1] = 0.0

    def _apply(self, fn, recurse=True):
        # The float64 tables must stay float64 under .half()/.float(); only devices may change.
        tables = {k: getattr(self, k) for k in ("cos_b", "sin_b", "cos_u", "sin_u")}
        out = super()._apply(fn, recurse)
        for k, v in tables.items():
            moved = fn(v)
            self._buffers[k] = v.to(moved.device)
        return out

    def prior(self, scans: torch.Tensor) -> torch.Tensor:
        """(B, T, N) scans -> (B, d) float32 static-world v_hi of the newest frame."""
        return static_prior(
            scans[:, -1],
            self.cos_b,
            self.sin_b,
            self.cos_u,
            self.sin_u,
            self.range_max,
            self.v_max,
            self.horizon,
            self.robot_radius,
        )

    def forward(self, scans: torch.Tensor, odom: torch.Tensor | None = None) -> torch.Tensor:
        """Predicts safe-speed intervals: the static prior plus a learned, bounded correction.

        Args:
            scans: (B, T, N) ranges in metres, oldest frame first.
            odom: (B, T, 3) world-frame poses, required iff the model has ``ego_motion``.

        Returns:
            (B, d, 2) float32 (v_lo, v_hi) with 0 <= v_lo <= v_hi <= v_max.
        """
        logits = self.logits(scans, odom).to(torch.float32)  # (B, d, 2), shapes checked there
        base = self.prior(scans)  # (B, d) m/s, baseline 3
        v_hi = torch.clamp(base + self.correction * torch.tanh(logits[..., 1]), 0.0, self.v_max)
        v_lo = v_hi * torch.sigmoid(logits[..., 0])  # (B, d) in [0, v_hi]
        return torch.stack([v_lo, v_hi], dim=-1)  # (B, d, 2)


def vopnet_static(**kwargs: Any) -> StaticPriorVOPNet:
    """Builds the static-prior VOP-Net. Keyword-only: :class:`StaticPriorConfig` fields.

    Args:
        **kwargs: :func:`vopnet`'s arguments (``beams``, ``history``, ``directions``, ``v_max``,
            ``range_max``, ``ego_motion``, ``width``, ``arch``, ...) plus ``robot_radius`` (r_A
            of the label set, metres), ``horizon`` (its tau, seconds) and ``correction``.

    Returns:
        A :class:`StaticPriorVOPNet` in training mode.

    Raises:
        ConfigError: an unknown or out-of-range argument; the message names it.
    """
    unknown = sorted(set(kwargs) - {f.name for f in fields(StaticPriorConfig)})
    if unknown:
        raise ConfigError(f"vopnet_static: unknown argument(s) {', '.join(unknown)}")
    return StaticPriorVOPNet(StaticPriorConfig(**kwargs))
