"""ImpactSystem.fmu, the whole impact as one block: valid, and the three-FMU
co-simulation's results to 1e-9 when an importer steps it at 0.2 ms."""

import numpy as np
from fmpy.validation import validate_fmu

from orchestrator.cosim.observers import MemoryObserver
from orchestrator.cosim.slave import Slave
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict

OUTPUTS = {"contact_force": "contact.contact_force", "energy": "radiator.energy",
           "power": "radiator.power", "impact_displacement": "plate.impact_displacement",
           "pressure[1]": "radiator.pressure[1]"}


def test_impact_system_fmu_is_valid(fmu):
    assert validate_fmu(str(fmu("ImpactSystem"))) == []


def test_impact_system_fmu_equals_the_three_fmu_cosimulation(fmu):
    """The default scenario (5 cm drop at (0.4, 0.35), 1 s), the block stepped at 0.2 ms."""
    scenario = scenario_from_dict({"run": {"figures": False}})
    observer = MemoryObserver(list(OUTPUTS.values()), 2e-4)
    run_scenario(scenario, observers=[observer])
    with Slave(fmu("ImpactSystem"), "impact") as block:
        block.initialize(0.0)
        read = block.handle(list(OUTPUTS))
        rows = [read.get().copy()]
        for n in range(5000):
            block.do_step(n * 2e-4, 2e-4)
            rows.append(read.get().copy())
    ours, theirs = np.array(rows), observer.values
    assert ours.shape == theirs.shape
    assert theirs[:, 0].max() > 1000.0 and theirs[-1, 1] > 0.0  # an impact and its sound
    for column, name in enumerate(OUTPUTS):
        scale = np.abs(theirs[:, column]).max()
        # issue 7's bound; measured 1.8e-12 (displacement) to 1.5e-11 (energy)
        assert np.max(np.abs(ours[:, column] - theirs[:, column])) < 1e-9 * scale, name
