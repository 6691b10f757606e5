"""Plate modes and the exact modal step against closed forms (docs/physics/checks.md)."""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from fmus.physics.materials import Air, Plate, Sphere, contact_stiffness, effective_modulus
from fmus.physics.plate import PlateDynamics, plate_modes, step_coefficients


def test_frequencies_of_the_lowest_modes():
    modes = plate_modes(Plate(), 2 * math.pi * 1000)
    expected = [135.84, 312.54, 366.64, 543.34, 607.05, 751.30]
    assert modes.frequency[:6] == pytest.approx(expected, abs=0.01)  # measured 4.2e-3 Hz
    indices = list(zip(modes.n[:6], modes.m[:6], strict=True))
    assert indices == [(1, 1), (2, 1), (1, 2), (2, 2), (3, 1), (1, 3)]


@pytest.mark.parametrize("f_max, count", [(2.5e3, 24), (5e3, 50), (500e3, 5748)])
def test_mode_counts(f_max, count):
    assert plate_modes(Plate(), 2 * math.pi * f_max).count == count


def test_thesis_literal_stiffness_raises_frequencies_by_1_17():
    ratio = plate_modes(Plate(thesis_literal=True), 1e4).omega[0] / plate_modes(
        Plate(), 1e4).omega[0]
    assert ratio == pytest.approx(math.sqrt(1 + 0.37), rel=1e-15)  # measured 2.2e-16
    assert ratio == pytest.approx(1.17, abs=1.5e-3)  # measured 4.7e-4


def test_material_figures():
    plate = Plate()
    # the figures as quoted (docs/physics/checks.md); measured 5.7e-6, 1.6e-4, 7.5e-5, 4.4e-5
    assert effective_modulus(Sphere(), plate) == pytest.approx(6.312e9, rel=2e-5)
    assert contact_stiffness(Sphere(), plate) == pytest.approx(1.190e9, rel=5e-4)
    assert Sphere().mass == pytest.approx(0.2614, rel=2.5e-4)
    assert plate.point_impedance == pytest.approx(7728, rel=1.5e-4)
    # Coincidence frequency f_c = c^2 / (2 pi) sqrt(rho h / B), with c0 = 343 m/s.
    f_c = 343.0**2 / (2 * math.pi) * math.sqrt(plate.mass_per_area / plate.bending_stiffness)
    assert f_c == pytest.approx(780, rel=1e-3)  # measured 2.8e-4
    assert Air().impedance == pytest.approx(408.0)


@pytest.mark.parametrize("h", [1e-6, 2e-4, 3.7e-5])
def test_step_coefficients_match_the_matrix_exponential(h):
    modes = plate_modes(Plate(), 2 * math.pi * 500e3)
    c = step_coefficients(modes, h)
    for k in (0, 7, 400, 5747):
        w, d, mass = modes.omega[k], modes.decay[k], modes.modal_mass
        # state (q, v, f, f') with f' constant: first-order hold of the force
        a = np.zeros((4, 4))
        a[0, 1], a[1, 0], a[1, 1], a[1, 2], a[2, 3] = 1, -w * w, -2 * d, 1 / mass, 1
        e = expm(a * h)
        got = np.array([[c.qq[k], c.qv[k]], [c.vq[k], c.vv[k]]])
        # measured 1.6e-13, 7.1e-13 and 9.3e-14 (worst over the steps and modes)
        np.testing.assert_allclose(got, e[:2, :2], rtol=5e-13, atol=1e-300)
        unit_f0 = e @ [0, 0, 1, -1 / h]
        unit_f1 = e @ [0, 0, 0, 1 / h]
        np.testing.assert_allclose([c.q0[k], c.v0[k]], unit_f0[:2], rtol=2e-12)
        np.testing.assert_allclose([c.q1[k], c.v1[k]], unit_f1[:2], rtol=3e-13)


def test_invalid_step_is_refused():
    modes = plate_modes(Plate(), 1e4)
    for h in (0.0, -1e-6, math.nan, math.inf):
        with pytest.raises(ValueError, match="step size"):
            step_coefficients(modes, h)


def test_free_decay_and_impulse_response_match_the_closed_form():
    """Displacement impulse response sum phi(e) phi(r) e^(-delta t) sin(Theta t)/(M Theta)."""
    modes = plate_modes(Plate(), 2 * math.pi * 3000)
    e, r = (0.3, 0.15), (0.6, 0.6)
    plate = PlateDynamics(modes, [e, r])
    impulse = 1e-3  # N*s, delivered as a short first-order-hold triangle
    h = 1e-6
    plate.step(h, np.array([impulse / h, 0.0]))  # triangle of area impulse
    plate.step(h, np.array([0.0, 0.0]))
    # Coarse steps far past the pulse: exact for any h.
    for _ in range(37):
        plate.step(2e-4, np.zeros(2))
    t = 2 * h + 37 * 2e-4
    phi_e, phi_r = modes.shapes(*e), modes.shapes(*r)
    t_pulse = h  # centroid of the triangle
    tau = t - t_pulse
    closed = impulse * np.sum(phi_e * phi_r * np.exp(-modes.decay * tau)
                              * np.sin(modes.damped_omega * tau)
                              / (modes.modal_mass * modes.damped_omega))
    assert plate.displacement(1) == pytest.approx(closed, rel=3e-7)  # measured 9.7e-8


def test_prediction_is_the_exact_step():
    """In one state, for several end forces at the other point (the state's part of the
    prediction is kept, the other forces' part is not)."""
    modes = plate_modes(Plate(), 2 * math.pi * 20e3)
    plate = PlateDynamics(modes, [(0.4, 0.35), (0.2, 0.5)])
    plate.step(1e-6, np.array([100.0, -30.0]))
    state = plate.z, plate.forces
    h = 1e-6
    for f_end in (np.array([250.0, 40.0]), np.array([250.0, -900.0])):
        plate.z, plate.forces = state
        w_free, v_free, comp, vcomp = plate.prediction(h, 0, f_end)
        plate.step(h, f_end)
        # measured 0 to 4.4e-16
        assert plate.displacement(0) == pytest.approx(w_free + comp * f_end[0], rel=1e-15)
        assert plate.velocity(0) == pytest.approx(v_free + vcomp * f_end[0], rel=1e-15)
        assert comp > 0 and vcomp > 0


def test_every_mode_decays_at_eta_omega_over_two():
    """Each mode's decay rate and damped frequency from the plate's constants, written
    here independently of the library: omega_nm = sqrt(D / (rho h)) ((n pi/a)^2 +
    (m pi/b)^2), D = E h^3 / (12 (1 - nu^2)), delta = eta omega / 2, Theta = sqrt(omega^2 -
    delta^2); and a mode left free decays by exp(-delta t) over 100 periods."""
    a, b, h, rho, e, nu, eta = 0.8, 0.7, 0.035, 1150.0, 5.6e9, 0.37, 0.02
    plate = Plate(a, b, h, rho, e, nu, eta)
    modes = plate_modes(plate, 2 * math.pi * 2500.0)
    stiffness = e * h**3 / (12 * (1 - nu**2))
    omega = math.sqrt(stiffness / (rho * h)) * ((modes.n * math.pi / a) ** 2
                                                + (modes.m * math.pi / b) ** 2)
    assert modes.decay == pytest.approx(eta * omega / 2, rel=2e-15)  # measured 4.4e-16
    assert modes.damped_omega == pytest.approx(np.sqrt(omega**2 - (eta * omega / 2) ** 2),
                                               rel=2e-15)  # measured 6.7e-16
    dynamics = PlateDynamics(modes, [(0.4, 0.35)])
    dynamics.set_state(np.full(modes.count, 1e-6), np.zeros(modes.count))  # at rest
    periods = 100
    period = 2 * math.pi / modes.damped_omega[0]
    for _ in range(periods):
        dynamics.step(period, np.zeros(1))
    # q = q0 exp(-delta t) (cos Theta t + delta / Theta sin Theta t): q0 exp(-delta t) here
    decayed = 1e-6 * math.exp(-eta * omega[0] / 2 * periods * period)
    assert dynamics.q[0] == pytest.approx(decayed, rel=1.5e-14)  # measured 4.0e-15
