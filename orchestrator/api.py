"""The Python API for scripts: load a scenario or a system, run a scenario, read arrays.

::

    from orchestrator import api

    result = api.run("scenarios/impact_position_1.toml", folder="runs/p1")
    t = result.contact.time                             # s: 1 us in contact, 0.2 ms elsewhere
    force = result.contact["contact.contact_force"]     # N (also hertz_force, viscous_force)
    ta = result.acoustics.time                          # s, every [run] output_interval
    power = result.acoustics["radiator.power"]          # W
    pressure = result.acoustics["radiator.pressure[1]"]  # Pa, per [run] receivers
    result.summary["peak_contact_force_n"]              # headline figures, SI units
    result.contact.names                                # every recorded column

``result.contact.values`` is the whole (n, m) array, columns in ``names`` order.
``load`` of an .ssp/.ssd gives the :class:`System` (for an FMI tool or a fixed-step
master); ``run`` takes a scenario.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from orchestrator.cosim.outputs import writing
from orchestrator.cosim.ssp import System, read_system
from orchestrator.impact.result import CONTACT_VARIABLES, RunResult, acoustic_variables
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import Scenario, ScenarioError, load_scenario

__all__ = ["CONTACT_VARIABLES", "RunResult", "Scenario", "ScenarioError", "System",
           "acoustic_variables", "load", "run"]

SYSTEM_SUFFIXES = (".ssp", ".ssd")


def load(path: str | Path) -> Scenario | System:
    """A scenario (.toml), or a system (.ssp archive or .ssd file)."""
    path = Path(path)
    if path.suffix.lower() in SYSTEM_SUFFIXES:
        return read_system(path)
    return load_scenario(path)


def run(scenario: Scenario | str | Path, folder: str | Path | None = None,
        progress: bool = False, overwrite: bool = False) -> RunResult:
    """Run a scenario (or the scenario file at a path); with ``folder`` write the
    results there, whole or not at all (``cosim.outputs.writing``; an existing result is
    replaced only with ``overwrite``): CSV, MAT, summary.json, scenario.toml (replays the
    run) and figures."""
    if not isinstance(scenario, Scenario):
        if Path(scenario).suffix.lower() in SYSTEM_SUFFIXES:
            raise ScenarioError(f"{scenario}: run takes a scenario (.toml); a system "
                                f"(.ssp/.ssd) runs in an FMI tool or a fixed-step master")
        scenario = load_scenario(scenario)
    if folder is None:
        return run_scenario(scenario, None, progress)
    with writing(folder, overwrite) as partial:
        result = run_scenario(scenario, partial, progress)
    final = Path(os.path.realpath(folder))
    return dataclasses.replace(result, folder=final,
                               files=[final / path.name for path in result.files])
