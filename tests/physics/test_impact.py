"""The monolithic reference solver against an independent solve_ivp integration."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus.physics.contact import contact_force
from fmus.physics.impact import ImpactSetup, simulate_contact, summarize_contact
from fmus.physics.materials import impact_speed


def solve_ivp_contact(setup: ImpactSetup, modes):
    """Contact of the sphere with a truncated plate, integrated by DOP853 to 1e-11."""
    phi = modes.shapes(*setup.impact_point)
    contact = setup.contact()
    k = modes.count

    def force(y):
        return contact_force(y[0] - phi @ y[2:2 + k], y[1] - phi @ y[2 + k:],
                             contact.stiffness, contact.damping).total

    def rhs(_t, y):
        f = force(y)
        q, v = y[2:2 + k], y[2 + k:]
        acc = phi * f / modes.modal_mass - 2 * modes.decay * v - modes.omega**2 * q
        return np.concatenate(([y[1], contact.gravity - f / contact.mass], v, acc))

    def separation(_t, y):  # the unclipped force crosses zero: the sphere lets go
        delta = max(y[0] - phi @ y[2:2 + k], 0.0)
        return contact.stiffness * delta**1.5 + contact.damping * (y[1] - phi @ y[2 + k:])

    separation.terminal, separation.direction = True, -1
    y0 = np.zeros(2 + 2 * k)
    y0[1] = impact_speed(setup.drop_height)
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
    peak, duration, rebound = solve_ivp_contact(setup, modes)
    assert ours.peak_force == pytest.approx(peak, rel=1e-3)
    assert ours.duration == pytest.approx(duration, rel=1e-3)
    assert ours.rebound_velocity == pytest.approx(rebound, rel=1e-3)

