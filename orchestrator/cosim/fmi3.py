"""FMI 3.0 Co-Simulation FMUs in the master: a slave over fmpy's FMU3Slave.

The master names variables as FMI 2.0 does, one scalar at a time, so an FMI 3.0 FMU is
seen through a scalar view of its model description (``scalar_view``): a scalar keeps
its name, an array variable ``p`` of n elements shows as ``p[1]`` .. ``p[n]`` (a matrix
as ``p[i,j]``, row-major), and the types take their FMI 2.0 names (Float64: Real, Int32:
Integer, Int64 and Enumeration: Enumeration; Boolean, String). Other types (Float32,
the smaller and unsigned integers, Binary, Clock) are left out of the view. A handle
reads or writes all the arrays it touches in one fmi3Get*/fmi3Set* call, every element
of an array at once (``nValues``), and picks its elements out of that.

What differs from FMI 2.0 (``orchestrator.cosim.slave.Slave``): there is no
fmi3SetupExperiment (the start and stop time go with fmi3EnterInitializationMode); a
step reports a request to terminate with terminateSimulation, at any status.
"""

from __future__ import annotations

import ctypes
import hashlib
import re
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi3 import (
    FMU3Slave,
    fmi3Boolean,
    fmi3Float64,
    fmi3FMUState,
    fmi3Int32,
    fmi3Int64,
    fmi3String,
    fmi3ValueReference,
)

from .errors import FmuFileError, ModelError, SimulationError, Terminated
from .slave import _INPUT_FREE, CachedHandle, Slave, described, layout

_WARNING, _DISCARD = 1, 2
_CTYPE = {"Real": fmi3Float64, "Integer": fmi3Int32, "Enumeration": fmi3Int64,
          "Boolean": fmi3Boolean}
_CALL = {"Real": "Float64", "Integer": "Int32", "Enumeration": "Int64", "Boolean": "Boolean",
         "String": "String"}
_VERSION = re.compile(rb'fmiVersion\s*=\s*"([^"]*)"')


def fmi_version(fmu: str | Path) -> str:
    """The fmiVersion attribute of an FMU's modelDescription.xml ("2.0", "3.0", ...)."""
    try:
        with zipfile.ZipFile(fmu) as archive:
            found = _VERSION.search(archive.read("modelDescription.xml")[:4096])
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        raise FmuFileError(f"{fmu}: cannot read modelDescription.xml: {exc}") from exc
    if found is None:
        raise FmuFileError(f"{fmu}: modelDescription.xml has no fmiVersion")
    return found.group(1).decode()


def open_slave(fmu: str | Path, instance_name: str, **options: Any) -> Slave:
    """A slave of the FMU at ``fmu``: ``Slave`` for FMI 2.0, ``Slave3`` for FMI 3.0."""
    if fmi_version(fmu).startswith("3."):
        return Slave3(fmu, instance_name, **options)
    return Slave(fmu, instance_name, **options)


class Handle3(CachedHandle):
    """A handle of an FMI 3.0 FMU's variables (of one view type): one fmi3Get*/fmi3Set*
    call for all of them, each array variable read or written whole."""

    slave: Slave3

    def __init__(self, slave: Slave3, names: Sequence[str]) -> None:
        super().__init__(slave, names)
        self.type = slave.variable(self.names[0]).type
        if self.type not in _CTYPE:
            raise ModelError(f"{slave.instance_name}.{self.names[0]}: type {self.type} not "
                             f"supported in a handle")
        refs: list[int] = []  # the arrays' value references, first seen first
        starts: dict[int, int] = {}  # value reference -> its first element in the buffer
        count = 0
        positions = []
        for name in self.names:
            var = slave.variable(name, self.type)
            offset, size = layout(var)
            if var.valueReference not in starts:
                starts[var.valueReference] = count
                refs.append(var.valueReference)
                count += size
            positions.append(starts[var.valueReference] + offset)
        self._positions = np.array(positions, np.intp)
        self._whole = len(set(positions)) == count  # every element of every array named
        self._vrs = (fmi3ValueReference * len(refs))(*refs)
        self._nvr, self._count = len(refs), count
        self._buffer = (_CTYPE[self.type] * count)()
        self._flat = np.ctypeslib.as_array(self._buffer)
        self._direct = (len(positions) == count  # values are the buffer itself
                        and bool(np.all(self._positions == np.arange(count))))
        self.values: np.ndarray = (self._flat if self._direct
                                   else np.zeros(len(self.names), self._flat.dtype))
        call = _CALL[self.type]
        self._get = getattr(slave._dll, f"fmi3Get{call}")
        self._set = getattr(slave._dll, f"fmi3Set{call}")

    def __len__(self) -> int:
        return len(self.names)

    def _fetch(self) -> None:
        status = self._get(self.slave._component, self._vrs, self._nvr, self._buffer,
                           self._count)
        if status > _WARNING:
            self.slave._fail(f"fmi3Get{_CALL[self.type]}", status, self.names)

    def read(self) -> np.ndarray:
        """fmi3Get* of the arrays into ``values`` (returned, not copied)."""
        self._fetch()
        if not self._direct:
            self.values[:] = self._flat[self._positions]
        return self.values

    def write(self) -> None:
        """fmi3Set* of ``values`` (an array named in part is read first, so its other
        elements are set to what they are)."""
        if not self._direct:
            if not self._whole:
                self._fetch()
            self._flat[self._positions] = self.values
        status = self._set(self.slave._component, self._vrs, self._nvr, self._buffer,
                           self._count)
        if status > _WARNING:
            self.slave._fail(f"fmi3Set{_CALL[self.type]}", status, self.names)


class Slave3(Slave):
    """One FMI 3.0 Co-Simulation FMU instance, with the life cycle and calls of ``Slave``
    (whose docstring says how to use it) over the scalar view of its variables."""

    _fmu: Any

    def _open(self, logging_on: bool, validate: bool) -> None:
        try:
            text = (self._tmpdir / "modelDescription.xml").read_bytes()
            md, self.variables = described(self._tmpdir, text, validate)
            self.input_free = _INPUT_FREE[(hashlib.sha256(text).digest(), validate)]
        except Exception as exc:
            raise FmuFileError(f"{self.fmu_path}: invalid modelDescription.xml: {exc}") from exc
        if md.coSimulation is None:
            raise FmuFileError(f"{self.fmu_path}: not an FMI 3.0 Co-Simulation FMU")
        self.model_description = md
        self._experiment: tuple[float, float | None, float | None] = (0.0, None, None)
        try:
            self._fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(self._tmpdir),
                                  modelIdentifier=md.coSimulation.modelIdentifier,
                                  instanceName=self.instance_name)
        except Exception as exc:
            raise FmuFileError(f"{self.fmu_path}: cannot load the binary: {exc}") from exc
        self._dll = self._fmu.dll

        def logger(env: Any, status: int, category: bytes | None, message: bytes | None
                   ) -> None:
            text = (message or b"").decode("utf-8", "replace")
            cat = (category or b"").decode("utf-8", "replace")
            self.log.append(f"[{_STATUS.get(status, status)}] {cat}: {text}")

        try:
            self._fmu.instantiate(loggingOn=logging_on, logMessage=logger)
        except Exception as exc:
            raise SimulationError(self.instance_name, "fmi3InstantiateCoSimulation", None,
                                  log=self._last_messages()) from exc
        self._component = self._fmu.component

    def _status(self, status: int, call: str) -> None:
        if status > _WARNING:
            self._fail(call, status)

    # -- life cycle ---------------------------------------------------------------------

    def setup_experiment(self, start_time: float = 0.0, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        """Keep the start and stop time (s) for fmi3EnterInitializationMode."""
        self.time = start_time
        self.changed()
        self._experiment = (start_time, stop_time, tolerance)

    def enter_initialization_mode(self) -> None:
        """fmi3EnterInitializationMode, with the times ``setup_experiment`` kept."""
        self.changed()
        start, stop, tolerance = self._experiment
        self._status(self._dll.fmi3EnterInitializationMode(
            self._component, tolerance is not None, tolerance or 0.0, start,
            stop is not None, stop if stop is not None else 0.0),
            "fmi3EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        """fmi3ExitInitializationMode."""
        self.changed()
        self._status(self._dll.fmi3ExitInitializationMode(self._component),
                     "fmi3ExitInitializationMode")
        self._initialized = True

    def do_step(self, t: float, h: float, may_roll_back: bool = False) -> None:
        """fmi3DoStep from t over h [s]; a request to terminate (terminateSimulation)
        raises Terminated with the time reached, another failure SimulationError."""
        self.time = t
        self.changed(inputs=False)
        event, terminate = fmi3Boolean(), fmi3Boolean()
        early, reached = fmi3Boolean(), fmi3Float64()
        status = self._dll.fmi3DoStep(self._component, t, h, not may_roll_back,
                                      ctypes.byref(event), ctypes.byref(terminate),
                                      ctypes.byref(early), ctypes.byref(reached))
        if terminate.value and status <= _DISCARD:
            request = Terminated(self.instance_name, "fmi3DoStep", t, status,
                                 self._last_messages(), "the FMU asks to terminate")
            last = float(reached.value)
            request.reached = (t + h if status <= _WARNING else
                               last if t <= last <= t + h else t)
            if status <= _WARNING:
                self.time = t + h
            raise request
        if status > _WARNING:
            self._fail("fmi3DoStep", status)
        self.time = t + h

    def terminate(self) -> None:
        """fmi3Terminate (once)."""
        if self._component is not None and not self._terminated:
            self._terminated = True
            self._status(self._dll.fmi3Terminate(self._component), "fmi3Terminate")

    def reset(self) -> None:
        """fmi3Reset: the instance as just instantiated."""
        self._status(self._dll.fmi3Reset(self._component), "fmi3Reset")
        self._initialized = self._terminated = False
        self.time = None
        self.log.clear()
        self.changed()

    # -- values by name -----------------------------------------------------------------

    def _transfer(self, call: str, type_: str, refs: list[int], values: list | None):
        raise NotImplementedError("an FMI 3.0 slave transfers through handles")

    def set_values(self, values: dict[str, Any]) -> None:  # type: ignore[override]
        """Set parameters, inputs and start values by name, type-checked, one call per
        type (an array named in part keeps its other elements)."""
        from .slave import _SETTABLE_CAUSALITIES, _checked

        self.changed()
        by_type: dict[str, dict[str, Any]] = {}
        for name, value in values.items():
            var = self.variable(name)
            if var.causality not in _SETTABLE_CAUSALITIES or var.variability == "constant":
                raise ModelError(
                    f"{self.instance_name}.{name}: cannot set a variable of causality "
                    f"{var.causality} and variability {var.variability}")
            by_type.setdefault(var.type, {})[name] = _checked(self.instance_name, var, value)
        for type_, chosen in by_type.items():
            if type_ == "String":
                self._strings("Set", list(chosen), list(chosen.values()))
            else:
                self.handle(list(chosen)).set(list(chosen.values()))

    def get_values(self, names: Sequence[str]) -> dict[str, Any]:
        """Get variables by name, one FMI call per type."""
        by_type: dict[str, list[str]] = {}
        for name in names:
            by_type.setdefault(self.variable(name).type, []).append(name)
        out: dict[str, Any] = {}
        for type_, chosen in by_type.items():
            if type_ == "String":
                out.update(zip(chosen, self._strings("Get", chosen), strict=True))
                continue
            values = self.handle(chosen).read()
            for name, value in zip(chosen, values.tolist(), strict=True):
                out[name] = bool(value) if type_ == "Boolean" else value
        return out

    def _strings(self, way: str, names: list[str], values: list[str] | None = None
                 ) -> list[str]:
        """fmi3GetString or fmi3SetString of scalar String variables."""
        refs = [self.variable(name, "String").valueReference for name in names]
        vrs = (fmi3ValueReference * len(refs))(*refs)
        buffer = (fmi3String * len(refs))(*(v.encode() for v in values or ()))
        call = f"fmi3{way}String"
        status = getattr(self._dll, call)(self._component, vrs, len(refs), buffer, len(refs))
        if status > _WARNING:
            self._fail(call, status, names)
        return [(b or b"").decode() for b in buffer]

    def handle(self, names: Sequence[str]) -> Handle3:  # type: ignore[override]
        """A cached bulk accessor for the given variables (all of one type)."""
        return Handle3(self, names)

    # -- FMU state ----------------------------------------------------------------------

    def get_state(self) -> Any:
        """fmi3GetFMUState: a new state, to be given to set_state/free_state."""
        state = fmi3FMUState()
        self._status(self._dll.fmi3GetFMUState(self._component, ctypes.byref(state)),
                     "fmi3GetFMUState")
        self._states.add(state.value)
        return state

    def set_state(self, state: Any) -> None:
        """fmi3SetFMUState."""
        self.changed()
        self._status(self._dll.fmi3SetFMUState(self._component, state), "fmi3SetFMUState")

    def free_state(self, state: Any) -> None:
        """fmi3FreeFMUState."""
        self._states.discard(state.value)
        state = state if isinstance(state, fmi3FMUState) else fmi3FMUState(state.value)
        self._status(self._dll.fmi3FreeFMUState(self._component, ctypes.byref(state)),
                     "fmi3FreeFMUState")


_STATUS = {0: "fmi3OK", 1: "fmi3Warning", 2: "fmi3Discard", 3: "fmi3Error", 4: "fmi3Fatal"}
