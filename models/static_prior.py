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
paired with the :data:`PRIOR_WINDOW` directions nearest it each side, and only the few beams
closer than the window covers (``rho < r_A / sin(window)``, about 0.95 m at 1 degree per
direction) with more. The pair tables are constants of N and d (:func:`prior_tables`, buffers
rebuilt from the config), so the common case has static shapes: up to :data:`PRIOR_NEAR`
close returns per sample go through a fixed-size path; a batch with more lists its close pairs
(eager, TorchScript) or, in a ``.pt2`` program, pairs every return with a quarter turn each
side (``torch.cond`` holds both branches). The minimum over the same pair values is the same,
bit for bit (tested). Under ``torch.compile`` the prior runs eagerly, outside the graph.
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
PRIOR_NEAR = 32  # close returns per sample the prior's static-shape path takes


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


def _turn(
    cos_b: torch.Tensor, sin_b: torch.Tensor, cos_u: torch.Tensor, sin_u: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin of (direction angle - beam angle) for beams (..., 1) and directions (..., k).

    A return at range rho on beam j lies ``rho * cos`` along direction k and ``rho * sin``
    across it. Every path computes these with the same float64 operations, so a (beam,
    direction) pair gets the same bits whichever path (dense, windowed, static) computes it.
    """
    return cos_b * cos_u + sin_b * sin_u, cos_b * sin_u - sin_b * cos_u


def _pairs(rho: torch.Tensor, cos_t: torch.Tensor, sin_t: torch.Tensor, r2: float,
           reach: float) -> torch.Tensor:  # fmt: skip
    """Metres to first contact of every (return, direction) pair; ``reach`` where none.

    ``rho`` (..., 1) is the return's range (0 for no return: it then lies at the robot's
    centre, never ahead, so it touches nothing); ``cos_t``, ``sin_t`` (..., k) are
    :func:`_turn` of the pairs. Where the disk never touches (c2 <= 0) the ``where`` drops
    the value.
    """
    along = rho * cos_t  # p.u, metres
    across = rho * sin_t  # p x u, metres
    c2 = r2 - across * across
    # c2 > 0 is at least an ulp of r2 (~1e-17 m^2), so the clamp changes no value that counts;
    # it keeps sqrt off zeros and negatives, which take a slow path on the CPU (~6x).
    s = along - torch.sqrt(torch.clamp(c2, min=1e-200))
    return torch.where((along > 0.0) & (c2 > 0.0), s, torch.full_like(s, reach))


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
    r = torch.where(hit, rho, torch.zeros_like(rho))  # (B, N); no return -> 0 (touches nothing)
    h = torch.full((scan.shape[0], cos_u.shape[0]), reach, dtype=torch.float64, device=scan.device)
    n = scan.shape[1]
    for s0 in range(0, n, chunk):
        s1 = min(n, s0 + chunk)
        c, s = _turn(cos_b[s0:s1, None], sin_b[s0:s1, None], cos_u, sin_u)  # (c, d)
        h = torch.minimum(h, _pairs(r[:, s0:s1, None], c, s, r2, reach).amin(dim=1))  # (B, d)
    return _speeds(h, hit, rho, horizon, v_max, robot_radius)


def _near_range(robot_radius: float, window: int, directions: int) -> float:
    """Metres below which a return may touch directions beyond ``window`` of its own."""
    return robot_radius / math.sin((window - 1.5) * 2.0 * math.pi / directions)


def _windowed(directions: int, window: int) -> bool:
    """Whether a window of ``window`` directions each side saves pairs; else every pair is used.

    A window that reaches a quarter turn covers every touching pair: nothing to save.
    """
    inc = 2.0 * math.pi / directions
    return 2 * window + 1 < directions and (window - 1.5) * inc < 0.5 * math.pi


def prior_tables(
    cos_b: torch.Tensor, sin_b: torch.Tensor, cos_u: torch.Tensor, sin_u: torch.Tensor,
    window: int = PRIOR_WINDOW,
) -> list[torch.Tensor]:  # fmt: skip
    """The constant tables of :func:`static_prior` for N beams and d directions.

    Beam j (angle -pi + 2 pi j / N) is within inc/2 of direction ``k0(j) = round(j d / N)``.
    Its window (directions within ``window`` of k0) reaches (window - 1/2) inc either side,
    which covers ``asin(r_A / rho)`` with one direction to spare (float rounding at the edge)
    for every rho >= the near range; its wide window (a quarter turn and two directions each
    side) covers every direction a return can touch (``p.u > 0``) at any range. The window
    is stored by direction: row k lists the beams whose window holds k, padded with beam N
    (a return of range 0, which touches nothing), so a minimum over the row needs no scatter.

    Returns:
        ``[win_j, win_cos, win_sin, wide_k, wide_cos, wide_sin]``: beams per direction (d, M)
        int64 and :func:`_turn` of those pairs (d, M) float64; wide-window directions per
        beam (N + 1, 2W + 1) int64 and their :func:`_turn` (N + 1, 2W + 1) float64, row N
        the padding beam's (zeros).
    """
    n, d = cos_b.shape[0], cos_u.shape[0]
    beam = torch.arange(n, device=cos_b.device)
    k0 = torch.div(2 * beam * d + n, 2 * n, rounding_mode="floor")  # (N,) round(j d / N)
    k = torch.arange(d, device=cos_b.device)
    gap = torch.remainder(k.unsqueeze(1) - k0.unsqueeze(0) + d // 2, d) - d // 2  # (d, N)
    inside = gap.abs() <= window  # (d, N): direction k is in beam j's window
    m = int(inside.sum(dim=1).max())
    # The beams of each row first (in beam order), then padding: a stable sort of ~inside.
    order = torch.sort((~inside).to(torch.int64), dim=1, stable=True).indices[:, :m]  # (d, M)
    win_j = torch.where(inside.gather(1, order), order, torch.full_like(order, n))
    pad = torch.zeros(1, dtype=cos_b.dtype, device=cos_b.device)
    cb, sb = torch.cat([cos_b, pad]), torch.cat([sin_b, pad])  # (N + 1,) beam N: zeros
    win_cos, win_sin = _turn(cb[win_j], sb[win_j], cos_u.unsqueeze(1), sin_u.unsqueeze(1))
    half = min(d // 4 + 2, (d - 1) // 2)
    offsets = torch.arange(-half, half + 1, device=cos_b.device)
    k0 = torch.cat([k0, k0[:1]])  # the padding beam's row: any valid directions
    wide_k = torch.remainder(k0.unsqueeze(1) + offsets, d)  # (N + 1, 2W + 1)
    wide_cos, wide_sin = _turn(cb.unsqueeze(1), sb.unsqueeze(1), cos_u[wide_k], sin_u[wide_k])
    return [win_j, win_cos, win_sin, wide_k, wide_cos, wide_sin]


def _scatter_min(h: torch.Tensor, k: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """(B, d) h lowered by pair values s (B, ...) at direction indices k (B or 1, ...)."""
    b = h.shape[0]
    return h.scatter_reduce(1, k.reshape(k.shape[0], -1).expand(b, -1), s.reshape(b, -1), "amin")


def _near_fixed(h: torch.Tensor, r: torch.Tensor, close: torch.Tensor, wide_k: torch.Tensor,
                wide_cos: torch.Tensor, wide_sin: torch.Tensor, near: int, r2: float,
                reach: float) -> torch.Tensor:  # fmt: skip
    """The first ``near`` close returns of each sample, each with its wide window: static
    shapes, exact while no sample has more close returns than ``near``.

    ``r`` is (B, N + 1), its last column the padding beam (range 0).
    """
    b, n = close.shape
    pos = torch.cumsum(close.to(torch.int64), dim=1) - 1  # (B, N) slot of each close return
    slot = torch.where(close & (pos < near), pos, torch.full_like(pos, near))  # near: unused
    beams = torch.arange(n, device=r.device).expand(b, n)
    sel = torch.full((b, near + 1), n, dtype=torch.int64, device=r.device)  # padding beam
    sel = sel.scatter(1, slot, beams)[:, :near]  # (B, K) close beams, then padding
    rows = sel.reshape(-1)  # index_select: a plain gather is several times slower here
    shape = [b, near, wide_k.shape[1]]
    cos_t = wide_cos.index_select(0, rows).reshape(shape)  # (B, K, 2W+1)
    sin_t = wide_sin.index_select(0, rows).reshape(shape)
    s = _pairs(r.gather(1, sel).unsqueeze(-1), cos_t, sin_t, r2, reach)  # (B, K, 2W+1)
    return _scatter_min(h, wide_k.index_select(0, rows).reshape(shape), s)


def _near_all(h: torch.Tensor, r: torch.Tensor, close: torch.Tensor, wide_k: torch.Tensor,
              wide_cos: torch.Tensor, wide_sin: torch.Tensor, r2: float,
              reach: float) -> torch.Tensor:  # fmt: skip
    """Every return with its wide window: static shapes for any number of close returns."""
    s = _pairs(r.unsqueeze(-1), wide_cos, wide_sin, r2, reach)  # (B, N + 1, 2W+1)
    return _scatter_min(h, wide_k.unsqueeze(0), s)


def _near_pairs(h: torch.Tensor, r: torch.Tensor, close: torch.Tensor, wide_k: torch.Tensor,
                wide_cos: torch.Tensor, wide_sin: torch.Tensor, r2: float, reach: float,
                chunk: int) -> torch.Tensor:  # fmt: skip
    """Every close return with its wide window, listed (a batch's count varies: training)."""
    b, d = h.shape
    pairs = torch.nonzero(close)  # (P, 2) (sample, beam)
    step = max(1, chunk * b)  # pairs per (step, 2W+1) table: at most the dense path's memory
    for p0 in range(0, pairs.shape[0], step):
        bi = pairs[p0 : p0 + step, 0]
        bj = pairs[p0 : p0 + step, 1]
        cos_t = wide_cos.index_select(0, bj)  # (P, 2W+1)
        sin_t = wide_sin.index_select(0, bj)
        sp = _pairs(r[bi, bj].unsqueeze(1), cos_t, sin_t, r2, reach)  # (P, 2W+1)
        flat = (bi.unsqueeze(1) * d + wide_k.index_select(0, bj)).reshape(-1)
        h = h.reshape(-1).scatter_reduce(0, flat, sp.reshape(-1), "amin").reshape(b, d)
    return h


def _near_exported(few: torch.Tensor, h: torch.Tensor, r: torch.Tensor, close: torch.Tensor,
                   wide_k: torch.Tensor, wide_cos: torch.Tensor, wide_sin: torch.Tensor,
                   near: int, r2: float, reach: float) -> torch.Tensor:  # fmt: skip
    """``torch.cond`` of :func:`_near_fixed` and :func:`_near_all`: a ``.pt2`` program holds
    both with static shapes and runs the one ``few`` picks."""

    def fixed(*a: torch.Tensor) -> torch.Tensor:
        return _near_fixed(a[0], a[1], a[2], a[3], a[4], a[5], near, r2, reach)

    def every(*a: torch.Tensor) -> torch.Tensor:
        return _near_all(a[0], a[1], a[2], a[3], a[4], a[5], r2, reach)

    return torch.cond(few, fixed, every, (h, r, close, wide_k, wide_cos, wide_sin))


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
    tables: list[torch.Tensor] | None = None,
    near: int = PRIOR_NEAR,
) -> torch.Tensor:
    """Baseline 3's v_hi per direction: :func:`static_prior_dense`'s bits, from fewer pairs.

    Every return is paired with the directions of its window (:func:`prior_tables`); the
    returns closer than the window covers (``rho < r_A / sin((window - 1.5) inc)``, about
    0.95 m at r_A = 0.3 and 1 degree per direction) with their wide windows (a quarter turn
    each side) too. While no sample has more than ``near`` close returns, they go through
    fixed-size tables (static shapes: what a deployed batch of one mostly runs). A batch with
    more lists its close returns (eager and TorchScript: the count varies) or, in a ``.pt2``
    program, pairs every return with its wide window (``torch.cond`` picks). The minimum is
    over the same pair values: the same bits.

    Args:
        scan: (B, N) current ranges in metres; inf/NaN/<= 0/>= range_max mean no return.
        cos_b, sin_b: (N,) float64 beam directions; cos_u, sin_u: (d,) output directions.
        range_max: LiDAR range, metres. v_max: m/s. horizon: tau, s. robot_radius: r_A, m.
        window: directions each side of a beam's nearest one that it is always paired with.
        chunk: close returns per (chunk * B, 2W+1) table of the listed path (memory only).
        tables: :func:`prior_tables` of these directions and ``window`` (None: built here).
        near: close returns per sample the static-shape path takes.

    Returns:
        (B, d) float32 v_hi in [0, v_max]; every direction is 0 when a return lies within r_A.
    """
    d = cos_u.shape[0]
    if not _windowed(d, window):
        return static_prior_dense(scan, cos_b, sin_b, cos_u, sin_u, range_max, v_max, horizon,
                                  robot_radius)  # fmt: skip
    if not torch.jit.is_scripting():
        if torch.compiler.is_compiling() and not torch.compiler.is_exporting():
            # The close pairs' count varies: run it eagerly, outside the compiled graph.
            return _outside_graph()(scan, cos_b, sin_b, cos_u, sin_u, range_max, v_max, horizon,
                                  robot_radius, window, chunk, tables, near)  # fmt: skip
    t = tables
    if t is None:
        t = prior_tables(cos_b, sin_b, cos_u, sin_u, window)
    b, n = scan.shape
    rho = scan.to(torch.float64)  # (B, N) metres
    hit = (rho > 0.0) & (rho < range_max)  # (B, N); False for NaN and inf too
    reach = v_max * horizon
    r2 = robot_radius * robot_radius
    r = torch.where(hit, rho, torch.zeros_like(rho))  # (B, N); no return -> 0 (touches nothing)
    r = torch.cat([r, torch.zeros_like(r[:, :1])], dim=1)  # (B, N + 1): the padding beam
    m = t[0].shape[1]
    rw = r.index_select(1, t[0].reshape(-1)).reshape(b, d, m)  # (B, d, M) window ranges
    h = _pairs(rw, t[1], t[2], r2, reach).amin(dim=2)  # (B, d) metres
    dist = _near_range(robot_radius, window, d)
    close = hit & (rho > robot_radius) & (rho < dist)  # (B, N); <= r_A zeroes the sample below
    k = min(near, n)
    most = close.sum(dim=1).max()  # close returns of the sample with most
    if not torch.jit.is_scripting():
        if torch.compiler.is_exporting():  # static shapes: both branches in the program
            h = _near_exported(most <= k, h, r, close, t[3], t[4], t[5], k, r2, reach)
            return _speeds(h, hit, rho, horizon, v_max, robot_radius)
    count = int(most)
    if 0 < count <= k:
        h = _near_fixed(h, r, close, t[3], t[4], t[5], k, r2, reach)
    elif count > k:
        h = _near_pairs(h, r, close, t[3], t[4], t[5], r2, reach, chunk)
    return _speeds(h, hit, rho, horizon, v_max, robot_radius)


_TABLES = ("win_j", "win_cos", "win_sin", "wide_k", "wide_cos", "wide_sin")  # prior_tables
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
        win_j: torch.Tensor
        win_cos: torch.Tensor
        win_sin: torch.Tensor
        wide_k: torch.Tensor
        wide_cos: torch.Tensor
        wide_sin: torch.Tensor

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
        # The prior's pair tables (static shapes for N and d, so exports run no index maths).
        tables = prior_tables(cos_b, sin_b, cos_u, sin_u, PRIOR_WINDOW)
        for name, table in zip(_TABLES, tables, strict=True):
            self.register_buffer(name, table, persistent=False)
        last = cast(nn.Linear, self.decoder[-1])
        nn.init.zeros_(last.weight)
        with torch.no_grad():
            last.bias.view(config.directions, 2)[:, 0] = LOW_BIAS
            last.bias.view(config.directions, 2)[:, 1] = 0.0

    def _apply(self, fn, recurse=True):
        # The float64 tables must stay float64 under .half()/.float(); only devices may change.
        tables = {k: getattr(self, k) for k in ("cos_b", "sin_b", "cos_u", "sin_u", *_TABLES)}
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
            tables=[self.win_j, self.win_cos, self.win_sin, self.wide_k, self.wide_cos,
                    self.wide_sin],
        )  # fmt: skip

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
