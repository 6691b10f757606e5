"""The FMUs through fmpy: physics against the monolithic reference, state, bad input."""

import math

import numpy as np
import pytest

from fmus.physics.impact import ImpactSetup, simulate_contact, summarize_contact
from fmus.physics.materials import impact_speed
from orchestrator.cosim.errors import SimulationError

COUPLING = ("contact_free_displacement", "contact_free_velocity", "contact_compliance",
            "contact_velocity_compliance")
CONTACT_INPUTS = ("plate_free_displacement", "plate_free_velocity", "plate_compliance",
                  "plate_velocity_compliance")


def step_contact_and_plate(contact, plate, h, steps):
    """Gauss-Seidel at a fixed step: the contact solves its step implicitly through the
    plate's prediction, then the plate takes the contact force at the step's end."""
    plate.set("prediction_step", h)
    prediction, inputs = plate.handle(COUPLING), contact.handle(CONTACT_INPUTS)
    observed = contact.handle(["contact_force", "indentation", "sphere_velocity"])
    force_in = plate.handle(["contact_force"])
    rows = np.zeros((steps + 1, 4))
    rows[0, 1:] = observed.get()
    for i in range(1, steps + 1):
        inputs.set(prediction.get())
        contact.do_step((i - 1) * h, h)
        rows[i, 1:] = observed.get()
        force_in.set(rows[i, 1:2])
        plate.do_step((i - 1) * h, h)
        rows[i, 0] = i * h
    return rows


def test_contact_and_plate_fmus_reproduce_the_monolithic_reference(open_slave):
    setup = ImpactSetup()
    contact = open_slave("SphereContact", drop_height=0.0,
                         initial_velocity=impact_speed(setup.drop_height))
    plate = open_slave("ModalPlate")
    assert plate.get("mode_count") == 5748
    rows = step_contact_and_plate(contact, plate, 1e-6, 700)
    cosim = summarize_contact(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3])
    ref = simulate_contact(setup, 700e-6)
    mono = summarize_contact(ref.time, ref.force, ref.indentation, ref.sphere_velocity)
    # Same discretisation on both sides: the agreement is to round-off, measured 0, 0 and
    # 2.2e-16 on the figures (issue 2's acceptance bounds: 0.2 %, 0.5 %, 0.5 %) and
    # 4.5e-13 N on the force (2.7e-16 of its peak).
    assert cosim.peak_force == pytest.approx(mono.peak_force, rel=1e-13)
    assert cosim.duration == pytest.approx(mono.duration, rel=1e-13)
    assert cosim.rebound_velocity == pytest.approx(mono.rebound_velocity, rel=1e-13)
    np.testing.assert_allclose(rows[:, 1], ref.force, rtol=0.0, atol=1.5e-12)


def test_sphere_fmu_on_a_rigid_plate_matches_hertz(open_slave):
    contact = open_slave("SphereContact", drop_height=0.0, initial_velocity=impact_speed(0.05),
                         contact_damping=0.0)
    force = contact.handle(["contact_force", "indentation", "sphere_velocity"])
    rows = [[0.0, *force.get()]]
    for i in range(600):  # plate inputs stay 0: a rigid, immovable plate
        contact.do_step(i * 1e-6, 1e-6)
        rows.append([(i + 1) * 1e-6, *force.get()])
    t, f, d, v = np.array(rows).T
    r = summarize_contact(t, f, d, v)
    # the library's figures (tests/physics/test_contact.py: Hertz leaves out gravity)
    assert r.duration == pytest.approx(441.7e-6, rel=1.5e-3)  # measured +4.8e-4
    assert r.peak_force == pytest.approx(2156.5, rel=5e-3)  # measured +1.8e-3
    assert r.peak_indentation == pytest.approx(148.6e-6, rel=4e-3)  # measured +1.4e-3
    assert r.rebound_velocity == pytest.approx(r.impact_velocity, rel=1e-6)  # measured 3.4e-7
    assert contact.get("caught") and contact.get("impact_count") == 1


def test_free_flight_predicts_the_first_contact(open_slave):
    contact = open_slave("SphereContact", drop_height=0.05)
    assert contact.get("time_to_contact") == pytest.approx(math.sqrt(2 * 0.05 / 9.81))
    assert contact.get("sphere_position") == -0.05 and not contact.get("in_contact")


def test_plate_fmu_frequencies_and_mode_counts(open_slave):
    plate = open_slave("ModalPlate")
    assert plate.get("acoustic_mode_count") == 24
    f = [plate.get(f"acoustic_mode_frequency[{k}]") for k in range(1, 7)]
    assert f == pytest.approx([135.84, 312.54, 366.64, 543.34, 607.05, 751.30],
                              abs=0.01)  # measured 4.2e-3 Hz


def test_plate_fmu_mixes_step_sizes_exactly(open_slave):
    """A force pulse then free vibration: 0.2 ms steps give the 1 us result exactly."""
    fine, coarse = open_slave("ModalPlate", name="fine"), open_slave("ModalPlate", name="coarse")
    for plate in (fine, coarse):
        plate.set("contact_force", 100.0)
        plate.do_step(0.0, 1e-6)
        plate.set("contact_force", 0.0)
        plate.do_step(1e-6, 1e-6)
    t = 2e-6
    for _ in range(200):
        fine.do_step(t, 1e-6)
        t += 1e-6
    coarse.do_step(2e-6, 2e-4)
    names = ["impact_displacement", "control_velocity"] + [
        f"modal_acceleration[{k}]" for k in range(1, 25)]
    a, b = fine.handle(names).get(), coarse.handle(names).get()
    np.testing.assert_allclose(a, b, rtol=2e-13, atol=0.0)  # measured 5.4e-14


@pytest.mark.parametrize("model, inputs", [
    ("SphereContact", {"plate_compliance": 1e-9}),
    ("ModalPlate", {"contact_force": 50.0, "active_force": -20.0}),
])
def test_state_restore_gives_bit_identical_steps(open_slave, model, inputs):
    slave = open_slave(model, drop_height=1e-6, initial_velocity=0.5,  # a 0.2 ms contact step
                       max_contact_step=1e-3) if model == "SphereContact" else open_slave(model)
    outputs = [v.name for v in slave.model_description.modelVariables
               if v.causality == "output" and v.type == "Real"]
    read = slave.handle(outputs)
    slave.set_values(inputs)
    t = 0.0
    for _ in range(5):
        slave.do_step(t, 1e-6)
        t += 1e-6
    state = slave.get_state()

    def run(start):
        series, time = [], start
        for h in (1e-6, 1e-6, 2e-4, 1e-6):
            slave.do_step(time, h)
            time += h
            series.append(read.get().copy())
        return np.array(series)

    first = run(t)
    slave.set_state(state)
    second = run(t)
    slave.free_state(state)
    assert np.any(first != 0.0)
    np.testing.assert_array_equal(first, second)


BAD_PARAMETERS = [
    ("SphereContact", "sphere_radius", 0.0),
    ("SphereContact", "sphere_density", -7800.0),
    ("SphereContact", "sphere_youngs_modulus", math.nan),
    ("SphereContact", "contact_damping", -1.0),
    ("SphereContact", "hht_alpha", 0.2),
    ("ModalPlate", "thickness", 0.0),
    ("ModalPlate", "length_x", -0.8),
    ("ModalPlate", "youngs_modulus", math.nan),
    ("ModalPlate", "density", 0.0),
    ("ModalPlate", "impact_x", 0.9),
    ("ModalPlate", "control_y", 0.75),
]


@pytest.mark.parametrize("model, name, value", BAD_PARAMETERS)
def test_bad_parameters_return_fmi2error_naming_the_parameter(open_slave, model, name, value):
    slave = open_slave(model, initialize=False, **{name: value})
    with pytest.raises(SimulationError) as info:
        slave.initialize(0.0)
    assert info.value.status == 3  # fmi2Error, not fmi2Fatal
    assert name in str(info.value)


@pytest.mark.parametrize("model", ["SphereContact", "ModalPlate"])
@pytest.mark.parametrize("h", [0.0, -1e-6, math.nan])
def test_bad_step_size_returns_fmi2error(open_slave, model, h):
    slave = open_slave(model)
    with pytest.raises(SimulationError) as info:
        slave.do_step(0.0, h)
    assert info.value.status == 3
    assert "step size" in str(info.value)


def test_caught_sphere_rises_to_its_apex(open_slave):
    """After its one impact (c = 0, rigid plate) the sphere rises to v^2/(2 g) and stays."""
    v0 = impact_speed(0.05)
    contact = open_slave("SphereContact", drop_height=0.0, initial_velocity=v0,
                         contact_damping=0.0)
    t = 0.0
    for _ in range(600):
        contact.do_step(t, 1e-6)
        t += 1e-6
    assert contact.get("caught")
    for _ in range(700):  # 0.14 s: past the apex at 0.1 s
        contact.do_step(t, 2e-4)
        t += 2e-4
    assert contact.get("sphere_velocity") == 0.0
    assert contact.get("sphere_position") == pytest.approx(-v0**2 / (2 * 9.81),
                                                         rel=1e-6)  # measured 2.8e-7
    assert contact.get("contact_force") == 0.0 and contact.get("indentation") < -0.04


def test_error_shim_finds_its_flag_in_a_path_with_spaces(fmu, tmp_path, monkeypatch):
    import tempfile

    from orchestrator.cosim.slave import Slave

    folder = tmp_path / "with space"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    with Slave(fmu("ModalPlate"), "plate") as slave:
        assert " " in str(slave._tmpdir)
        slave.set("thickness", 0.0)
        with pytest.raises(SimulationError) as info:
            slave.initialize(0.0)
    assert info.value.status == 3


def test_plate_fmu_mode_decays_at_eta_omega_over_two(open_slave):
    """The FMU's code, not the library's: the (1, 1) mode alone (modes below 200 Hz), set
    ringing by a 1 us force, is sampled a whole number of damped periods apart; the ratio
    is exp(-delta t) with delta = eta omega / 2 from the plate's constants."""
    plate = open_slave("ModalPlate", mode_frequency_limit=200.0, acoustic_frequency_limit=200.0)
    eta, a, b, h = (plate.get(n) for n in ("loss_factor", "length_x", "length_y", "thickness"))
    e, nu, rho = (plate.get(n) for n in ("youngs_modulus", "poisson_ratio", "density"))
    omega = math.sqrt(e * h**3 / (12 * (1 - nu**2)) / (rho * h)) * ((math.pi / a) ** 2
                                                                   + (math.pi / b) ** 2)
    delta = eta * omega / 2
    period = 2 * math.pi / math.sqrt(omega**2 - delta**2)
    plate.set("contact_force", 100.0)
    plate.do_step(0.0, 1e-6)
    plate.set("contact_force", 0.0)
    plate.do_step(1e-6, 1e-6)
    t, samples = 2e-6, []
    for _ in range(60):
        samples.append(plate.get("impact_displacement"))
        plate.do_step(t, period)
        t += period
    ratio = np.array(samples[1:]) / np.array(samples[:-1])
    assert ratio == pytest.approx(math.exp(-delta * period), rel=1e-12)  # measured 2.9e-13
    assert samples[-1] / samples[0] == pytest.approx(math.exp(-delta * 59 * period),
                                                     rel=5e-11)  # measured 1.7e-11
