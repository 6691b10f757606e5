"""The project's models run in this process without FMI: the same slave classes the FMUs
carry (``fmus/``), called directly, behind the orchestrator's ``Slave`` interface.

A run over local slaves steps exactly the same physics objects through exactly the
same master algorithm as the co-simulation, with no FMU loading, no C layer and no
value conversion: it is the yardstick for what the co-simulation costs beyond its
physics (``benchmarks/bench_impact_run.py``), and must give the same numbers to
round-off (``tests/orchestrator/test_local.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .errors import ModelError, SimulationError
from .slave import CachedHandle, ChangeCount, VariableLookup

_GET = {"Real": "get_real", "Integer": "get_integer", "Boolean": "get_boolean",
        "String": "get_string"}
_SET = {"Real": "set_real", "Integer": "set_integer", "Boolean": "set_boolean",
        "String": "set_string"}
_DTYPE = {"Real": float, "Integer": np.int32, "Boolean": np.int32}


@dataclass(frozen=True)
class Variable:
    """What the master reads of a model variable (fmpy's ScalarVariable's names)."""

    name: str
    valueReference: int  # fmpy's spelling, read by the master
    type: str
    causality: str
    variability: str
    description: str


class LocalHandle(CachedHandle):
    """A fixed list of variables of one type, read and written as one call."""

    slave: LocalSlave

    def __init__(self, slave: LocalSlave, names: Sequence[str]) -> None:
        super().__init__(slave, names)
        self.type = slave.variable(self.names[0]).type
        if self.type not in _DTYPE:
            raise ModelError(f"{slave.instance_name}.{self.names[0]}: type {self.type} not "
                             f"supported")
        self._refs = [slave.variable(name, self.type).valueReference for name in self.names]
        self.values = np.zeros(len(self.names), dtype=_DTYPE[self.type])
        self._get = getattr(slave.model, _GET[self.type])
        self._set = getattr(slave.model, _SET[self.type])

    def __len__(self) -> int:
        return len(self.names)

    def read(self) -> np.ndarray:
        self.values[:] = self.slave.guarded("get", lambda: self._get(self._refs))
        return self.values

    def write(self) -> None:
        data = self.values.tolist()
        self.slave.guarded("set", lambda: self._set(self._refs, data))


class Model(Protocol):
    """What a local slave needs of a pythonfmu slave (``fmus.fmi_slave.PhysicsSlave``):
    pythonfmu's ``Fmi2Slave`` methods, a latched failure flag, the log and whether an
    output depends on inputs."""

    vars: dict[int, Any]
    failed: bool
    started: bool
    log_queue: list

    def depends_on(self, name: str) -> bool: ...

    def setup_experiment(self, start_time: float, stop_time: float | None,
                         tolerance: float | None) -> None: ...

    def enter_initialization_mode(self) -> None: ...

    def exit_initialization_mode(self) -> bool: ...

    def do_step(self, current_time: float, step_size: float) -> bool: ...

    def terminate(self) -> bool: ...

    def _get_fmu_state(self) -> dict: ...

    def _set_fmu_state(self, state: dict) -> None: ...


class LocalSlave(VariableLookup, ChangeCount):
    """One model instance of ``model_class`` (a pythonfmu slave class) behind the
    ``protocols.Slave`` methods."""

    def __init__(self, model_class: Callable[..., Model], instance_name: str) -> None:
        self.instance_name = instance_name
        self.model = model_class(instance_name=instance_name, resources=None)
        self.time: float | None = None
        self._terminated = False
        self.variables = {  # FMI's defaults where a declaration leaves them out
            v.name: Variable(v.name, v.value_reference, type(v).__name__,
                             v.causality.name if v.causality else "local",
                             v.variability.name if v.variability else "continuous",
                             v.description or "")
            for v in self.model.vars.values()}
        self.input_free = frozenset(  # as the FMU's model structure declares them
            name for name, v in self.variables.items()
            if v.causality == "output" and not self.model.depends_on(name))

    def handle(self, names: Sequence[str]) -> LocalHandle:
        return LocalHandle(self, names)

    def guarded(self, call: str, thunk: Callable[..., Any]) -> Any:
        """Run a model call; a raised error or a latched failure becomes SimulationError."""
        try:
            result = thunk()
        except Exception as error:  # reported as an FMU would
            raise SimulationError(self.instance_name, call, self.time, 3,
                                  self._messages() + [str(error)]) from error
        if self.model.failed:
            raise SimulationError(self.instance_name, call, self.time, 3, self._messages())
        return result

    def _messages(self) -> list[str]:
        return [str(message) for message in self.model.log_queue[-5:]]

    def set_values(self, values: Mapping[str, float | int | bool | str]) -> None:
        self.changed()
        for name, value in values.items():
            var = self.variable(name)
            self.guarded("set", lambda var=var, value=value: getattr(
                self.model, _SET[var.type])([var.valueReference], [value]))

    def set(self, name: str, value: float | int | bool | str) -> None:
        self.set_values({name: value})

    def get_values(self, names: Sequence[str]) -> dict[str, float | int | bool | str]:
        out = {}
        for name in names:
            var = self.variable(name)
            out[name] = self.guarded("get", lambda var=var: getattr(
                self.model, _GET[var.type])([var.valueReference]))[0]
        return out

    def get(self, name: str) -> float | int | bool | str:
        return self.get_values([name])[name]

    def setup_experiment(self, start_time: float = 0.0, stop_time: float | None = None) -> None:
        self.time = start_time
        self.changed()
        self.model.setup_experiment(start_time, stop_time, None)

    def enter_initialization_mode(self) -> None:
        self.changed()
        self.model.enter_initialization_mode()

    def exit_initialization_mode(self) -> None:
        self.changed()
        self.guarded("fmi2ExitInitializationMode", self.model.exit_initialization_mode)

    def initialize(self, start_time: float = 0.0, stop_time: float | None = None) -> None:
        self.setup_experiment(start_time, stop_time)
        self.enter_initialization_mode()
        self.exit_initialization_mode()

    def do_step(self, t: float, h: float, may_roll_back: bool = False) -> None:
        self.time = t
        self.changed(inputs=False)
        if not self.model.do_step(t, h):
            raise SimulationError(self.instance_name, "fmi2DoStep", t, 3, self._messages())
        self.time = t + h

    def get_state(self) -> dict:
        return self.model._get_fmu_state()

    def set_state(self, state: dict) -> None:
        self.changed()
        self.model._set_fmu_state(state)

    def free_state(self, state: dict) -> None:
        """Nothing to free: a local state is a Python object."""

    def close(self) -> None:
        """Terminate the model once (it writes its records); nothing else to release."""
        if self.model.started and not self._terminated:
            self._terminated = True
            self.guarded("fmi2Terminate", self.model.terminate)
