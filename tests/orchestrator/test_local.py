"""The impact run in process (the models the FMUs carry, called without FMI) equals the
co-simulation through the FMUs to the last bit: same physics, same algorithm."""

import numpy as np

from orchestrator.cosim.observers import MemoryObserver
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict

OBSERVED = ["radiator.pressure[1]", "radiator.pressure[7]", "radiator.energy",
            "plate.impact_displacement", "plate.modal_velocity[3]"]


def test_in_process_run_equals_the_cosimulation_bit_for_bit():
    scenario = scenario_from_dict({  # an impact at once, its sound within 60 ms
        "run": {"stop_time": 0.06, "figures": False},
        "contact": {"drop_height": 1e-4, "initial_velocity": 0.99},
        "plate": {"control_x": 0.3, "control_y": 0.15},
        "radiator": {"receiver_count": 8}})
    runs = []
    for in_process in (False, True):
        observer = MemoryObserver(OBSERVED, 2e-4)
        result = run_scenario(scenario, observers=[observer], in_process=in_process)
        runs.append((result, observer))
    (fmi, fmi_observed), (local, local_observed) = runs
    assert fmi.contact["contact.contact_force"].max() > 1000.0
    assert np.array_equal(fmi.contact.values, local.contact.values)
    assert np.array_equal(fmi_observed.values, local_observed.values)
    assert np.abs(fmi_observed["radiator.pressure[1]"]).max() > 0.0
    assert fmi.summary["radiated_energy_j"] == local.summary["radiated_energy_j"] > 0.0


def test_in_process_run_of_two_forces_equals_the_cosimulation_bit_for_bit(tmp_path):
    """Two forces through the impact, played by the controller at two control points."""
    record = np.random.default_rng(2).normal(size=(2, 50)) * 200.0  # N
    np.save(tmp_path / "record.npy", record)
    scenario = scenario_from_dict({
        "run": {"stop_time": 0.03, "figures": False},
        "contact": {"drop_height": 1e-4, "initial_velocity": 0.99},
        "plate": {"control_count": 2, "control_x": 0.3, "control_y": 0.15,
                  "control_x_2": 0.6, "control_y_2": 0.6},
        "radiator": {"receiver_count": 8},
        "controller": {"record_file": str(tmp_path / "record.npy"), "period": 0.01,
                       "periods": 1, "record_start": 2e-4, "first_sample": 0}})
    observed = [*OBSERVED, "plate.active_force_2", "controller.active_force_2"]
    runs = []
    for in_process in (False, True):
        observer = MemoryObserver(observed, 2e-4)
        result = run_scenario(scenario, observers=[observer], in_process=in_process)
        runs.append((result, observer))
    (fmi, fmi_observed), (local, local_observed) = runs
    assert np.array_equal(fmi.contact.values, local.contact.values)
    assert np.array_equal(fmi_observed.values, local_observed.values)
    force = fmi_observed["controller.active_force_2"]  # read at t_m: the force at t_(m+1)
    assert np.array_equal(force[:50], record[1]) and not np.any(force[50:])
    plate = fmi_observed["plate.active_force_2"]  # at t_m (through a contact: its ramp's end)
    assert np.allclose(plate[1:51], record[1], rtol=0.0, atol=1e-15 * np.abs(record).max())
    assert fmi.summary["radiated_energy_j"] == local.summary["radiated_energy_j"] > 0.0
