"""The monolithic reference solver against an independent solve_ivp integration."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus.physics.impact import ImpactSetup, simulate_contact, summarize_contact

G = 9.81  # m/s^2


def independent_modes(setup: ImpactSetup, count: int):
    """The ``count`` lowest modes of the simply supported plate, from its constants alone:
    omega_nm = sqrt(D / (rho h)) ((n pi / a)^2 + (m pi / b)^2), D = E h^3 / (12 (1 - nu^2)),
    shapes sin(n pi x / a) sin(m pi y / b) (modal mass rho h a b / 4), decay eta omega / 2."""
    p = setup.plate
    wave = math.sqrt(p.youngs_modulus * p.thickness**3 / (12 * (1 - p.poisson_ratio**2))
                     / (p.density * p.thickness))
    n, m = np.meshgrid(np.arange(1, 40), np.arange(1, 40), indexing="ij")
    omega = wave * ((n * math.pi / p.length_x) ** 2 + (m * math.pi / p.length_y) ** 2)
    order = np.argsort(omega, axis=None, kind="stable")[:count]
    n, m, omega = n.ravel()[order], m.ravel()[order], omega.ravel()[order]
    x, y = setup.impact_point
    phi = np.sin(n * math.pi * x / p.length_x) * np.sin(m * math.pi * y / p.length_y)
    mass = p.density * p.thickness * p.length_x * p.length_y / 4
    return phi, omega, p.loss_factor * omega / 2, mass


def solve_ivp_contact(setup: ImpactSetup, count: int):
    """Contact of the sphere with the plate's ``count`` lowest modes, integrated by DOP853
    to 1e-11 with its own force law: F = s delta^1.5 + c delta' (zero when that is
    negative), s = 4/3 sqrt(R) E*, 1/E* = (1 - nu_s^2)/E_s + (1 - nu_p^2)/E_p."""
    sphere, plate = setup.sphere, setup.plate
    phi, omega, decay, modal_mass = independent_modes(setup, count)
    modulus = 1 / ((1 - sphere.poisson_ratio**2) / sphere.youngs_modulus
                   + (1 - plate.poisson_ratio**2) / plate.youngs_modulus)
    stiffness = 4 / 3 * math.sqrt(sphere.radius) * modulus
    mass = 4 / 3 * math.pi * sphere.radius**3 * sphere.density
    c, k = setup.damping, count

    def force(y):
        delta, rate = y[0] - phi @ y[2:2 + k], y[1] - phi @ y[2 + k:]
        return max(stiffness * delta**1.5 + c * rate, 0.0) if delta > 0 else 0.0

    def rhs(_t, y):
        f = force(y)
        q, v = y[2:2 + k], y[2 + k:]
        acc = phi * f / modal_mass - 2 * decay * v - omega**2 * q
        return np.concatenate(([y[1], G - f / mass], v, acc))

    def separation(_t, y):  # the unclipped force crosses zero: the sphere lets go
        delta = max(y[0] - phi @ y[2:2 + k], 0.0)
        return stiffness * delta**1.5 + c * (y[1] - phi @ y[2 + k:])

    separation.terminal, separation.direction = True, -1
    y0 = np.zeros(2 + 2 * k)
    y0[1] = math.sqrt(2 * G * setup.drop_height)
    sol = solve_ivp(rhs, (0, 2e-3), y0, method="DOP853", rtol=1e-11, atol=1e-15,
                    events=separation, dense_output=True, max_step=2e-6)
    t_end = sol.t_events[0][0]
    grid = np.linspace(0, t_end, 20001)
    peak = max(force(sol.sol(t)) for t in grid)
    return peak, t_end, -sol.y_events[0][0][1]


def test_monolithic_reference_agrees_with_solve_ivp():
    setup = ImpactSetup()  # c = 12 N s/m, impact at (0.4, 0.35)
    modes = setup.modes().subset(50)
    h = simulate_contact(setup, 1e-3, modes=modes)
    ours = summarize_contact(h.time, h.force, h.indentation, h.sphere_velocity)
    peak, duration, rebound = solve_ivp_contact(setup, 50)
    # measured 1.2e-5, 1.2e-4 (the 1 us steps) and 2.6e-5: about three times those
    assert ours.peak_force == pytest.approx(peak, rel=4e-5)
    assert ours.duration == pytest.approx(duration, rel=4e-4)
    assert ours.rebound_velocity == pytest.approx(rebound, rel=8e-5)

