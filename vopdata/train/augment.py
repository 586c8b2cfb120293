"""Exact symmetry augmentation of training batches: rotations by whole grid steps, mirroring.

A sample seen by a robot whose heading is offset by ``delta`` (or in a mirrored world) is
another valid sample, and it can be made from the stored one without relabelling:

* **rotate** by ``m`` beams (``delta = m * 2*pi/N``): every frame's scan is rolled by ``m``
  beams, the label by ``m * d / N`` directions, and every odometry yaw becomes
  ``yaw - delta`` (world positions unchanged), so the relative poses the ego-motion warp
  reads turn by ``delta`` in the robot frame. This is exact only when ``m * d / N`` is a
  whole number of directions: the shifts are the multiples of ``N / gcd(N, d)`` beams, and a
  layout with ``gcd(N, d) = 1`` has none but 0, so ``rotate`` is refused there.
* **mirror** about the robot's heading: beam ``j`` -> ``(N - j) mod N`` and direction ``k``
  -> ``(d - k) mod d`` (both grids start at ``-pi``, which the mirror maps onto itself), and the
  world-frame odometry is reflected, ``(x, y, yaw) -> (x, -y, -yaw)``, which mirrors every
  relative pose in the robot frame. Always exact.

Per sample, the shift (uniform over the exact ones) and the mirror (probability 1/2) are drawn
from a generator seeded by ``(seed, step, rank)``: the same seed gives the same batches, and a
resumed run draws what the uninterrupted one would have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from vopdata.errors import ConfigError
from vopdata.schema import ANGLE_MIN

__all__ = ["AUGMENTS", "Augmentation", "parse_augment"]

AUGMENTS = ("rotate", "mirror")  # canonical order


def parse_augment(value) -> tuple[str, ...]:
    """``"rotate,mirror"``, a list of names, None or ``""`` -> canonical tuple of names.

    Raises:
        ConfigError: an unknown name (named, with the known ones).
    """
    if value is None or value == "" or value == "none":
        return ()
    names = [v.strip() for v in value.split(",")] if isinstance(value, str) else list(value)
    if not all(isinstance(n, str) for n in names):
        raise ConfigError(f"augment: expected names, got {value!r}")
    unknown = sorted(set(names) - set(AUGMENTS))
    if unknown:
        raise ConfigError(
            f"augment: unknown augmentation {unknown[0]!r}; choose from {', '.join(AUGMENTS)}"
        )
    return tuple(a for a in AUGMENTS if a in names)


@dataclass(frozen=True)
class Augmentation:
    """The exact symmetries of one beam/direction layout (module docstring).

    Attributes:
        names: the enabled augmentations, canonical order.
        beams: N. directions: d.
    """

    names: tuple[str, ...]
    beams: int
    directions: int

    @classmethod
    def for_layout(
        cls, names: tuple[str, ...], beams: int, directions: int, angle_min: float = ANGLE_MIN
    ) -> Augmentation | None:
        """The augmentation of this layout, or None when ``names`` is empty.

        Raises:
            ConfigError: ``rotate`` on a layout without an exact rotation, or grids that do
                not start at -pi (one line naming both grids and the fix).
        """
        if not names:
            return None
        if angle_min != ANGLE_MIN:
            raise ConfigError(
                f"--augment: beams and directions must both start at -pi (got {angle_min}); "
                "drop --augment"
            )
        if "rotate" in names and math.gcd(beams, directions) == 1:
            raise ConfigError(
                f"--augment rotate: {beams} beams and {directions} directions share no grid "
                f"step (gcd 1), so no rotation is exact; use --augment mirror, or labels with a "
                f"direction count sharing a factor with {beams}"
            )
        return cls(tuple(names), int(beams), int(directions))

    @property
    def rotations(self) -> int:
        """How many exact rotations there are (``gcd(N, d)``, 1 without ``rotate``)."""
        return math.gcd(self.beams, self.directions) if "rotate" in self.names else 1

    def draw(self, batch: int, seed: int, step: int, rank: int = 0) -> tuple[np.ndarray, ...]:
        """Per-sample rotation index in ``[0, rotations)`` and mirror flag for ``step``."""
        rng = np.random.default_rng([int(seed), int(step), int(rank), 0xA06])
        turn = rng.integers(0, self.rotations, batch)  # (b,) in units of N/gcd beams
        flip = rng.random(batch) < 0.5 if "mirror" in self.names else np.zeros(batch, bool)
        return turn, flip

    def apply(
        self,
        scans: torch.Tensor,
        target: torch.Tensor,
        odom: torch.Tensor | None,
        turn: np.ndarray,
        flip: np.ndarray,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The transformed batch.

        Args:
            scans: (b, T, N) ranges. target: (b, d, 2) labels. odom: (b, T, 3) world poses.
            turn: (b,) rotation index (a turn of ``turn * 2*pi / gcd(N, d)``).
            flip: (b,) mirror first.

        Returns:
            ``(scans, target, odom)`` of the rotated/mirrored samples.
        """
        n, d, g = self.beams, self.directions, self.rotations
        dev = scans.device
        t = torch.from_numpy(np.asarray(turn, np.int64)).to(dev).unsqueeze(1)  # (b, 1)
        f = torch.from_numpy(np.asarray(flip, bool)).to(dev).unsqueeze(1)  # (b, 1)

        def source(size: int) -> torch.Tensor:
            # new[i] = mirrored[(i - shift) mod size]; mirrored[i] = old[(size - i) mod size]
            src = torch.remainder(torch.arange(size, device=dev) - t * (size // g), size)
            return torch.where(f, torch.remainder(size - src, size), src)  # (b, size)

        src_b = source(n)  # (b, N)
        src_d = source(d)  # (b, d)
        scans = torch.gather(scans, 2, src_b.unsqueeze(1).expand_as(scans))  # (b, T, N)
        target = torch.gather(target, 1, src_d.unsqueeze(2).expand_as(target))  # (b, d, 2)
        if odom is not None:
            sign = torch.where(f, -1.0, 1.0).to(odom.dtype)  # (b, 1): world reflection y -> -y
            delta = t.to(odom.dtype) * (2.0 * math.pi / g)  # (b, 1) rad, heading offset
            odom = torch.stack(
                [odom[..., 0], sign * odom[..., 1], sign * odom[..., 2] - delta], dim=-1
            )  # (b, T, 3) world-frame (x m, y m, yaw rad)
        return scans, target, odom
