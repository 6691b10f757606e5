"""One FMI 2.0 Co-Simulation FMU instance (a *slave*) over fmpy's FMU2Slave, and the
model descriptions of FMI 2.0 and 3.0 FMUs as the master sees them (``described``; an FMI
3.0 slave is ``orchestrator.cosim.fmi3.Slave3``).

The slave extracts its .fmu safely into a private folder, reads the model
description, instantiates with a logger that keeps the FMU's messages, and offers
get/set by name (type-checked), fast bulk access to variable vectors through cached
value-reference arrays (:class:`Handle`, which skips a read or a write that could not
change anything), stepping and FMU-state rollback.
Every failed FMI call raises :class:`~orchestrator.cosim.errors.SimulationError` naming the
instance, the call, the time and the FMU's last log messages.
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import stat
import tempfile
import zipfile
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path, PurePosixPath
from types import TracebackType
from typing import Any, Protocol

import numpy as np
from fmpy import calloc, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2Boolean,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
    fmi2Integer,
    fmi2Real,
    fmi2String,
    fmi2ValueReference,
)
from fmpy.model_description import ModelDescription, ScalarVariable, Unknown

from .errors import (
    STATUS_NAMES,
    CosimError,
    FmuFileError,
    ModelError,
    SimulationError,
    Terminated,
)

_WARNING, _DISCARD, _FATAL = 1, 2, 4
_LAST_SUCCESSFUL_TIME = 2  # fmi2StatusKind fmi2LastSuccessfulTime
_TERMINATED = 3  # fmi2StatusKind fmi2Terminated
_LOG_KEEP = 200
_LOG_IN_ERROR = 5
_SETTABLE_CAUSALITIES = {"parameter", "input", "local"}
_CTYPE = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean,
          "Enumeration": fmi2Integer}  # bulk handles (an Enumeration is an Integer in FMI 2.0)
_SCALAR_CTYPE = {**_CTYPE, "String": fmi2String}  # get/set by name
_GETTER = {"Real": "fmi2GetReal", "Integer": "fmi2GetInteger", "Boolean": "fmi2GetBoolean",
           "Enumeration": "fmi2GetInteger", "String": "fmi2GetString"}
_SETTER = {"Real": "fmi2SetReal", "Integer": "fmi2SetInteger", "Boolean": "fmi2SetBoolean",
           "Enumeration": "fmi2SetInteger", "String": "fmi2SetString"}


def safe_extract(archive_path: str | Path, dest: str | Path, required: str) -> Path:
    """Extract a zip archive (.fmu, .ssp) into dest, refusing entries outside of it.

    Refused: absolute paths, drive letters, backslashes, '..' components and
    symbolic links. Raises FmuFileError naming the file for a missing file, a
    corrupt or non-zip file, an unsafe entry, or a missing ``required`` entry.
    """
    archive_path = Path(archive_path)
    dest = Path(dest).resolve()
    if not archive_path.is_file():
        raise FmuFileError(f"file not found: {archive_path}")
    try:
        with zipfile.ZipFile(archive_path) as archive:
            for info in archive.infolist():
                _check_entry(archive_path, dest, info)
            if required not in archive.namelist():
                raise FmuFileError(f"{archive_path}: no {required} in the archive")
            archive.extractall(dest)
    except zipfile.BadZipFile as exc:
        raise FmuFileError(f"{archive_path}: not a valid zip archive: {exc}") from exc
    return dest


def _check_entry(archive_path: Path, dest: Path, info: zipfile.ZipInfo) -> None:
    """Raise FmuFileError if a zip entry is unsafe to extract into dest."""
    name = info.filename
    parts = PurePosixPath(name).parts
    unsafe = (
        name.startswith(("/", "\\"))
        or "\\" in name
        or (len(name) > 1 and name[1] == ":")
        or ".." in parts
        or stat.S_ISLNK(info.external_attr >> 16)
    )
    if unsafe or not (dest / name).resolve().is_relative_to(dest):
        raise FmuFileError(f"{archive_path}: unsafe archive entry {name!r} refused")


class ChangeCount:
    """What a handle of a slave needs to skip a call that cannot change anything.

    ``changes`` counts the calls that may change an output (a step, a set, a state
    restored, initialisation), ``input_changes`` those that may change an input (a set,
    a state restored) and ``steps`` those that may change an output whatever its inputs
    (all but the set of inputs): FMI 2.0 keeps every input until it is set again, an
    output changes only when the slave steps or an input or its state is set, and an
    output whose model structure lists no dependencies does not change when an input is
    set. ``input_free`` names those outputs.
    """

    changes = 0
    input_changes = 0
    steps = 0
    input_free: frozenset[str] = frozenset()

    def changed(self, inputs: bool = True, state: bool = True) -> None:
        """Count a call that may change the outputs (and the inputs, with ``inputs``; the
        outputs that depend on no input too, with ``state``)."""
        self.changes += 1
        if inputs:
            self.input_changes += 1
        if state:
            self.steps += 1


_FEW = 16  # values a read may fetch beyond those asked for: fewer than a call costs


class Counted(Protocol):
    """What a handle needs of its slave: both ``VariableLookup`` and ``ChangeCount``."""

    instance_name: str
    input_free: frozenset[str]
    changes: int
    input_changes: int
    steps: int

    def variable(self, name: str, type_: str | None = None) -> Any: ...

    def changed(self, inputs: bool = True, state: bool = True) -> None: ...


class CachedHandle(ABC):
    """A fixed list of variables of one slave read and written in one call each.

    ``get`` reads only if the slave may have changed since this handle last read or
    set; ``set`` writes only if the values differ (to the bit) from those this handle
    last wrote or the slave's inputs may have changed since. ``values`` is the buffer
    both use: change it only to set it.
    """

    names: tuple[str, ...]
    values: np.ndarray
    type: str
    slave: Counted

    def __init__(self, slave: Counted, names: Sequence[str]) -> None:
        if not names:
            raise ModelError(f"{slave.instance_name}: a handle needs at least one variable")
        self.slave = slave
        self.names = tuple(names)
        self._input_free = slave.input_free.issuperset(self.names)  # unchanged by a set
        self._inputs_only = all(slave.variable(n).causality == "input" for n in self.names)
        # slave.changes and slave.steps when values last matched the slave
        self._read_changes = self._read_steps = -1
        self._sent_at = -1  # slave.input_changes after this handle's last write
        self._sent = b""  # the values of that write
        # the holder, the positions in it, whether to read through it
        self._within: tuple[CachedHandle, np.ndarray, bool] | None = None

    def _current(self, state_only: bool) -> bool:
        """Whether ``values`` still match the slave (for input-free variables only, with
        ``state_only``)."""
        slave = self.slave
        return self._read_changes == slave.changes or (
            state_only and self._read_steps == slave.steps)

    def within(self, other: CachedHandle) -> None:
        """Take the values from ``other`` (a handle of the same slave holding all of this
        one's variables) when it holds them up to date, instead of reading; when it holds
        at most _FEW more, read them all through it (one call serves both)."""
        self._within = (other, np.array([other.names.index(n) for n in self.names], np.intp),
                        len(other.names) - len(self.names) <= _FEW)

    @abstractmethod
    def read(self) -> np.ndarray:
        """Read the variables into ``values`` (returned) in one call, whatever the cache."""

    @abstractmethod
    def write(self) -> None:
        """Write ``values`` in one call, whatever the cache."""

    def get(self) -> np.ndarray:
        """The variables' values (``values``, not copied), read if they may have changed."""
        slave = self.slave
        changes = slave.changes
        if self._read_changes == changes or (self._input_free
                                             and self._read_steps == slave.steps):
            return self.values
        within = self._within
        if within is not None and (within[2] or within[0]._current(self._input_free)):
            self.values[:] = within[0].get()[within[1]]
        else:
            self.read()
        self._read_changes, self._read_steps = changes, slave.steps
        return self.values

    def set(self, values: Iterable[float] | np.ndarray | None = None) -> None:
        """Set the variables to ``values`` (copied into ``values`` first, if given)."""
        if values is not None:
            self.values[:] = values
        slave = self.slave
        sent = self.values.tobytes()
        if self._sent_at == slave.input_changes and sent == self._sent:
            return
        self._sent_at = -1
        slave.changed(state=not self._inputs_only)
        self.write()
        self._sent, self._sent_at = sent, slave.input_changes


class Handle(CachedHandle):
    """A handle of an FMU's variables: ``values`` is a numpy array (float64 for Real,
    int32 for Integer and Boolean) sharing memory with the ctypes buffer passed to
    fmi2Get*/fmi2Set*, so neither call allocates. Value references are cached as a
    ctypes array.
    """

    slave: Slave

    def __init__(self, slave: Slave, names: Sequence[str]) -> None:
        super().__init__(slave, names)
        self.type = slave.variable(self.names[0]).type
        if self.type not in _CTYPE:
            raise ModelError(
                f"{slave.instance_name}.{self.names[0]}: type {self.type} not supported"
            )
        n = len(self.names)
        refs = [slave.variable(name, self.type).valueReference for name in self.names]
        self._vrs = (fmi2ValueReference * n)(*refs)
        self._buffer = (_CTYPE[self.type] * n)()
        self.values: np.ndarray = np.ctypeslib.as_array(self._buffer)
        self._n = n
        self._get = getattr(slave._dll, _GETTER[self.type])
        self._set = getattr(slave._dll, _SETTER[self.type])

    def __len__(self) -> int:
        return self._n

    def read(self) -> np.ndarray:
        """fmi2Get* of the variables into ``values`` (returned, not copied)."""
        status = self._get(self.slave._component, self._vrs, self._n, self._buffer)
        if status > _WARNING:
            self.slave._fail(_GETTER[self.type], status, self.names)
        return self.values

    def write(self) -> None:
        """fmi2Set* of ``values``."""
        status = self._set(self.slave._component, self._vrs, self._n, self._buffer)
        if status > _WARNING:
            self.slave._fail(_SETTER[self.type], status, self.names)


_DESCRIPTIONS: dict[tuple[bytes, bool], tuple[ModelDescription, dict[str, ScalarVariable]]] = {}


def described(source: str | Path, text: bytes, validate: bool = True
              ) -> tuple[ModelDescription, dict[str, ScalarVariable]]:
    """The parsed model description of an FMU (``source``: the .fmu file or its extracted
    folder) whose modelDescription.xml is ``text``, and its variables by name: parsed
    once per process for each distinct content (a large FMU's is slow to parse), whether
    the system's check or the slave asks first."""
    key = (hashlib.sha256(text).digest(), validate)
    if key not in _DESCRIPTIONS:
        md = read_model_description(str(source), validate=validate)
        if md.fmiVersion.startswith("3."):  # its variables as the master names them
            md.modelVariables, _INPUT_FREE[key] = scalar_view(md)
        else:
            _INPUT_FREE[key] = input_free_outputs(md)
        _DESCRIPTIONS[key] = md, {v.name: v for v in md.modelVariables}
    return _DESCRIPTIONS[key]


# FMI 3.0 types by the names the master gives them (FMI 2.0's)
VIEW_TYPES = {"Float64": "Real", "Int32": "Integer", "Int64": "Enumeration",
              "Enumeration": "Enumeration", "Boolean": "Boolean", "String": "String"}


def scalar_view(md: ModelDescription) -> tuple[list[ScalarVariable], frozenset[str]]:
    """The variables of an FMI 3.0 model description as the master names them, and the
    names of the outputs among them that depend on no input (``dependencies`` empty).

    A scalar keeps its name; an array ``p`` of n elements becomes ``p[1]`` .. ``p[n]``
    (a matrix ``p[i,j]``, row-major), each with the array's value reference, ``layout``
    giving its place in the array; types take FMI 2.0's names (``VIEW_TYPES``), and
    variables of the other FMI 3.0 types are left out."""
    view: list[ScalarVariable] = []
    free = {u.variable.name for u in md.outputs if u.dependencies == []}
    input_free = set()
    for var in md.modelVariables:
        kind = VIEW_TYPES.get(var.type)
        if kind is None:
            continue
        shape = tuple(var.shape or ())
        size = int(np.prod(shape)) if shape else 1
        starts = (var.start or "").split() if shape else [var.start]
        for offset in range(size):
            name = var.name
            if shape:
                index, rest = [], offset
                for extent in reversed(shape):
                    index.append(rest % extent + 1)
                    rest //= extent
                name = f"{var.name}[{','.join(map(str, reversed(index)))}]"
            start = starts[offset] if offset < len(starts) else (starts[0] if starts else None)
            element = ScalarVariable(
                name=name, valueReference=var.valueReference, type=kind,
                description=var.description, causality=var.causality,
                variability=var.variability, initial=var.initial, unit=var.unit,
                start=start, declaredType=var.declaredType)
            _LAYOUT[id(element)] = (offset, size)
            view.append(element)
            if var.name in free:
                input_free.add(name)
    return view, frozenset(input_free)


_LAYOUT: dict[int, tuple[int, int]] = {}  # id of a view variable -> (offset, array size)


def layout(var: ScalarVariable) -> tuple[int, int]:
    """(offset in its array, the array's size) of a scalar view variable; (0, 1) for one
    that is no element of an array."""
    return _LAYOUT.get(id(var), (0, 1))


_INPUT_FREE: dict[tuple[bytes, bool], frozenset[str]] = {}


_ABSENT_IS_NONE = Unknown().dependencies is None  # fmpy 0.3.28 on


def input_free_outputs(md: ModelDescription) -> frozenset[str]:
    """The outputs of ``md`` whose model structure gives an empty ``dependencies``: they
    depend on no input directly, so setting an input leaves them as they are. An output
    without the attribute depends on every input (FMI 2.0, 2.2.8); fmpy (0.3.28 on)
    reads it as None, an empty one as []. An older fmpy reads both as [], so then none
    is taken as input-free (every output read again after a set)."""
    if not _ABSENT_IS_NONE:
        return frozenset()
    return frozenset(u.variable.name for u in md.outputs if u.dependencies == [])


class VariableLookup:
    """``variable(name)`` over ``self.variables`` (name -> variable) of ``instance_name``."""

    instance_name: str
    variables: Mapping[str, ScalarVariable]

    def variable(self, name: str, type_: str | None = None) -> ScalarVariable:
        """The variable called name (optionally checking its type)."""
        try:
            var = self.variables[name]
        except KeyError:
            raise ModelError(f"{self.instance_name}: no variable named {name!r}") from None
        if type_ is not None and var.type != type_:
            raise ModelError(f"{self.instance_name}.{name}: is of type {var.type}, not {type_}")
        return var


class Slave(VariableLookup, ChangeCount):
    """One FMU instance; use as a context manager so it is always freed.

    Life cycle: ``Slave(path, name)`` extracts and instantiates; set parameters and
    start values; ``initialize(start_time)`` (setup experiment, enter and exit
    initialization mode; or call the three steps yourself to exchange values in
    initialization mode); ``do_step(t, h)`` repeatedly; ``close()`` terminates and
    frees in every path.
    """

    def __init__(
        self,
        fmu_path: str | Path,
        instance_name: str,
        *,
        logging_on: bool = True,
        validate: bool = True,
    ) -> None:
        self.instance_name = instance_name
        self.fmu_path = Path(fmu_path)
        self.time: float | None = None
        self.log: deque[str] = deque(maxlen=_LOG_KEEP)
        self._fmu: FMU2Slave | None = None
        self._component = None
        self._states: set[int] = set()
        self._initialized = False
        self._terminated = False
        self._fatal = False
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f"fmu_{instance_name}_"))
        try:
            safe_extract(self.fmu_path, self._tmpdir, required="modelDescription.xml")
            self._open(logging_on, validate)
        except BaseException:
            self.close()
            raise

    def _open(self, logging_on: bool, validate: bool) -> None:
        try:
            text = (self._tmpdir / "modelDescription.xml").read_bytes()
            md, self.variables = described(self._tmpdir, text, validate)
            self.input_free = _INPUT_FREE[(hashlib.sha256(text).digest(), validate)]
        except Exception as exc:
            raise FmuFileError(f"{self.fmu_path}: invalid modelDescription.xml: {exc}") from exc
        if md.coSimulation is None:
            raise FmuFileError(f"{self.fmu_path}: not an FMI 2.0 Co-Simulation FMU")
        self.model_description: ModelDescription = md
        try:
            self._fmu = FMU2Slave(
                guid=md.guid,
                unzipDirectory=str(self._tmpdir),
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=self.instance_name,
            )
        except Exception as exc:
            raise FmuFileError(f"{self.fmu_path}: cannot load the binary: {exc}") from exc
        self._dll = self._fmu.dll
        self._callbacks = self._make_callbacks()
        try:
            self._fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as exc:
            raise SimulationError(
                self.instance_name, "fmi2Instantiate", None, log=self._last_messages()
            ) from exc
        self._component = self._fmu.component

    def _make_callbacks(self) -> fmi2CallbackFunctions:
        """Callbacks whose logger appends '[status] category: message' to ``self.log``."""

        def logger(env, instance, status, category, message) -> None:
            text = (message or b"").decode("utf-8", "replace")
            cat = (category or b"").decode("utf-8", "replace")
            self.log.append(f"[{_status_name(status)}] {cat}: {text}")

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    # -- errors -------------------------------------------------------------------------

    def _last_messages(self) -> list[str]:
        """The last few log messages, warnings and worse first choice."""
        serious = [m for m in self.log if not m.startswith("[fmi2OK]")]
        return (serious or list(self.log))[-_LOG_IN_ERROR:]

    def _fail(self, call: str, status: int, names: Sequence[str] = ()) -> None:
        """Raise SimulationError for a failed FMI call (fmi2Fatal disables the slave)."""
        self._fatal = self._fatal or status == _FATAL
        detail = f"variables {', '.join(names)}" if names else ""
        raise SimulationError(
            self.instance_name, call, self.time, status, self._last_messages(), detail
        )

    def _call(self, thunk, call: str) -> None:
        """Run an fmpy call, turning FMICallException into SimulationError."""
        try:
            thunk()
        except FMICallException as exc:
            self._fail(call, exc.status)

    # -- life cycle ---------------------------------------------------------------------

    @property
    def _live(self) -> FMU2Slave:
        """fmpy's instance, there from instantiation until ``close``."""
        assert self._fmu is not None, f"{self.instance_name}: the slave is closed"
        return self._fmu

    def setup_experiment(
        self,
        start_time: float = 0.0,
        stop_time: float | None = None,
        tolerance: float | None = None,
    ) -> None:
        """fmi2SetupExperiment; start and stop time in s."""
        self.time = start_time
        self.changed()
        self._call(
            lambda: self._live.setupExperiment(tolerance, start_time, stop_time),
            "fmi2SetupExperiment",
        )

    def enter_initialization_mode(self) -> None:
        """fmi2EnterInitializationMode."""
        self.changed()
        self._call(self._live.enterInitializationMode, "fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode."""
        self.changed()
        self._call(self._live.exitInitializationMode, "fmi2ExitInitializationMode")
        self._initialized = True

    def initialize(self, start_time: float = 0.0, stop_time: float | None = None) -> None:
        """Setup experiment, enter and exit initialization mode."""
        self.setup_experiment(start_time, stop_time)
        self.enter_initialization_mode()
        self.exit_initialization_mode()

    def do_step(self, t: float, h: float, may_roll_back: bool = False) -> None:
        """fmi2DoStep from t over h [s]; raises SimulationError unless OK/Warning.

        ``may_roll_back`` tells the FMU that a state from before t may be set again
        (noSetFMUStatePriorToCurrentPoint = false).
        """
        self.time = t
        self.changed(inputs=False)
        status = self._dll.fmi2DoStep(self._component, t, h, 0 if may_roll_back else 1)
        if status == _DISCARD and self._asks_to_terminate():
            request = Terminated(self.instance_name, "fmi2DoStep", t, status,
                                 self._last_messages(), "the FMU asks to terminate")
            request.reached = self._last_successful_time(t, h)
            raise request
        if status > _WARNING:
            self._fail("fmi2DoStep", status)
        self.time = t + h

    def _last_successful_time(self, t: float, h: float) -> float:
        """fmi2GetRealStatus(fmi2LastSuccessfulTime) [s] after a discarded step from t over
        h, within [t, t + h]; t if the FMU cannot tell."""
        reached = fmi2Real()
        status = self._dll.fmi2GetRealStatus(self._component, _LAST_SUCCESSFUL_TIME,
                                             ctypes.byref(reached))
        value = float(reached.value)
        return value if status <= _WARNING and t <= value <= t + h else t

    def _asks_to_terminate(self) -> bool:
        """fmi2GetBooleanStatus(fmi2Terminated), False if the FMU cannot tell."""
        flag = fmi2Boolean()
        status = self._dll.fmi2GetBooleanStatus(self._component, _TERMINATED, ctypes.byref(flag))
        return status <= _WARNING and bool(flag.value)

    def terminate(self) -> None:
        """fmi2Terminate (once)."""
        if self._component is not None and not self._terminated:
            self._terminated = True
            self._call(self._fmu.terminate, "fmi2Terminate")

    def finish(self) -> None:
        """End a run and keep the instance: free FMU states, terminate if initialized (an
        FMU writes its records then)."""
        for state in list(self._states):
            self.free_state(fmi2FMUstate(state))
        if self._initialized:
            self.terminate()

    def reset(self) -> None:
        """fmi2Reset: the instance as just instantiated, ready for another run's values."""
        self._call(self._live.reset, "fmi2Reset")
        self._initialized = self._terminated = False
        self.time = None
        self.log.clear()
        self.changed()

    @property
    def usable(self) -> bool:
        """Whether the instance can take another call (not freed, no fmi2Fatal)."""
        return self._component is not None and not self._fatal

    def close(self) -> None:
        """Free FMU states, terminate (if initialized), free the instance, delete files.

        Safe to call more than once and after any error; errors while cleaning up
        after a failed instance are not raised again. After fmi2Fatal the FMI standard
        forbids any further call, so the instance and its library are left alone.
        """
        try:
            if self._component is not None and not self._fatal:
                for state in list(self._states):
                    self.free_state(fmi2FMUstate(state))
                if self._initialized:
                    self.terminate()
        except CosimError:
            pass
        finally:
            if self._fmu is not None and not self._fatal:
                if self._component is not None:
                    self._fmu.freeInstance()  # also unloads the library
                else:
                    self._fmu.freeLibrary()
            self._component = None
            self._fmu = None
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> Slave:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- values by name -----------------------------------------------------------------

    def set(self, name: str, value: float | int | bool | str) -> None:
        """Set one variable by name, checking causality and type."""
        self.set_values({name: value})

    def set_values(self, values: Mapping[str, float | int | bool | str]) -> None:
        """Set parameters/inputs/start values by name, type-checked, one call per type."""
        self.changed()
        by_type: dict[str, tuple[list[int], list]] = {}
        for name, value in values.items():
            var = self.variable(name)
            if var.causality not in _SETTABLE_CAUSALITIES or var.variability == "constant":
                raise ModelError(
                    f"{self.instance_name}.{name}: cannot set a variable of causality "
                    f"{var.causality} and variability {var.variability}"
                )
            refs, vals = by_type.setdefault(var.type, ([], []))
            refs.append(var.valueReference)
            vals.append(_checked(self.instance_name, var, value))
        for type_, (refs, vals) in by_type.items():
            self._transfer(_SETTER[type_], type_, refs, vals)

    def get(self, name: str) -> float | int | bool | str:
        """Get one variable by name (Real, Integer, Boolean or String)."""
        return self.get_values([name])[name]

    def get_values(self, names: Sequence[str]) -> dict[str, float | int | bool | str]:
        """Get variables by name, one FMI call per type."""
        by_type: dict[str, list[ScalarVariable]] = {}
        for name in names:
            var = self.variable(name)
            if var.type not in _SCALAR_CTYPE:
                raise ModelError(f"{self.instance_name}.{name}: type {var.type} not supported")
            by_type.setdefault(var.type, []).append(var)
        out: dict[str, float | int | bool | str] = {}
        for type_, variables in by_type.items():
            refs = [v.valueReference for v in variables]
            buffer = self._transfer(_GETTER[type_], type_, refs, None)
            for var, value in zip(variables, buffer, strict=True):
                out[var.name] = (bool(value) if type_ == "Boolean" else
                                 (value or b"").decode() if type_ == "String" else value)
        return out

    def _transfer(self, call: str, type_: str, refs: list[int], values: list | None):
        """One fmi2Get*/fmi2Set* call; returns the ctypes buffer."""
        n = len(refs)
        vrs = (fmi2ValueReference * n)(*refs)
        if type_ == "String" and values:
            values = [value.encode() for value in values]
        buffer = (_SCALAR_CTYPE[type_] * n)(*(values or ()))
        status = getattr(self._dll, call)(self._component, vrs, n, buffer)
        if status > _WARNING:
            names = [
                v.name
                for v in self.variables.values()
                if v.valueReference in refs and v.type == type_
            ]
            self._fail(call, status, names)
        return buffer

    def handle(self, names: Sequence[str]) -> Handle:
        """A cached bulk accessor for the given variables (all of one type)."""
        return Handle(self, names)

    # -- FMU state ----------------------------------------------------------------------

    def get_state(self) -> fmi2FMUstate:
        """fmi2GetFMUstate: a new state, to be given to set_state/free_state."""
        state = fmi2FMUstate()
        status = self._dll.fmi2GetFMUstate(self._component, ctypes.byref(state))
        if status > _WARNING:
            self._fail("fmi2GetFMUstate", status)
        self._states.add(state.value)
        return state

    def set_state(self, state: fmi2FMUstate) -> None:
        """fmi2SetFMUstate: roll the FMU back (or forward) to state; time is unknown."""
        self.changed()
        status = self._dll.fmi2SetFMUstate(self._component, state)
        if status > _WARNING:
            self._fail("fmi2SetFMUstate", status)

    def free_state(self, state: fmi2FMUstate) -> None:
        """fmi2FreeFMUstate."""
        self._states.discard(state.value)
        status = self._dll.fmi2FreeFMUstate(self._component, ctypes.byref(state))
        if status > _WARNING:
            self._fail("fmi2FreeFMUstate", status)


def _checked(instance: str, var: ScalarVariable, value: Any) -> float | int | bool | str:
    """value converted for var's type, or ModelError if it has the wrong type."""
    is_bool = isinstance(value, bool | np.bool_)
    is_int = isinstance(value, int | np.integer) and not is_bool
    ok = {
        "Real": is_int or (isinstance(value, float | np.floating) and not is_bool),
        "Integer": is_int,
        "Enumeration": is_int,  # an Integer in FMI 2.0
        "Boolean": is_bool,
        "String": isinstance(value, str),
    }.get(var.type, False)
    if not ok:
        raise ModelError(
            f"{instance}.{var.name}: expected a {var.type} value, got "
            f"{type(value).__name__} {value!r}"
        )
    if var.type == "String":
        return value
    return float(value) if var.type == "Real" else int(value)


def _status_name(status: int) -> str:
    return str(STATUS_NAMES.get(status, status))
