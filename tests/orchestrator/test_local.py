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
