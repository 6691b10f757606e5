"""The impact system: SphereContact, ModalPlate and AcousticRadiator, connected.

Components are named ``contact``, ``plate`` and ``radiator``. The contact and the
plate are coupled both ways (the plate's prediction of its contact point for the
coming step, the contact force at the step's end); the plate's acoustic modes feed
the radiator. A scenario with a [sphere_radiator] table adds the SphereRadiator FMU,
the sphere's acceleration noise, fed the contact force. One with a [controller] table
adds the LmsController FMU: its active forces drive the plate at its control points, it
sees the impact count, and with a path file (required to adapt) the pressures of every
receiver. The system is also what ``impactnoise export-ssp`` writes as SSP.
``scenario_manipulators`` turns a scenario's events, input files and stop conditions
into manipulators of that system.
"""

from __future__ import annotations

from pathlib import Path

from fmus.build import ensure_fmus
from fmus.modal_plate import ACOUSTIC_MODE_SLOTS, ACTIVE_FORCES, FORCE_INPUTS
from orchestrator.cosim.manipulators import InputSeries, TimeEvents
from orchestrator.cosim.protocols import Manipulator
from orchestrator.cosim.ssp import Component, Connection, System

from .multirate import PLATE_INPUTS, PREDICTION
from .scenario import MODELS, Scenario, ScenarioError, input_file_error
from .stops import StopConditions


def impact_connections(receivers: int = 0, forces: int = 1) -> list[Connection]:
    """Every connection of the impact system; ``receivers`` pressures feed the controller,
    whose first ``forces`` active forces drive the plate's."""
    connections = [Connection("plate", out, "contact", into)
                   for out, into in zip(PREDICTION, PLATE_INPUTS, strict=True)]
    connections.append(Connection("contact", "contact_force", "plate", "contact_force"))
    connections.append(Connection("contact", "contact_force", "sphere_radiator", "contact_force"))
    for name in ("modal_displacement", "modal_velocity"):
        connections += [Connection("plate", f"{name}[{k}]", "radiator", f"{name}[{k}]")
                        for k in range(1, ACOUSTIC_MODE_SLOTS + 1)]
    connections += [Connection("controller", force, "plate", force)
                    for force in ACTIVE_FORCES[:forces]]
    connections.append(Connection("contact", "impact_count", "controller", "impact_count"))
    connections += [Connection("radiator", f"pressure[{r}]", "controller", f"pressure[{r}]")
                    for r in range(1, receivers + 1)]
    return connections


def impact_system(scenario: Scenario, fmus: dict[str, Path] | None = None,
                  base_step: float | None = None,
                  components: tuple[str, ...] | None = None) -> System:
    """The system of a scenario, of the named ``components`` (the scenario's by default).

    The FMUs are those of ``fmus`` (model: path), else the project's of the scenario's
    [run] fmi_version. ``base_step`` (s) is for a fixed-step master: the plate predicts
    for that step and the radiator gets the macro step as its step size hint.
    """
    fmus = ensure_fmus(fmi_version=scenario.run["fmi_version"]) if fmus is None else fmus
    components = scenario.components if components is None else components
    chosen = []
    for name in components:
        model = MODELS[name]
        parameters = dict(scenario.parameters[name])
        hint = None
        if base_step is not None and name == "plate":
            parameters["prediction_step"] = base_step
        if base_step is not None and name in ("radiator", "controller"):
            hint = scenario.run["macro_step"]
        chosen.append(Component(name, fmus[model], parameters, hint))
    controller = scenario.parameters.get("controller", {})
    heard = (int(scenario.parameters["radiator"]["receiver_count"])
             if controller.get("path_file") else 0)  # the controller hears the receivers
    forces = int(scenario.parameters["plate"]["control_count"])
    connections = [c for c in impact_connections(heard, forces)
                   if c.start_component in components and c.end_component in components]
    return System(scenario.name, chosen, connections,
                  base_step_size=base_step or scenario.run["macro_step"],
                  stop_time=scenario.run["stop_time"])


def scenario_manipulators(scenario: Scenario, system: System) -> list[Manipulator]:
    """The [[input]] files, [[event]] tables and [stop] conditions of ``scenario`` as
    manipulators of its ``system``; ScenarioError if one drives a connected input."""
    where = f"{scenario.source}: " if scenario.source else ""
    plate = scenario.parameters["plate"]
    ahead = () if plate["forces_at_step_start"] else [f"plate.{f}" for f in FORCE_INPUTS]
    manipulators: list[Manipulator] = []
    for number, table in enumerate(scenario.inputs, start=1):
        try:
            manipulators.append(InputSeries(table["file"], system, table["interpolation"], ahead))
        except ValueError as error:
            raise input_file_error(f"{where}[[input]] {number}", table["file"], error) from None
    drivers = {(c.end_component, c.end_variable): c for c in system.connections}
    for number, (_, values) in enumerate(scenario.events, start=1):
        for name in values:
            component, _, variable = name.partition(".")
            driver = drivers.get((component, variable))
            if driver is not None:
                raise ScenarioError(f"{where}[[event]] {number}: {name} is set from "
                                    f"{driver.start_component}.{driver.start_variable} at "
                                    f"every step; an event cannot set it")
    if scenario.events:
        manipulators.append(TimeEvents(scenario.events, ahead))
    if scenario.stop:
        manipulators.append(StopConditions(**scenario.stop))
    return manipulators
