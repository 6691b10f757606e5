"""Materials, geometry and defaults of the thesis (Table 3.1, section 3.2), SI units."""

from __future__ import annotations

import math
from dataclasses import dataclass

GRAVITY = 9.81  # m/s^2, as in the thesis


@dataclass(frozen=True)
class Sphere:
    """A homogeneous elastic sphere (steel by default)."""

    radius: float = 0.02  # m
    density: float = 7800.0  # kg/m^3
    youngs_modulus: float = 210e9  # Pa
    poisson_ratio: float = 0.31  # -

    @property
    def mass(self) -> float:
        """Mass in kg."""
        return 4.0 / 3.0 * math.pi * self.radius**3 * self.density


@dataclass(frozen=True)
class Plate:
    """A simply supported rectangular Kirchhoff plate (Plexiglas by default).

    ``thesis_literal`` selects the thesis's bending stiffness E h^3 / (12 (1 - nu))
    (its eq. 2.24); the default is the correct E h^3 / (12 (1 - nu^2)).
    """

    length_x: float = 0.8  # m
    length_y: float = 0.7  # m
    thickness: float = 0.035  # m
    density: float = 1150.0  # kg/m^3
    youngs_modulus: float = 5.6e9  # Pa
    poisson_ratio: float = 0.37  # -
    loss_factor: float = 0.02  # -
    thesis_literal: bool = False

    @property
    def bending_stiffness(self) -> float:
        """Bending stiffness B in N*m."""
        nu = self.poisson_ratio
        denominator = 1.0 - nu if self.thesis_literal else 1.0 - nu * nu
        return self.youngs_modulus * self.thickness**3 / (12.0 * denominator)

    @property
    def mass_per_area(self) -> float:
        """Mass per unit area rho*h in kg/m^2."""
        return self.density * self.thickness

    @property
    def modal_mass(self) -> float:
        """Modal mass rho*h*Lx*Ly/4 of every mode shape sin*sin, in kg."""
        return self.mass_per_area * self.length_x * self.length_y / 4.0

    @property
    def point_impedance(self) -> float:
        """Point impedance of the infinite plate, 8*sqrt(B*rho*h), in N*s/m."""
        return 8.0 * math.sqrt(self.bending_stiffness * self.mass_per_area)

    def contains(self, x: float, y: float) -> bool:
        """True if (x, y) lies strictly inside the plate (m)."""
        return 0.0 < x < self.length_x and 0.0 < y < self.length_y


@dataclass(frozen=True)
class Air:
    """The fluid of the radiation half space."""

    density: float = 1.2  # kg/m^3
    sound_speed: float = 340.0  # m/s

    @property
    def impedance(self) -> float:
        """Characteristic impedance rho0*c0 in Pa*s/m."""
        return self.density * self.sound_speed


def effective_modulus(sphere: Sphere, plate: Plate) -> float:
    """Hertz effective modulus E*, 1/E* = (1-nu_s^2)/E_s + (1-nu_p^2)/E_p, in Pa."""
    compliance = (1.0 - sphere.poisson_ratio**2) / sphere.youngs_modulus + (
        1.0 - plate.poisson_ratio**2
    ) / plate.youngs_modulus
    return 1.0 / compliance


def contact_stiffness(sphere: Sphere, plate: Plate) -> float:
    """Hertz stiffness s = 4/3 sqrt(r_s) E*, in N/m^1.5 (F = s * delta^1.5)."""
    return 4.0 / 3.0 * math.sqrt(sphere.radius) * effective_modulus(sphere, plate)


def impact_speed(drop_height: float, gravity: float = GRAVITY) -> float:
    """Speed sqrt(2 g h) in m/s of a body dropped from rest through ``drop_height`` m."""
    return math.sqrt(2.0 * gravity * drop_height)
