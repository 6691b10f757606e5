"""ImpactSystem FMU: the whole impact (sphere contact, modal plate, acoustic radiator) as
one block, for a tool that wants it so (Dymola, OpenModelica, Simulink).

Inside, the project's impact algorithm (orchestrator/impact/multirate.py) steps the three
models the other FMUs carry, in process: 1 us through a contact, exact macro steps
otherwise, so the importer may step the block at 0.2 ms or at any step. Parameters are
those of the three FMUs, prefixed with ``contact_``, ``plate_`` or ``radiator_``; the
plate's material and size are given once (``plate_*``) and copied to the contact and
the radiator, as a scenario does. Input: the active force at the control point, read
as its value at the end of each step. The importer's Python needs numpy, scipy, fmpy
and threadpoolctl; loading the master pins the process's BLAS pool to one thread.
"""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
from pythonfmu import DefaultExperiment

# the models' modules, not their classes: one slave class in this module's namespace
from fmus import acoustic_radiator, modal_plate, sphere_contact
from fmus.acoustic_radiator import RECEIVER_SLOTS
from fmus.fmi_slave import POSITIVE, PhysicsSlave, Range
from orchestrator.cosim.algorithms import SystemInstance
from orchestrator.cosim.local import LocalSlave
from orchestrator.impact.multirate import ImpactAlgorithm
from orchestrator.impact.scenario import SHARED
from orchestrator.impact.system import impact_connections

MODELS = {"contact": sphere_contact.SphereContact, "plate": modal_plate.ModalPlate,
          "radiator": acoustic_radiator.AcousticRadiator}
COPIED = {target for targets in SHARED.values() for target in targets}  # set from the plate
OWN = {("radiator", "sample_period")}  # set by the system itself (its macro_step)


class ImpactSystem(PhysicsSlave):
    description = ("A steel sphere dropped on a baffled plate and the sound it radiates: "
                   "contact, modal plate and radiator stepped by the multi-rate impact "
                   "algorithm inside (SI units)")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(0.0, 1.0, 2e-4)
        self._mirrored: dict[str, tuple[str, str]] = {}  # own name -> (component, name)
        for component, model in MODELS.items():
            self._mirror(component, model(instance_name=component, resources=None))
        p = self.parameter
        p("macro_step", 2e-4, "s", "Step of the plate, contact and radiator away from a "
          "contact (the radiator's sample period)", POSITIVE)
        p("fine_step", 1e-6, "s", "Step of contact and plate through a contact", POSITIVE)
        self.input("active_force", 0.0, "N", "Active force on the plate at the control point, "
                   "downward, at step end")
        self._instance: SystemInstance | None = None
        self._algorithm: ImpactAlgorithm | None = None
        self._pressure = np.zeros(RECEIVER_SLOTS)
        o = self.output
        o("contact_force", "N", "Contact force of the sphere on the plate",
          lambda: self._read("contact", "contact_force"))
        o("impact_displacement", "m", "Plate deflection at the impact point, downward",
          lambda: self._read("plate", "impact_displacement"))
        o("control_displacement", "m", "Plate deflection at the control point, downward",
          lambda: self._read("plate", "control_displacement"))
        o("power", "W", "Instantaneous radiated power", lambda: self._read("radiator", "power"))
        o("energy", "J", "Radiated energy since the start",
          lambda: self._read("radiator", "energy"))
        self.output_block("pressure", RECEIVER_SLOTS, "Pa", "Sound pressure at receiver",
                          self._pressures)

    def _mirror(self, component: str, model: PhysicsSlave) -> None:
        """Declare the parameters of one model under ``<component>_<name>``."""
        for var in model.vars.values():
            name = var.name
            if var.causality is None or var.causality.name != "parameter" \
                    or (component, name) in COPIED | OWN:
                continue
            own, start = f"{component}_{name}", getattr(model, name)
            kind = type(var).__name__
            if kind == "Real":
                self.parameter(own, start, model._units.get(name, "1"), var.description,
                               model._ranges.get(name, Range()))
            elif kind == "Integer":
                allowed = model._ranges[name]
                self.integer(own, start, var.description, int(allowed.low), allowed.high)
            elif kind == "Boolean":
                self.flag(own, start, var.description)
            else:
                self.string(own, start, var.description)
            self._mirrored[own] = (component, name)

    def check(self) -> list[str]:
        ratio = self.macro_step / self.fine_step
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            return [f"parameter macro_step = {self.macro_step!r} s must be a whole multiple "
                    f"of fine_step = {self.fine_step!r} s"]
        return []

    def start(self) -> None:
        slaves = {name: LocalSlave(model, name) for name, model in MODELS.items()}
        values: dict[str, dict] = {name: {} for name in MODELS}
        for own, (component, name) in self._mirrored.items():
            values[component][name] = getattr(self, own)
        for (component, name), targets in SHARED.items():
            for target, key in targets:
                if target in values:
                    values[target][key] = values[component][name]
        values["radiator"]["sample_period"] = self.macro_step
        values["plate"]["active_force"] = self.active_force
        for name, slave in slaves.items():
            slave.set_values(values[name])
        connections = [c for c in impact_connections()
                       if c.start_component in MODELS and c.end_component in MODELS]
        self._instance = SystemInstance.of(slaves, connections, "impact")
        self._instance.initialize(self._start_time, None)
        self._algorithm = ImpactAlgorithm(self.macro_step, self.fine_step)
        self._algorithm.setup(self._instance, self._start_time, math.inf)

    def _running(self) -> tuple[SystemInstance, ImpactAlgorithm]:
        """The system and its algorithm, made by ``start``."""
        assert self._instance is not None and self._algorithm is not None, "not started"
        return self._instance, self._algorithm

    def advance(self, time: float, step: float) -> None:
        instance, algorithm = self._running()
        instance.slaves["plate"].set("active_force", self.active_force)
        end = time + step
        algorithm._stop = end  # the last macro step ends at the communication point
        while not algorithm.finished(time, end):
            time = algorithm.step(instance, time)

    def _read(self, component: str, name: str) -> float:
        return float(self._instance.slaves[component].get(name)) if self._instance else 0.0

    def _pressures(self) -> np.ndarray:
        if self._instance is not None:
            model = cast(LocalSlave, self._instance.slaves["radiator"]).model  # made by start
            self._pressure[:] = cast(acoustic_radiator.AcousticRadiator, model).pressures()
        return self._pressure

    def model_state(self) -> dict:
        instance, a = self._running()
        return {"slaves": {name: slave.get_state() for name, slave in instance.slaves.items()},
                "algorithm": (a._n, a._held_start, a._prediction_step, a.counts)}

    def restore_model_state(self, state: dict) -> None:
        instance, a = self._running()
        for name, slave in instance.slaves.items():
            slave.set_state(state["slaves"][name])
        a._n, a._held_start, a._prediction_step, a.counts = state["algorithm"]
