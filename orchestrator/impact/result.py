"""What a run records and produces: its variables, its files and its result."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from orchestrator.cosim.observers import MemoryObserver

from .scenario import Scenario

CONTACT_VARIABLES = ("contact.contact_force", "contact.hertz_force", "contact.viscous_force",
                     "contact.indentation", "contact.sphere_position", "contact.sphere_velocity",
                     "plate.impact_displacement", "plate.impact_velocity")
SERIES_FILES = ("contact.csv", "contact.mat", "acoustics.csv", "acoustics.mat")
CONTROLLER_VARIABLES = ("controller.active_force", "controller.iteration",
                        "controller.period_energy", "controller.period_index")


@dataclass
class RunResult:
    """What a run produced: the two recorded series and the headline figures."""

    scenario: Scenario
    contact: MemoryObserver
    acoustics: MemoryObserver
    summary: dict
    folder: Path | None = None
    files: list[Path] = field(default_factory=list)


def acoustic_variables(scenario: Scenario) -> tuple[str, ...]:
    pressures = tuple(f"radiator.pressure[{r}]" for r in scenario.run["receivers"])
    sphere = ("sphere_radiator.power", "sphere_radiator.energy",
              *(f"sphere_radiator.pressure[{r}]" for r in scenario.run["receivers"])
              ) if "sphere_radiator" in scenario.components else ()
    controller = CONTROLLER_VARIABLES if "controller" in scenario.components else ()
    return ("radiator.power", "radiator.energy", "radiator.power_level",
            "radiator.energy_level", *pressures, *sphere, *controller)


