"""Contact law and the HHT sphere against Hertz and Zener (docs/physics/checks.md)."""

import math

import pytest

from fmus.physics.contact import ContactIntegrator, contact_force
from fmus.physics.impact import ImpactSetup, simulate_contact, summarize_contact
from fmus.physics.materials import impact_speed


def summary(setup, **kwargs):
    h = simulate_contact(setup, 1e-3, **kwargs)
    return summarize_contact(h.time, h.force, h.indentation, h.sphere_velocity)


def test_force_law_parts_and_clipping():
    s, c = 1.19e9, 12.0
    f = contact_force(1e-4, 0.5, s, c)
    assert f.hertz == pytest.approx(s * 1e-6)
    assert f.viscous == pytest.approx(6.0)
    assert f.total == pytest.approx(f.hertz + f.viscous)
    pulling = contact_force(1e-9, -5.0, s, c)  # fast separation: viscous would pull
    assert pulling.total == 0.0 and pulling.hertz + pulling.viscous == pytest.approx(0.0)
    assert contact_force(-1e-6, 1.0, s, c).total == 0.0


def test_rigid_half_space_matches_hertz():
    """Hertz leaves out gravity, which keeps pushing the sphere in during the contact:
    the measured differences (duration +4.8e-4, peak force +1.8e-3, peak indentation
    +1.4e-3, t_c against 2.9433 delta_max / v0 -6.3e-4) are held at about three times;
    with gravity off they fall to 3e-5 and below. Issue 2's acceptance bound: 0.5 %."""
    r = summary(ImpactSetup(damping=0.0), rigid=True)
    assert r.duration == pytest.approx(441.7e-6, rel=1.5e-3)
    assert r.peak_force == pytest.approx(2156.5, rel=5e-3)
    assert r.peak_indentation == pytest.approx(148.6e-6, rel=4e-3)
    # Hertz: t_c = 2.9433 delta_max / v0
    assert r.duration == pytest.approx(2.9433 * r.peak_indentation / r.impact_velocity, rel=2e-3)


def test_rigid_elastic_rebound_keeps_the_impact_speed():
    r = summary(ImpactSetup(damping=0.0), rigid=True)
    assert r.impact_velocity == pytest.approx(impact_speed(0.05))
    assert r.rebound_velocity == pytest.approx(r.impact_velocity, rel=1e-6)  # measured 3.4e-7


def test_viscous_damping_dissipates():
    r = summary(ImpactSetup(damping=12.0), rigid=True)
    assert r.rebound_velocity < 0.99 * r.impact_velocity


def test_centre_impact_on_the_modal_plate_matches_zener():
    """Modes up to 500 kHz; Zener's infinite plate holds while edge reflections are late.
    Measured against Zener (the finite plate, gravity in the contact): duration +7.1e-4,
    peak force +2.9e-3, restitution +3.3e-4, held at about three times (issue 2's
    acceptance bounds: 1.5 %, 1.5 %, 2 %)."""
    r = summary(ImpactSetup(damping=0.0))
    assert r.duration == pytest.approx(464.5e-6, rel=2e-3)
    assert r.peak_force == pytest.approx(1716.0, rel=9e-3)
    assert r.restitution == pytest.approx(0.662, rel=1e-3)


def test_too_few_modes_over_predict_the_peak_force():
    setup = ImpactSetup()
    full = setup.modes()
    peaks = [summary(setup, modes=full.subset(k)).peak_force for k in (24, 343, full.count)]
    assert peaks[0] > peaks[1] > peaks[2]
    assert peaks[0] == pytest.approx(1824, rel=3e-4)  # measured 9.6e-5
    assert peaks[2] == pytest.approx(1710, rel=4e-4)  # measured 1.2e-4


def test_hht_parameters_and_free_flight():
    with pytest.raises(ValueError, match="hht_alpha"):
        ContactIntegrator(1.0, 1e9, 0.0, alpha=0.1)
    sphere = ContactIntegrator(0.26, 1.19e9, 12.0)
    assert (sphere.beta, sphere.gamma) == pytest.approx((4 / 9, 5 / 6))
    state = sphere.initial_state(-0.05, 0.0)
    t = sphere.time_to_contact(state, 0.0)
    assert t == pytest.approx(math.sqrt(2 * 0.05 / 9.81))
    # Free flight under constant gravity is exact at any step.
    for _ in range(10):
        state, force = sphere.step(state, t / 10, 0.0, 0.0, 0.0, 0.0)
        assert force.total == 0.0
    assert state.position == pytest.approx(0.0, abs=1e-15)
    assert state.velocity == pytest.approx(impact_speed(0.05), rel=1e-12)
