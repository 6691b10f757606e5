"""Receiver points for the radiated sound: a near-equal-area set on a hemisphere.

Layout (the thesis gives only "513 equidistant points"): a golden-spiral (Fibonacci)
hemisphere. Point i = 0..N-1 sits at height z_i = R (1 - (i + 1/2) / N) above the
plate plane and azimuth phi_i = i * pi (3 - sqrt 5). By Archimedes' hat-box theorem
the band of the hemisphere between heights R (1 - i/N) and R (1 - (i+1)/N) has area
2 pi R^2 / N, so every point stands for exactly that area: the weights are equal and
sum to 2 pi R^2, and the sum is the midpoint rule in z (accurate for the smooth
directivity of a plate). The golden-angle azimuths make the points' Voronoi cells
near-equal too: for N = 513, 90 % are within +-10 % of 2 pi R^2 / N and all within
0.5 to 1.3 times it (the smallest are cut by the rim z = 0). All points have z > 0
(the receiver half space, see fmus/physics/__init__.py). Coordinates are in m, in the plate's frame:
x, y in the plate plane, z up, the hemisphere centred at ``centre``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))  # rad


@dataclass(frozen=True)
class Receivers:
    """Receiver points and the area each one stands for.

    ``positions`` (N, 3) in m; ``weights`` (N,) in m^2, the area dA_r used in the
    power sum W = sum_r dA_r p_r^2 / (rho0 c0).
    """

    positions: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        positions = np.array(self.positions, dtype=float)
        weights = np.array(self.weights, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 3 or positions.shape[0] < 1:
            raise ValueError(f"positions must be an (N, 3) array with N >= 1, "
                             f"got shape {positions.shape}")
        if weights.shape != (positions.shape[0],):
            raise ValueError(f"weights must have shape ({positions.shape[0]},), "
                             f"got {weights.shape}")
        if not np.all(np.isfinite(positions)):
            raise ValueError("positions must be finite (m)")
        if not (np.all(np.isfinite(weights)) and np.all(weights >= 0.0)):
            raise ValueError("weights must be finite and >= 0 m^2")
        for array in (positions, weights):
            array.setflags(write=False)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "weights", weights)

    @property
    def count(self) -> int:
        return int(self.weights.size)


def hemisphere(count: int = 513, radius: float = 10.0,
               centre: tuple[float, float, float] = (0.4, 0.35, 0.0)) -> Receivers:
    """``count`` golden-spiral points on the upper (z >= centre z) hemisphere of ``radius`` m.

    The default centre is the centre of the thesis's 0.8 x 0.7 m plate.
    """
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise ValueError(f"count must be an integer >= 1, got {count!r}")
    if not (isinstance(radius, int | float) and math.isfinite(radius) and radius > 0.0):
        raise ValueError(f"radius must be a finite number > 0 m, got {radius!r}")
    centre_array = np.asarray(centre, dtype=float)
    if centre_array.shape != (3,) or not np.all(np.isfinite(centre_array)):
        raise ValueError(f"centre must be 3 finite coordinates in m, got {centre!r}")
    i = np.arange(count)
    cos_theta = 1.0 - (i + 0.5) / count
    sin_theta = np.sqrt((1.0 - cos_theta) * (1.0 + cos_theta))
    phi = GOLDEN_ANGLE * i
    unit = np.column_stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi), cos_theta])
    weights = np.full(count, 2.0 * math.pi * radius * radius / count)
    return Receivers(centre_array + radius * unit, weights)
