"""Hertz + viscous contact of a sphere on a plate, the sphere stepped by HHT-alpha.

Indentation delta = x_s - w (m): the sphere's downward position minus the plate's
downward deflection at the contact point; contact while delta > 0. The contact
force, pushing the sphere up and the plate down, is

    F = s delta^1.5 + c delta',  clipped at F >= 0, and F = 0 for delta <= 0.

The sphere obeys m x_s'' = m g - F, integrated with the Hilber-Hughes-Taylor
alpha method (Hilber, Hughes & Taylor 1977): Newmark's update

    x+ = x + h v + h^2 [(1/2 - beta) a + beta a+],  v+ = v + h [(1 - gamma) a + gamma a+],

beta = (1 - alpha)^2 / 4, gamma = (1 - 2 alpha) / 2, with the equation of motion
weighted (1 + alpha) at the new step and -alpha at the old one:
m a+ = (1 + alpha)(m g - F+) - alpha (m g - F). The plate enters through its
exact step: w+ = w_free + C F+ and w'+ = w'_free + C_v F+ (see plate.PlateDynamics.prediction),
so each step is one scalar equation in F+, solved by safeguarded Newton-Raphson.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .materials import GRAVITY


@dataclass(frozen=True)
class ContactForce:
    """The contact force (N, >= 0) and its parts; hertz + viscous == total."""

    total: float
    hertz: float
    viscous: float


def contact_force(indentation: float, rate: float, stiffness: float,
                  damping: float) -> ContactForce:
    """Hertz + viscous force for an indentation (m) and its rate (m/s).

    The viscous part is c * rate, reduced where needed so that the total is >= 0.
    """
    if indentation <= 0.0:
        return ContactForce(0.0, 0.0, 0.0)
    hertz = stiffness * indentation**1.5
    total = max(0.0, hertz + damping * rate)
    return ContactForce(total, hertz, total - hertz)


@dataclass
class SphereState:
    """Position (m, downward, of the lowest point), velocity (m/s), HHT acceleration
    (m/s^2) and the contact force (N) at the end of the last step."""

    position: float
    velocity: float
    acceleration: float
    force: float = 0.0


class ContactIntegrator:
    """A sphere in free flight and in contact with a plate, stepped by HHT-alpha."""

    def __init__(self, mass: float, stiffness: float, damping: float,
                 alpha: float = -1.0 / 3.0, tolerance: float = 1e-10,
                 gravity: float = GRAVITY):
        if not -1.0 / 3.0 <= alpha <= 0.0:
            raise ValueError(f"hht_alpha must be in [-1/3, 0], got {alpha}")
        self.mass = mass
        self.stiffness = stiffness
        self.damping = damping
        self.alpha = alpha
        self.beta = (1.0 - alpha) ** 2 / 4.0
        self.gamma = (1.0 - 2.0 * alpha) / 2.0
        self.tolerance = tolerance
        self.gravity = gravity

    def initial_state(self, position: float, velocity: float) -> SphereState:
        """A sphere out of contact at ``position`` (m) moving at ``velocity`` (m/s)."""
        return SphereState(position, velocity, self.gravity, 0.0)

    def step(self, state: SphereState, h: float, w_free: float, v_free: float,
             compliance: float, velocity_compliance: float) -> tuple[SphereState, ContactForce]:
        """Advance ``state`` by ``h`` s against a plate whose end-of-step deflection is
        w_free + compliance * F+ (m) and velocity v_free + velocity_compliance * F+ (m/s)."""
        alpha, beta, gamma, m, g = self.alpha, self.beta, self.gamma, self.mass, self.gravity
        # The end state as affine functions of the unknown end force F+.
        a_const = ((1.0 + alpha) * g - alpha * (g - state.force / m))
        a_slope = -(1.0 + alpha) / m
        x_pred = state.position + h * state.velocity + h * h * (0.5 - beta) * state.acceleration
        v_pred = state.velocity + h * (1.0 - gamma) * state.acceleration
        delta_const = x_pred + h * h * beta * a_const - w_free
        delta_slope = h * h * beta * a_slope - compliance
        rate_const = v_pred + h * gamma * a_const - v_free
        rate_slope = h * gamma * a_slope - velocity_compliance

        def residual(f: float) -> tuple[float, float, ContactForce]:
            delta = delta_const + delta_slope * f
            rate = rate_const + rate_slope * f
            cf = contact_force(delta, rate, self.stiffness, self.damping)
            if cf.total > 0.0:
                derivative = 1.0 - (1.5 * self.stiffness * math.sqrt(delta) * delta_slope
                                    + self.damping * rate_slope)
            else:
                derivative = 1.0
            return f - cf.total, derivative, cf

        force = self._solve(residual, state.force)
        _, _, cf = residual(force)
        a_new = a_const + a_slope * cf.total
        new = SphereState(
            position=x_pred + h * h * beta * a_new,
            velocity=v_pred + h * gamma * a_new,
            acceleration=a_new,
            force=cf.total,
        )
        return new, cf

    def _solve(self, residual, guess: float) -> float:
        """Root of the increasing residual R(F) = F - contact(F) on [0, contact(0)]."""
        r0, _, cf0 = residual(0.0)
        if r0 >= 0.0:
            return 0.0  # no compressive force even with the plate unloaded
        low, high = 0.0, cf0.total
        f = min(max(guess, low), high)
        scale = max(high, 1.0)
        for _ in range(100):
            r, dr, _ = residual(f)
            if r > 0.0:
                high = f
            else:
                low = f
            step = r / dr
            f_new = f - step
            if not low < f_new < high:
                f_new = 0.5 * (low + high)
            if abs(f_new - f) <= self.tolerance * scale or high - low <= self.tolerance * scale:
                return f_new
            f = f_new
        raise RuntimeError("contact Newton-Raphson did not converge in 100 iterations")

    def time_to_contact(self, state: SphereState, plate_deflection: float) -> float:
        """Time (s) until free flight reaches a plate held at ``plate_deflection`` (m);
        0 in contact, +inf if it never does."""
        gap = plate_deflection - state.position
        if gap <= 0.0 or state.force > 0.0:
            return 0.0
        v, g = state.velocity, self.gravity
        if g > 0.0:
            return (-v + math.sqrt(v * v + 2.0 * g * gap)) / g
        return gap / v if v > 0.0 else math.inf
