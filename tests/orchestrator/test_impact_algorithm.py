"""The impact algorithm against the monolithic reference, and the SSP in libcosim."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.physics.impact import ImpactSetup, simulate_contact, summarize_contact
from fmus.physics.materials import impact_speed
from orchestrator.cosim.algorithms import FixedStepAlgorithm, SystemInstance
from orchestrator.cosim.interop import run_in_libcosim
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.cosim.ssp import write_ssp
from orchestrator.impact.in_process import local_slave
from orchestrator.impact.multirate import ImpactAlgorithm
from orchestrator.impact.result import CONTACT_VARIABLES
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.impact.system import impact_system


def first_contact(observer: MemoryObserver):
    return summarize_contact(observer.time, observer["contact.contact_force"],
                             observer["contact.indentation"], observer["contact.sphere_velocity"])


def run_pair(contact: dict, stop_time: float, **algorithm) -> tuple:
    """Contact and plate alone under the impact algorithm; (summary, algorithm)."""
    scenario = scenario_from_dict({"contact": contact})
    observer = MemoryObserver(CONTACT_VARIABLES)
    impact = ImpactAlgorithm(**algorithm)
    impact.run(impact_system(scenario, components=("contact", "plate")), stop_time, [observer])
    return first_contact(observer), impact


@pytest.fixture(scope="module")
def reference():
    """The monolithic solver from first touch, 5,748 modes, c = 12 N s/m."""
    history = simulate_contact(ImpactSetup(), 1e-3)
    return summarize_contact(history.time, history.force, history.indentation,
                             history.sphere_velocity)


def test_multirate_cosimulation_matches_the_monolithic_reference(reference):
    """Measured: peak force -3.5e-5, duration +4.6e-5, rebound -3.2e-5, the touch falling
    on the 1 us grid (the reference starts at the exact touch)."""
    ours, impact = run_pair({"drop_height": 0.05}, 0.1025)
    assert ours.peak_force == pytest.approx(reference.peak_force, rel=1.2e-4)
    assert ours.duration == pytest.approx(reference.duration, rel=1.5e-4)
    assert ours.rebound_velocity == pytest.approx(reference.rebound_velocity, rel=1e-4)
    assert ours.impact_velocity == pytest.approx(impact_speed(0.05), rel=2.5e-5)  # 7.5e-6
    # coarse steps in free flight, fine ones only around the contact
    assert impact.counts.coarse > 490 and impact.counts.fine <= 4


def test_a_contact_anywhere_inside_a_macro_step_is_caught():
    """Start heights that move the first touch across one 0.2 ms macro step, at one
    impact speed (no gravity, so the speed does not change with the height)."""
    v0 = impact_speed(0.05)
    peaks = []
    for k in range(20):
        touch = 0.02 + k * 1.013e-5 + 3.7e-7  # across the macro step and the 1 us step
        ours, impact = run_pair({"drop_height": v0 * touch, "initial_velocity": v0,
                                 "gravity": 0.0}, touch + 6e-4)
        peaks.append(ours.peak_force)
        assert impact.counts.rollbacks == 0
    peaks = np.array(peaks)
    assert (peaks.max() - peaks.min()) / peaks.mean() < 1.5e-4  # measured 4.5e-5


def test_rollback_alone_catches_the_contact(reference):
    """Without the free-flight prediction, the coarse step that lands in contact is
    rolled back by FMU state and redone at 1 us: the same contact."""
    predicted, _ = run_pair({"drop_height": 0.05}, 0.1025)
    rolled, impact = run_pair({"drop_height": 0.05}, 0.1025, predict=False,
                              lookahead=math.inf)
    assert impact.counts.rollbacks == 1
    assert rolled.peak_force == pytest.approx(predicted.peak_force, rel=1e-12)
    assert rolled.duration == pytest.approx(predicted.duration, rel=1e-12)


def test_the_steps_are_the_macro_and_fine_steps_to_the_bit(monkeypatch):
    """Communication points are t0 + n H, but the step sizes passed are H and h exactly,
    not end - time (which varies in its last bits along a run): per-step-size work in
    the slaves (the plate's step and prediction) is kept, not redone."""
    from fmus.modal_plate import ModalPlate

    sizes = []
    advance = ModalPlate.advance
    monkeypatch.setattr(ModalPlate, "advance",
                        lambda self, time, step: (sizes.append(step), advance(self, time, step)))
    scenario = scenario_from_dict({"contact": {"drop_height": 0.05}})
    system = SystemInstance(impact_system(scenario, components=("contact", "plate")),
                            local_slave)
    impact = ImpactAlgorithm()
    impact.run(system, 0.1026, [])  # 513 macro steps
    assert set(sizes) == {2e-4, 1e-6}
    assert sizes.count(1e-6) == impact.counts.sub_steps > 0


def radiated_energies(scenario, in_process_fine: bool = False) -> list[float]:
    """Radiated energy (J) under the multi-rate algorithm and with contact and plate at a
    fixed 1 us throughout (``in_process_fine``: that run on the same models without FMI,
    bit-identical to the FMUs (test_local) and without their per-call cost)."""
    energies = []
    for always_fine in (False, True):
        observer = MemoryObserver(["radiator.energy"], scenario.run["macro_step"])
        system = impact_system(scenario)
        if always_fine and in_process_fine:
            system = SystemInstance(system, local_slave)
        ImpactAlgorithm(always_fine=always_fine).run(system, scenario.run["stop_time"],
                                                     [observer])
        energies.append(observer["radiator.energy"][-1])
    return energies


def test_radiated_energy_equals_the_fixed_fine_run():
    """A short record (the sphere starts just above the plate): the same energy to
    round-off (measured 1.3e-12), the coarse steps being exact."""
    scenario = scenario_from_dict({"contact": {"drop_height": 1e-4, "initial_velocity": 0.99},
                                   "run": {"stop_time": 0.045}})
    multirate, fine = radiated_energies(scenario)
    assert multirate > 0
    assert multirate == pytest.approx(fine, rel=4e-12)


@pytest.mark.slow  # a million fine steps; the short record above checks the same at 4.5e-2 s
def test_radiated_energy_of_the_default_impact_equals_the_fixed_fine_run():
    """The default impact, dropped from 5 cm, over its 1 s record: 0.1 s of free fall and
    0.9 s of ringing in 5,000 macro steps give the energy of a million 1 us steps to
    round-off (measured 2.1e-11)."""
    multirate, fine = radiated_energies(scenario_from_dict({}), in_process_fine=True)
    assert multirate == pytest.approx(0.009451, rel=1e-4)  # the README's figure
    assert multirate == pytest.approx(fine, rel=6e-11)


def compare_with_libcosim(tmp_path, stop: float, names: list[str],
                          radiator: dict | None = None) -> MemoryObserver:
    """Export the impact system as SSP for a fixed 1 us step (radiator every 0.2 ms),
    run it in libcosim and in our Jacobi master; every sample agrees to 1e-9."""
    scenario = scenario_from_dict({"contact": {"drop_height": 2e-5, "initial_velocity": 0.99},
                                   "radiator": radiator or {}})
    system = impact_system(scenario, base_step=1e-6)
    path = write_ssp(system, tmp_path / "impact.ssp")
    theirs = run_in_libcosim(path, stop, 1e-6, names)
    memory = MemoryObserver(names)
    FixedStepAlgorithm(scheme="jacobi").run(system, stop, [memory])
    ours_ns = {round(t * 1e9): row for row, t in enumerate(memory.time)}
    for name in names:
        t_theirs, values = theirs[name]
        assert len(t_theirs) >= 3
        rows = [ours_ns[round(t * 1e9)] for t in t_theirs]
        np.testing.assert_allclose(memory[name][rows], values, rtol=1e-9,
                                   atol=1e-9 * np.abs(values).max())
    return memory


def test_exported_ssp_runs_in_libcosim_like_our_jacobi(tmp_path):
    memory = compare_with_libcosim(tmp_path, 6e-4, [
        "contact.contact_force", "contact.sphere_velocity", "plate.impact_displacement",
        "plate.modal_velocity[1]"])
    assert memory["contact.contact_force"].max() > 1000.0  # a real contact happened


def test_exported_ssp_radiates_in_libcosim_like_our_jacobi(tmp_path):
    """Receivers 1 m away, so that 5 ms is long enough for the sound to reach them."""
    memory = compare_with_libcosim(tmp_path, 0.005, [
        "plate.impact_displacement", "radiator.energy", "radiator.pressure[1]"],
        {"receiver_radius": 1.0, "receiver_count": 8})
    assert memory["radiator.energy"][-1] > 0.0
    assert np.abs(memory["radiator.pressure[1]"]).max() > 0.0


@pytest.mark.parametrize("at_start, tolerance", [(False, None), (True, 1e-4)])
def test_plate_reading_forces_at_step_start_couples_a_jacobi_master_without_lag(
        reference, at_start, tolerance):
    """Our fixed-step Jacobi master at 1 us hands the plate the contact force of the step's
    start. Read as an end-of-step value it lags a step (peak +0.10 %, duration -0.09 %
    measured); with forces_at_step_start the plate extrapolates it over the step, and
    the contact is the monolithic reference's to about 3e-5 (tolerance three times that)."""
    speed = impact_speed(0.05 - 2e-5)  # at touch: the reference's impact speed
    scenario = scenario_from_dict({"contact": {"drop_height": 2e-5, "initial_velocity": speed},
                                   "plate": {"forces_at_step_start": at_start},
                                   "radiator": {"receiver_count": 4}})
    names = ["contact.contact_force", "contact.indentation", "contact.sphere_velocity"]
    memory = MemoryObserver(names)
    FixedStepAlgorithm(1e-6, "jacobi").run(impact_system(scenario, base_step=1e-6), 6e-4,
                                           [memory])
    ours = summarize_contact(memory.time, *(memory[name] for name in names))
    errors = [ours.peak_force / reference.peak_force - 1,
              ours.duration / reference.duration - 1,
              ours.rebound_velocity / reference.rebound_velocity - 1]
    if tolerance is None:
        assert errors[0] > 5e-4  # the lag of end-of-step reading
    else:
        assert max(abs(e) for e in errors) < tolerance


def test_a_slow_input_reaches_the_plate_sample_for_sample(tmp_path):
    """With the controller playing a record (the active force new at every macro step),
    the plate gets the record, sample for sample, through coarse macro steps."""
    from orchestrator.impact.run import run_scenario

    n = 100
    record = 30.0 * np.sin(np.arange(n))  # N, every 0.2 ms
    np.save(tmp_path / "record.npy", record)
    scenario = scenario_from_dict({
        "run": {"stop_time": n * 2e-4, "figures": False},
        "contact": {"drop_height": 0.01}, "radiator": {"receiver_count": 3},
        "controller": {"mode": 0, "record_file": str(tmp_path / "record.npy"),
                       "period": n * 2e-4}})
    force = MemoryObserver(["plate.active_force"], 2e-4)
    impact = ImpactAlgorithm()
    run_scenario(scenario, algorithm=impact, in_process=True, observers=[force])
    assert impact.counts.coarse == n
    np.testing.assert_array_equal(force["plate.active_force"], [*record, 0.0])
