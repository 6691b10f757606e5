"""Periodic drops: the SphereContact FMU releases the sphere again every drop_period."""

import numpy as np
import pytest

from fmus.physics.impact import summarize_contact
from fmus.physics.materials import GRAVITY, impact_speed
from orchestrator.cosim.errors import SimulationError
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.impact.multirate import ImpactAlgorithm
from orchestrator.impact.result import CONTACT_VARIABLES
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.impact.system import impact_system

PERIOD = 0.25  # s
FINE_STEP = 1e-6  # s


def run(drop_period: float, **plate):
    """0.5 s of the impact system, 8 receivers."""
    return run_scenario(scenario_from_dict({
        "run": {"stop_time": 2 * PERIOD, "figures": False},
        "contact": {"drop_period": drop_period}, "plate": plate,
        "radiator": {"receiver_count": 8}}))


@pytest.fixture(scope="module")
def periodic():
    return run(PERIOD)


def onsets(series: MemoryObserver) -> np.ndarray:
    """Sample indices where the contact force becomes positive."""
    force = series["contact.contact_force"]
    return np.flatnonzero((force[1:] > 0.0) & (force[:-1] <= 0.0)) + 1


def touch_time(series: MemoryObserver, i: int) -> float:
    """Time (s) the indentation crosses zero before sample i."""
    t, d = series.time, series["contact.indentation"]
    return t[i - 1] + (t[i] - t[i - 1]) * d[i - 1] / (d[i - 1] - d[i])


def contact_in(series: MemoryObserver, start: float, end: float):
    """Figures of the first contact in start <= t < end (s)."""
    window = (series.time >= start) & (series.time < end)
    return summarize_contact(series.time[window], series["contact.contact_force"][window],
                             series["contact.indentation"][window],
                             series["contact.sphere_velocity"][window])


def test_the_sphere_is_dropped_again_every_period(periodic):
    """The second impact comes one period after the first, earlier by the time the sphere
    needs to cover the plate's residual upward deflection there (4.7 us: 4 samples; the
    interpolated touch times agree with it to 2.5e-11 s). The plate, still ringing,
    lowers the peak force by 1.0e-2 and lengthens the contact by 1.4e-3."""
    c = periodic.contact
    first, second = onsets(c)  # exactly two impacts
    assert periodic.summary["impacts"] == 2
    w = c["plate.impact_displacement"][second - 1]  # m, downward
    v = c["contact.sphere_velocity"][second - 1]
    assert abs(c.time[second] - c.time[first] - (PERIOD + w / v)) <= FINE_STEP
    assert touch_time(c, second) - touch_time(c, first) == pytest.approx(PERIOD + w / v,
                                                                         abs=1e-10)
    a, b = contact_in(c, 0.0, PERIOD), contact_in(c, PERIOD, 2 * PERIOD)
    assert b.impact_velocity == pytest.approx(a.impact_velocity, rel=1e-4)  # measured 4.0e-5
    assert b.peak_force == pytest.approx(a.peak_force, rel=3e-2)
    assert b.duration == pytest.approx(a.duration, rel=4.5e-3)


def test_on_a_quiet_plate_the_second_impact_repeats_the_first():
    """Loss factor 0.5: the plate is at rest again (e^-53) when the sphere is released,
    so the second contact is the first one, a period later, to the round-off of the
    sub-step sizes at t = 0.35 s (measured 3.0e-12 of the peak force)."""
    c = run(PERIOD, loss_factor=0.5).contact
    first, second = onsets(c)
    assert c.time[second] - c.time[first] == pytest.approx(PERIOD, abs=1e-12)
    force = c["contact.contact_force"]
    n = np.argmax(force[first:] == 0.0) + 1
    assert n > 400  # the whole contact, 457 us
    np.testing.assert_allclose(force[second:second + n], force[first:first + n], rtol=0,
                               atol=1e-11 * force.max())


def test_without_a_period_the_sphere_is_dropped_once(periodic):
    """drop_period = 0: one impact, the sphere caught at its apex; until the first
    release the run is that of drop_period = 0.25 s bit for bit."""
    c = run(0.0).contact
    (first,) = onsets(c)
    free = first + np.argmax(c["contact.contact_force"][first:] == 0.0)  # caught here
    x, v = c["contact.sphere_position"][free], c["contact.sphere_velocity"][free]
    assert v < 0.0 and c["contact.sphere_velocity"][-1] == 0.0
    assert c["contact.sphere_position"][-1] == pytest.approx(x - v * v / (2 * GRAVITY),
                                                             rel=2e-14)  # measured 6.2e-15
    n = np.count_nonzero(c.time < PERIOD)
    assert np.count_nonzero(periodic.contact.time < PERIOD) == n
    np.testing.assert_array_equal(c.time[:n], periodic.contact.time[:n])
    for name in CONTACT_VARIABLES:
        np.testing.assert_array_equal(c[name][:n], periodic.contact[name][:n])


def test_a_release_reached_within_a_step_is_fmi2error(open_slave):
    """Steps of 0.02 s cannot release at 0.03 s: the step that passes it fails."""
    contact = open_slave("SphereContact", drop_period=0.03)
    contact.do_step(0.0, 0.02)
    with pytest.raises(SimulationError) as info:
        contact.do_step(0.02, 0.02)
    assert info.value.status == 3  # fmi2Error
    assert "drop_period" in str(info.value) and "0.03" in str(info.value)


def test_a_release_restarts_the_sphere_from_its_initial_state(open_slave):
    """Free flight at steps of 0.01 s, released at 0.03 s: the step after the release
    gives the first step's position and velocity bit for bit."""
    contact = open_slave("SphereContact", drop_period=0.03, initial_velocity=0.2)
    fall = (np.sqrt(0.2**2 + 2 * GRAVITY * 0.05) - 0.2) / GRAVITY  # 0.083 s > the period
    assert contact.get("time_to_contact") == pytest.approx(0.03 + fall, rel=1e-15)  # 0
    read = contact.handle(["sphere_position", "sphere_velocity"])
    t, outputs = 0.0, []
    for _ in range(4):
        contact.do_step(t, 0.01)
        t += 0.01
        outputs.append(read.get().copy())
    assert outputs[2][0] > outputs[0][0]  # it had fallen further before the release
    np.testing.assert_array_equal(outputs[3], outputs[0])
    assert contact.get("time_to_contact") == pytest.approx(0.02 + fall, rel=1e-15)  # 1.1e-16


def test_a_release_while_in_contact_is_fmi2error(open_slave):
    """A rigid plate, the sphere touching at t = 0, released again at 0.2 ms: mid-contact."""
    contact = open_slave("SphereContact", drop_height=0.0, initial_velocity=impact_speed(0.05),
                         drop_period=2e-4)
    t = 0.0
    for _ in range(200):
        contact.do_step(t, FINE_STEP)
        t += FINE_STEP
    assert contact.get("in_contact")
    with pytest.raises(SimulationError) as info:
        contact.do_step(t, FINE_STEP)
    assert info.value.status == 3
    assert "drop_period" in str(info.value) and "touches the plate" in str(info.value)


def test_state_restore_across_a_release_is_bit_identical(open_slave):
    """A rigid plate: impact at t = 0, caught; saved at 0.8 ms; a coarse step to the
    release at 1 ms, then the second impact at 1 us steps, twice from the saved state."""
    contact = open_slave("SphereContact", drop_height=0.0, initial_velocity=impact_speed(0.05),
                         drop_period=1e-3)
    outputs = [v.name for v in contact.model_description.modelVariables
               if v.causality == "output" and v.type == "Real"]
    real, count = contact.handle(outputs), contact.handle(["impact_count"])
    t = 0.0
    for _ in range(800):
        contact.do_step(t, FINE_STEP)
        t += FINE_STEP
    assert contact.get("caught") and count.get()[0] == 1
    state = contact.get_state()

    def rerun():
        series, time = [], t
        for h in (2e-4, *[FINE_STEP] * 100):
            contact.do_step(time, h)
            time += h
            series.append([*real.get(), *count.get()])
        return np.array(series)

    first = rerun()
    contact.set_state(state)
    second = rerun()
    contact.free_state(state)
    assert first[-1, -1] == 2 and first[-1, outputs.index("contact_force")] > 0.0
    np.testing.assert_array_equal(first, second)


def test_the_impact_algorithm_sees_a_release_coming():
    """Released 0.1 mm above the plate (no gravity): time_to_contact counts the release,
    so the algorithm steps finely from it, with no rollback."""
    v0 = impact_speed(0.05)
    scenario = scenario_from_dict({"contact": {
        "drop_height": v0 * 1e-4, "initial_velocity": v0, "gravity": 0.0, "drop_period": 0.01}})
    series = MemoryObserver(CONTACT_VARIABLES)
    impact = ImpactAlgorithm()
    impact.run(impact_system(scenario, components=("contact", "plate")), 0.0106, [series])
    _, second = onsets(series)
    assert 0.01 < series.time[second] < 0.01 + impact.macro_step
    assert impact.counts.rollbacks == 0
