"""The common base of the project's FMUs, one description for FMI 2.0 and FMI 3.0.

A slave declares its variables once through ``PhysicsSlave``'s helpers (``parameter``,
``input``, ``output``, ``output_block``, ...). The FMI library under it is chosen when
the FMU is built: pythonfmu's Fmi2Slave (FMI 2.0, the default, and in process), or
pythonfmu3's Fmi3Slave when the FMU's package carries ``_fmi_version.py`` saying 3
(fmus/build/builder.py writes it). In FMI 2.0 an ``output_block`` or ``input_block``
is one Real per element, name[1] .. name[n]; in FMI 3.0 it is one Float64 array
variable with its ``<Dimension>``, read or written in one call.

It adds what pythonfmu leaves out and importers expect: an SI unit on every Real
with UnitDefinitions, InitialUnknowns, parameters checked at initialisation with a
logged message naming the parameter and its allowed range, array outputs read in
one bulk call, and an FMU state that saves the whole model, numpy arrays included.

Failures of initialisation and steps never leave the slave as Python exceptions
(pythonfmu turns those into fmi2Fatal and leaks references on that path): they are
logged with status Error and latched in the Boolean variable ``failed`` (value
reference 0); a failed do_step returns False (FMI 2.0; the error shim makes it
fmi2Error) or a step result with status fmi3Error (FMI 3.0). A refused get or set (an
unknown value reference, a non-finite input, a value out of range, a fixed parameter)
raises: in FMI 2.0 the error shim installed at build time (fmus/build/shim.py) turns
pythonfmu's fmi2Fatal into fmi2Error, and the instance then takes fmi2Reset or
fmi2FreeInstance only; in FMI 3.0 pythonfmu3 answers fmi3Fatal (its exit shim,
fmus/build/native/fmi3_exit_shim.c, changes no status).
"""

from __future__ import annotations

import copy
import importlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

import numpy as np


def _fmi_version() -> int:
    """3 if this package was built into an FMI 3.0 FMU (its ``_fmi_version.py``), else 2."""
    try:
        return int(importlib.import_module(f"{__package__}._fmi_version").FMI_VERSION)
    except ModuleNotFoundError:
        return 2


FMI_VERSION = _fmi_version()
if FMI_VERSION == 3:
    from pythonfmu3 import Boolean, DefaultExperiment, Dimension, Fmi3StepResult, String, Unit
    from pythonfmu3 import Float64 as Real
    from pythonfmu3 import Fmi3Slave as _Base
    from pythonfmu3 import Int32 as Integer
    from pythonfmu3.enums import Fmi3Causality as Causality
    from pythonfmu3.enums import Fmi3Initial as Initial
    from pythonfmu3.enums import Fmi3Status as Status
    from pythonfmu3.enums import Fmi3Variability as Variability
else:
    from pythonfmu import Boolean, DefaultExperiment, Integer, Real, String
    from pythonfmu import Fmi2Slave as _Base
    from pythonfmu.enums import Fmi2Causality as Causality
    from pythonfmu.enums import Fmi2Initial as Initial
    from pythonfmu.enums import Fmi2Status as Status
    from pythonfmu.enums import Fmi2Variability as Variability

__all__ = ["FMI_VERSION", "Boolean", "Causality", "DefaultExperiment", "Initial", "Integer",
           "PhysicsSlave", "Real", "Status", "String", "Variability"]
# the base class's names of the typed get and set calls
_GET_INT, _SET_INT, _GET_BOOL, _SET_BOOL = (
    ("get_int32", "set_int32", "get_boolean", "set_boolean") if FMI_VERSION == 3 else
    ("get_integer", "set_integer", "get_boolean", "set_boolean"))

# SI base-unit exponents (kg, m, s, rad) of every unit the FMUs use.
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "m": {"m": 1},
    "s": {"s": 1},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "J": {"kg": 1, "m": 2, "s": -2},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "kg/m3": {"kg": 1, "m": -3},
    "N.s/m": {"kg": 1, "s": -1},
    "m/N": {"kg": -1, "s": 2},
    "m/(N.s)": {"kg": -1, "s": 1},
    "m/s2/N": {"kg": -1},
    "rad/s": {"rad": 1, "s": -1},
    "Hz": {"s": -1},
    "N/m1.5": {},  # Hertz stiffness: a half-integer exponent, not expressible as BaseUnit
    "dB": {},
}


class FmuError(ValueError):
    """A model error, reported to the importer as fmi2Error with its message."""


@dataclass(frozen=True)
class Range:
    """Allowed values low < x < high (``closed`` makes the bounds inclusive)."""

    low: float = -math.inf
    high: float = math.inf
    closed: bool = False

    def contains(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.closed:
            return self.low <= value <= self.high
        return self.low < value < self.high

    def __str__(self) -> str:
        left, right = ("[", "]") if self.closed else ("(", ")")
        return f"{left}{self.low:g}, {self.high:g}{right}"


_PLANS_KEPT = 256  # ways to read lists of value references kept, and as many to write them
FAILED_FLAG = 0  # value reference of the Boolean "failed", read by the error shim
SLIVER = 1e-12  # of the time a step ends at: a shorter step is rounding, not a step
POSITIVE = Range(0.0)
NONNEGATIVE = Range(0.0, math.inf, closed=True)


@dataclass
class _Block:
    """Consecutive value references read from one numpy array."""

    first: int
    size: int
    values: Callable[[], np.ndarray]


@dataclass(frozen=True)
class _Member:
    """An element of an array output in a compact declaration: no variable of its own
    (the block reads it); its causality, for loops over the variables."""

    causality: Causality


def _slice_setter(block: _Block, low: int, high: int) -> Callable[[list[float]], None]:
    """A setter of the elements low:high of an array input."""
    def set_slice(values: list[float]) -> None:
        block.values()[low:high] = values
    return set_slice


def _element(values: Callable[[], np.ndarray], i: int) -> Callable[[], float]:
    """A getter of element i of the array output ``values()``."""
    def get() -> float:
        return values()[i]
    return get


def _runs(vrs: list[int], blocks: dict[int, _Block]) -> Iterator[tuple[int, int, _Block | None]]:
    """Split ``vrs`` into (i, j, block): vrs[i:j] consecutive inside one block, or a
    single reference outside any block (block None)."""
    i, n = 0, len(vrs)
    while i < n:
        block = blocks.get(vrs[i])
        j = i + 1
        if block is not None:
            end = block.first + block.size
            while j < n and vrs[j] == vrs[j - 1] + 1 and vrs[j] < end:
                j += 1
        yield i, j, block
        i = j


def file_parameter(parameter: str, name: str) -> tuple[Path, str]:
    """The file a file-name parameter names (relative: against the working directory) and
    how to name it in a message."""
    path = Path(name).expanduser()
    file = path if path.is_absolute() else Path.cwd() / path
    return file, f"{parameter} {name!r}" + ("" if str(file) == name else f" ({file})")


class PhysicsSlave(_Base):
    """Base class: declare variables with ``parameter``/``input``/``output``/
    ``output_block``; implement ``start`` (build the model from the parameters),
    ``advance`` (one communication step) and ``model_state``/``restore_model_state``."""

    author = "impactnoise developers"
    license = "MIT"
    log_queue: list[Any]  # pythonfmu's messages not yet passed to the importer

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # compact (in an FMU, given its resources): array outputs hold their value
        # references without a variable per element; to_xml declares them all
        self._compact = bool(kwargs.get("compact", kwargs.get("resources") is not None))
        self._units: dict[str, str] = {}
        self._ranges: dict[str, Range] = {}
        self._tunable: list[str] = []  # parameters and inputs: saved with the FMU state
        self._block_of: dict[int, _Block] = {}  # value reference -> its array output
        self._input_arrays: dict[str, np.ndarray] = {}
        self._input_block_of: dict[int, _Block] = {}  # value reference -> its array input
        self._feedthrough: dict[str, tuple[str, ...]] = {}  # output -> inputs it reads
        self._calculated: list[int] = []  # value references of initial="calculated" variables
        self._fixed: set[int] = set()  # value references of fixed parameters
        # how to read and write a list of references, by the list get_real or set_real is given
        self._readers: dict[tuple[int, ...], Callable[[], list[float]]] = {}
        self._writers: dict[tuple[int, ...], Callable[[list[float]], None]] = {}
        # checked when set: (what, range, also before initialisation; else at its end)
        self._set_ranges: dict[int, tuple[str, Range, bool]] = {}
        self._start_time = 0.0
        self._stop_time: float | None = None  # s, if the importer gives it
        self._clock = 0.0  # where the next communication step must begin, s
        self.started = False
        self.failed = False
        self.register_variable(Boolean(  # value reference 0: read by the error shim
            "failed", causality=Causality.local, variability=Variability.discrete,
            initial=Initial.exact, description="True once initialisation or a step has "
            "failed; the FMU then answers Error"), nested=False)
        if FMI_VERSION == 3:  # value reference 1: the independent variable FMI 3.0 requires
            self.register_variable(Real(
                "time", causality=Causality.independent, variability=Variability.continuous,
                description="Simulation time", getter=lambda: self._clock), nested=False)
            self._units["time"] = "s"

    # -- declarations -------------------------------------------------------------
    def parameter(self, name: str, start: float, unit: str, description: str,
                  allowed: Range = Range(), tunable: bool = False) -> None:
        """A Real parameter, checked against ``allowed`` at the end of initialisation;
        ``tunable`` lets an importer change it between steps (a set outside ``allowed``
        then refused with fmi2Error), else it is fixed from then on."""
        setattr(self, name, float(start))
        self._ranges[name] = allowed
        if tunable:
            self._set_ranges[len(self.vars)] = (f"parameter {name}", allowed, False)
        variability = Variability.tunable if tunable else Variability.fixed
        self._declare(Real(name, causality=Causality.parameter, variability=variability,
                           description=description), unit, tunable=True)

    def flag(self, name: str, start: bool, description: str) -> None:
        """A Boolean parameter."""
        setattr(self, name, bool(start))
        self._declare(Boolean(name, causality=Causality.parameter,
                              variability=Variability.fixed, description=description),
                      None, tunable=True)

    def integer(self, name: str, start: int, description: str, low: int = 0,
                high: float = math.inf) -> None:
        """An Integer parameter in [``low``, ``high``]."""
        setattr(self, name, int(start))
        self._ranges[name] = Range(low, high, closed=True)
        self._declare(Integer(name, causality=Causality.parameter,
                              variability=Variability.fixed, description=description),
                      None, tunable=True)

    def string(self, name: str, start: str, description: str) -> None:
        """A String parameter (a file name, say); checked by the slave's own ``check``."""
        setattr(self, name, str(start))
        self._declare(String(name, start=str(start), causality=Causality.parameter,
                             variability=Variability.fixed, description=description),
                      None, tunable=True)

    def count(self, name: str, description: str, getter: Callable[[], int]) -> None:
        """An Integer calculated parameter."""
        self._declare(Integer(name, causality=Causality.calculatedParameter,
                              variability=Variability.fixed, initial=Initial.calculated,
                              description=description, getter=getter), None)

    def input(self, name: str, start: float, unit: str, description: str,
              allowed: Range | None = None) -> None:
        """A Real input; one set outside ``allowed`` is refused with fmi2Error."""
        setattr(self, name, float(start))
        if allowed is not None:
            self._set_ranges[len(self.vars)] = (f"input {name}", allowed, True)
        self._declare(Real(name, causality=Causality.input, description=description),
                      unit, tunable=True)

    def integer_input(self, name: str, start: int, description: str) -> None:
        """An Integer input (discrete, as FMI 2.0 requires of an Integer)."""
        setattr(self, name, int(start))
        self._declare(Integer(name, causality=Causality.input,
                              variability=Variability.discrete, description=description),
                      None, tunable=True)

    def input_block(self, name: str, unit: str, description: str, array: np.ndarray) -> None:
        """Inputs name[1] .. name[len(array)] stored in ``array`` (saved with the state)."""
        block = _Block(len(self.vars), array.size, lambda: array)
        self._input_arrays[name] = array
        if FMI_VERSION == 3:  # one Float64 array variable
            self._input_block_of[block.first] = block
            self._declare(Real(name, causality=Causality.input, description=description,
                               start=array.tolist(), dimensions=[Dimension(start=str(array.size))],
                               getter=array.tolist), unit)
            return
        self._input_block_of.update(dict.fromkeys(range(block.first, block.first + block.size),
                                                  block))
        for i in range(array.size):
            self._declare(Real(f"{name}[{i + 1}]", causality=Causality.input,
                               description=f"{description} [{i + 1}]", start=0.0,
                               getter=lambda i=i: array[i],
                               setter=lambda value, i=i: array.__setitem__(i, value)), unit)

    def output(self, name: str, unit: str, description: str, getter: Callable[[], float],
               depends_on: tuple[str, ...] = ()) -> None:
        """A Real output; ``depends_on`` names the inputs it depends on directly (without a
        step between): written as its ``dependencies`` in the model structure."""
        self._declare(Real(name, causality=Causality.output, initial=Initial.calculated,
                           description=description, getter=getter), unit)
        self._feedthrough[name] = depends_on

    def depends_on(self, name: str) -> tuple[str, ...]:
        """The inputs the output ``name`` reads directly (its model-structure
        ``dependencies``; none unless declared: the outputs are computed in doStep)."""
        return self._feedthrough.get(name, ())

    def boolean_output(self, name: str, description: str, getter: Callable[[], bool]) -> None:
        self._declare(Boolean(name, causality=Causality.output,
                              variability=Variability.discrete,
                              initial=Initial.calculated, description=description,
                              getter=getter), None)

    def integer_output(self, name: str, description: str, getter: Callable[[], int]) -> None:
        self._declare(Integer(name, causality=Causality.output,
                              variability=Variability.discrete,
                              initial=Initial.calculated, description=description,
                              getter=getter), None)

    def local(self, name: str, unit: str, description: str, getter: Callable[[], float]) -> None:
        """A Real local: readable with fmi2GetReal, but neither an output nor an initial
        unknown (so an importer's dependency graph does not hold it)."""
        self._declare(Real(name, causality=Causality.local,
                           variability=Variability.continuous,
                           initial=Initial.calculated, description=description,
                           getter=getter), unit, initial_unknown=False)

    def calculated_parameter(self, name: str, unit: str, description: str,
                             getter: Callable[[], float]) -> None:
        self._declare(Real(name, causality=Causality.calculatedParameter,
                           variability=Variability.fixed, initial=Initial.calculated,
                           description=description, getter=getter), unit)

    def output_block(self, name: str, size: int, unit: str, description: str,
                     values: Callable[[], np.ndarray], causality: str = "output",
                     width: int | None = None) -> None:
        """``size`` variables name[1] .. name[size] of ``causality`` (output,
        calculatedParameter or local), elements of the array ``values()``; with ``width``,
        a matrix in row-major order named name[i,j] (j = 1..width)."""
        first = len(self.vars)
        block = _Block(first, size, values)
        if FMI_VERSION == 3:  # one Float64 array variable: a vector, or rows x width
            self._block_of[first] = block
            shape = [size] if width is None else [size // width, width]
            kind = Causality[causality]
            variability = (Variability.fixed if kind == Causality.calculatedParameter
                           else Variability.continuous)
            self._declare(Real(name, causality=kind, variability=variability,
                               initial=Initial.calculated, description=description,
                               dimensions=[Dimension(start=str(n)) for n in shape],
                               getter=lambda: values().tolist()),
                          unit, initial_unknown=causality != "local")
            return
        self._block_of.update(dict.fromkeys(range(first, first + size), block))
        if self._compact:  # the value references taken, read through the block
            member = _Member(Causality[causality])
            self.vars.update(dict.fromkeys(range(first, first + size), member))
            return
        declare = {"output": self.output, "calculatedParameter": self.calculated_parameter,
                   "local": self.local}[causality]
        for i in range(size):
            index = f"{i // width + 1},{i % width + 1}" if width else f"{i + 1}"
            declare(f"{name}[{index}]", unit, f"{description} [{index}]", _element(values, i))

    def _declare(self, var: Real | Boolean | Integer | String, unit: str | None,
                 tunable: bool = False, initial_unknown: bool = True) -> None:
        if unit is not None and unit not in UNITS:
            raise KeyError(f"unit {unit!r} is not in fmi_slave.UNITS")
        self.register_variable(var, nested=False)
        if var.causality == Causality.parameter and var.variability == Variability.fixed:
            self._fixed.add(var.value_reference)
        if unit is not None:
            self._units[var.name] = unit
            if FMI_VERSION == 3:
                var.unit = unit
        if tunable:
            self._tunable.append(var.name)
        if var.initial == Initial.calculated and initial_unknown:
            self._calculated.append(var.value_reference)

    # -- the model ----------------------------------------------------------------
    def start(self) -> None:
        """Build the model from the parameters (called at exit of initialisation)."""
        raise NotImplementedError

    def advance(self, time: float, step: float) -> None:
        """Advance the model from ``time`` by ``step`` seconds."""
        raise NotImplementedError

    def check(self) -> list[str]:
        """Messages for invalid combinations of parameters (beyond each one's range)."""
        return []

    def model_state(self) -> dict:
        """Everything that evolves in time, for the FMU state."""
        raise NotImplementedError

    def restore_model_state(self, state: dict) -> None:
        raise NotImplementedError

    def finish(self) -> None:
        """Write what the model keeps for after the run (called at fmi2Terminate)."""

    # -- FMI ----------------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self._start_time = float(start_time)
        self._stop_time = None if stop_time is None else float(stop_time)

    def exit_initialization_mode(self) -> None:
        try:
            problems = [
                f"parameter {name} = {getattr(self, name)!r} is outside the allowed range "
                f"{allowed}" for name, allowed in self._ranges.items()
                if not allowed.contains(getattr(self, name))
            ]
            if not problems:
                problems = self.check()
            if problems:
                raise FmuError("; ".join(problems))
            self.start()
            self.started = True
            self._clock = self._start_time
        except Exception as error:  # every failure must reach the importer
            self.report(error)
            if FMI_VERSION == 3:  # no shim reads the latch: fmi3Fatal, the message logged
                raise

    def terminate(self) -> None:
        """fmi2Terminate: ``finish``. A failure is logged and raised: the importer gets
        fmi2Error and the instance can only be freed."""
        try:
            if self.started:
                self.finish()
        except Exception as error:
            self.report(error, "fmi2Terminate: ")
            raise

    def do_step(self, current_time: float, step_size: float) -> Any:
        """One communication step; refused (fmi2Error, logged, latched) before
        initialisation, after a failure, or from a point that does not continue the last
        step (to 1e-9 relative). A step shorter than SLIVER of the time it ends at is
        rounding (a remainder at an importer's stop time): accepted, the model unmoved."""
        try:
            if not self.started:
                raise FmuError("the FMU was not initialised (fmi2ExitInitializationMode)")
            if self.failed:
                raise FmuError("the FMU has failed; reset or free it")
            if abs(current_time - self._clock) > 1e-9 * max(1.0, abs(self._clock)):
                raise FmuError(f"the communication point does not continue the last step, "
                               f"which ended at t = {self._clock!r} s")
            if not (step_size > 0.0 and math.isfinite(step_size)):
                raise FmuError(f"communication step size {step_size!r} s is not a finite "
                               f"number > 0")
            if step_size > SLIVER * abs(current_time + step_size):
                self.advance(current_time, step_size)
            # else a rounding sliver (an importer's last step to its stop time): nothing moves
            self._clock = current_time + step_size
        except Exception as error:
            self.report(error, f"doStep at t = {current_time!r} s: ")
            return _STEP_FAILED
        return _STEP_DONE

    def _check_settable(self, vrs: list[int]) -> None:
        """Refuse (raise FmuError) a set of a fixed parameter after initialisation and of
        the failure latch."""
        if FAILED_FLAG in vrs:
            raise FmuError("failed is the FMU's own failure latch; an importer cannot set it")
        if self.started and not self._fixed.isdisjoint(vrs):
            names = [self.vars[vr].name for vr in vrs if vr in self._fixed]
            raise FmuError(f"parameter {', '.join(names)} is fixed: it cannot change after "
                           f"initialisation (reset the FMU, or instantiate another)")

    def _check_known(self, vrs: list[int], kind: type) -> None:
        """Refuse (raise FmuError) value references that name no ``kind`` variable."""
        unknown = [vr for vr in vrs if not isinstance(self.vars.get(vr), kind)]
        if unknown:
            raise FmuError(self._unknown(unknown, kind.__name__))

    def get_integer(self, vrs: list[int]) -> list[int]:
        self._check_known(vrs, Integer)
        return getattr(super(), _GET_INT)(vrs)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        self._check_known(vrs, Boolean)
        return getattr(super(), _GET_BOOL)(vrs)

    def get_string(self, vrs: list[int]) -> list[str]:
        self._check_known(vrs, String)
        return super().get_string(vrs)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._check_known(vrs, Integer)
        self._check_settable(vrs)
        getattr(super(), _SET_INT)(vrs, values)

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._check_known(vrs, Boolean)
        self._check_settable(vrs)
        getattr(super(), _SET_BOOL)(vrs, values)

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._check_known(vrs, String)
        self._check_settable(vrs)
        super().set_string(vrs, values)

    def report(self, error: Exception, context: str = "") -> None:
        """Log a failure with status fmi2Error and latch ``failed``."""
        detail = str(error) if isinstance(error, FmuError) else f"{type(error).__name__}: {error}"
        self.log(f"{self.instance_name}: {context}{detail}", Status.error)
        self.failed = True

    def get_real(self, vrs: list[int]) -> list[float]:
        """Values of ``vrs``; consecutive references into array outputs are slices of
        their arrays (each evaluated once). How to read a list of references is worked
        out on its first read and kept (an importer repeats the same lists)."""
        read = self._readers.get(key := tuple(vrs))
        if read is None:
            read = self._readers[key] = (self._reader3 if FMI_VERSION == 3 else
                                         self._reader)(key)
        return read()

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """Set ``vrs``; a run of consecutive references into one array input is one slice.
        A fixed parameter after initialisation, or an input or tunable parameter outside
        its range, is refused (nothing is set)."""
        write = self._writers.get(key := tuple(vrs))
        if write is None:
            write = self._writers[key] = (self._writer3 if FMI_VERSION == 3 else
                                          self._writer)(key)
        write(values)

    def _reader(self, vrs: tuple[int, ...]) -> Callable[[], list[float]]:
        """A function reading ``vrs``: getters of single variables, slices of arrays."""
        if len(self._readers) >= _PLANS_KEPT:
            self._readers.clear()
        unknown = [vr for vr in vrs if not isinstance(self.vars.get(vr), Real | _Member)]
        if unknown:
            raise FmuError(self._unknown(unknown, "Real"))
        parts: list[Callable[[], float] | tuple[Callable[[], np.ndarray], int, int]] = []
        for i, j, block in _runs(list(vrs), self._block_of):
            if block is None:
                parts.append(self.vars[vrs[i]].getter)
            else:
                parts.append((block.values, vrs[i] - block.first, vrs[i] - block.first + j - i))
        getters = [part for part in parts if not isinstance(part, tuple)]
        if len(getters) == len(parts):
            if len(getters) == 1:
                getter = getters[0]
                return lambda: [float(getter())]
            return lambda: [float(getter()) for getter in getters]
        if len(parts) == 1 and isinstance(parts[0], tuple):
            values, low, high = parts[0]
            return lambda: values()[low:high].tolist()

        def read() -> list[float]:
            out: list[float] = []
            for part in parts:
                if isinstance(part, tuple):
                    out.extend(part[0]()[part[1]:part[2]].tolist())
                else:
                    out.append(float(part()))
            return out
        return read

    def _writer(self, vrs: tuple[int, ...]) -> Callable[[list[float]], None]:
        """A function setting ``vrs`` after the checks ``set_real`` makes."""
        if len(self._writers) >= _PLANS_KEPT:
            self._writers.clear()
        refs = list(vrs)
        fixed = not self._fixed.isdisjoint(refs)
        self._check_known(refs, Real)
        checks = [(i, *self._set_ranges[vr]) for i, vr in enumerate(refs)
                  if vr in self._set_ranges]
        inputs = [(i, self.vars[vr].name) for i, vr in enumerate(refs)
                  if self.vars[vr].causality == Causality.input]
        parts: list[tuple[int | slice, Callable]] = []  # (where in values, its setter)
        for i, j, block in _runs(refs, self._input_block_of):
            if block is None:
                parts.append((i, self.vars[refs[i]].setter))
            else:
                offset = refs[i] - block.first
                parts.append((slice(i, j), _slice_setter(block, offset, offset + j - i)))

        def write(values: list[float]) -> None:
            if len(values) != len(refs):
                raise ValueError(f"{len(refs)} value references, {len(values)} values")
            if fixed and self.started:
                self._check_settable(refs)
            for i, name in inputs:
                if not math.isfinite(values[i]):
                    raise FmuError(f"input {name} = {values[i]!r} is not a finite number")
            for i, name, allowed, always in checks:
                if (always or self.started) and not allowed.contains(values[i]):
                    raise FmuError(f"{name} = {values[i]!r} is outside the allowed "
                                   f"range {allowed}")
            for where, setter in parts:
                setter(values[where])
        return write

    def _reader3(self, vrs: tuple[int, ...]) -> Callable[[], list[float]]:
        """FMI 3.0: a function reading ``vrs``, an array variable's values in one slice."""
        if len(self._readers) >= _PLANS_KEPT:
            self._readers.clear()
        self._check_known(list(vrs), Real)
        parts = [(self.vars[vr].getter, vr in self._block_of or vr in self._input_block_of)
                 for vr in vrs]
        if len(parts) == 1 and parts[0][1]:
            return parts[0][0]  # one array: its list

        def read() -> list[float]:
            out: list[float] = []
            for getter, array in parts:
                if array:
                    out.extend(getter())
                else:
                    out.append(float(getter()))
            return out
        return read

    def _writer3(self, vrs: tuple[int, ...]) -> Callable[[list[float]], None]:
        """FMI 3.0: a function setting ``vrs`` (an array input takes its size of
        ``values``) after the checks ``set_real`` makes."""
        if len(self._writers) >= _PLANS_KEPT:
            self._writers.clear()
        refs = list(vrs)
        self._check_known(refs, Real)
        fixed = not self._fixed.isdisjoint(refs)
        layout: list[tuple[int, int, int, _Block | None]] = []  # vr, values[low:high], array
        count = 0
        for vr in refs:
            block = self._input_block_of.get(vr)
            size = block.size if block is not None else 1
            layout.append((vr, count, count + size, block))
            count += size
        checks = [(low, *self._set_ranges[vr]) for vr, low, _, _ in layout
                  if vr in self._set_ranges]
        inputs = [(low, high, self.vars[vr].name) for vr, low, high, _ in layout
                  if self.vars[vr].causality == Causality.input]

        def write(values: list[float]) -> None:
            if len(values) != count:
                raise ValueError(f"{len(refs)} value references of {count} values, "
                                 f"{len(values)} values")
            if fixed and self.started:
                self._check_settable(refs)
            for low, high, name in inputs:
                bad = [v for v in values[low:high] if not math.isfinite(v)]
                if bad:
                    raise FmuError(f"input {name} = {bad[0]!r} is not a finite number")
            for i, name, allowed, always in checks:
                if (always or self.started) and not allowed.contains(values[i]):
                    raise FmuError(f"{name} = {values[i]!r} is outside the allowed "
                                   f"range {allowed}")
            for vr, low, high, block in layout:
                if block is not None:
                    block.values()[:] = values[low:high]
                else:
                    self.vars[vr].setter(values[low])
        return write

    def _unknown(self, refs: list[int], kind: str) -> str:
        """What is wrong with value references that name no ``kind`` variable."""
        mine = sorted(vr for vr, v in self.vars.items()
                      if type(v).__name__ == kind or (kind == "Real" and isinstance(v, _Member)))
        span = f"{mine[0]}..{mine[-1]}" if mine else "none"
        return (f"value reference(s) {', '.join(map(str, refs[:5]))}"
                f"{' ...' if len(refs) > 5 else ''} name no {kind} variable of this FMU "
                f"({len(mine)} {kind} variables, value references {span})")

    def _get_fmu_state(self) -> dict:
        return {
            "variables": {name: getattr(self, name) for name in self._tunable},
            "inputs": {name: array.copy() for name, array in self._input_arrays.items()},
            "failed": self.failed,
            "started": self.started,
            "clock": self._clock,
            "model": copy.deepcopy(self.model_state()) if self.started else None,
        }

    def _set_fmu_state(self, state: dict) -> None:
        if state["model"] is None and self.started:
            # saved before initialisation: the model built since is dropped, as if just instantiated
            log = self.log_queue
            self.__init__(  # type: ignore[misc]  # re-instantiated in place
                instance_name=self.instance_name, resources=self.resources, visible=self.visible)
            self.log_queue = log
        for name, value in state["variables"].items():
            setattr(self, name, value)
        for name, values in state["inputs"].items():
            self._input_arrays[name][:] = values
        self.failed, self.started, self._clock = state["failed"], state["started"], state["clock"]
        if state["model"] is not None:
            self.restore_model_state(copy.deepcopy(state["model"]))

    # -- model description --------------------------------------------------------
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        if FMI_VERSION == 3:
            return self._fmi3_xml(model_options or {})
        if self._compact:  # every element of the array outputs declared
            return type(self)(instance_name=self.instance_name, resources=self.resources,
                              visible=self.visible, compact=False).to_xml(model_options)
        root = super().to_xml(model_options or {})
        for variable in root.iter("ScalarVariable"):
            unit = self._units.get(variable.get("name"))
            if unit is not None:
                variable.find("Real").set("unit", unit)
        definitions = Element("UnitDefinitions")
        for unit in sorted(set(self._units.values())):
            element = SubElement(definitions, "Unit", name=unit)
            if UNITS[unit]:
                SubElement(element, "BaseUnit", {k: str(v) for k, v in UNITS[unit].items()})
        children = list(root)
        position = [c.tag for c in children].index("CoSimulation") + 1
        root.insert(position, definitions)
        structure = root.find("ModelStructure")
        index = {var.name: vr + 1 for vr, var in self.vars.items()}
        for unknown in structure.iter("Unknown"):  # the Outputs
            inputs = self.depends_on(self.vars[int(unknown.get("index")) - 1].name)
            unknown.set("dependencies", " ".join(str(index[i]) for i in inputs))
        if self._calculated:
            unknowns = SubElement(structure, "InitialUnknowns")
            for vr in sorted(self._calculated):
                SubElement(unknowns, "Unknown", index=str(vr + 1))
        return root

    def _fmi3_xml(self, model_options: dict[str, str]) -> Element:
        """FMI 3.0: pythonfmu3's description with the units defined and the outputs'
        dependencies (value references of the inputs each reads directly)."""
        self.units: dict[str, Any] = {}
        self.register_units([Unit(unit, **UNITS[unit])
                             for unit in sorted(set(self._units.values()))])
        root = super().to_xml(model_options)
        for unit in list(root.iter("Unit")):  # a unit of no SI dimension (1, dB): no BaseUnit
            for base in unit.findall("BaseUnit"):
                if not base.attrib:
                    unit.remove(base)
        index = {var.name: vr for vr, var in self.vars.items()}
        for output in root.find("ModelStructure").iter("Output"):
            name = self.vars[int(output.get("valueReference"))].name
            output.set("dependencies", " ".join(str(index[i]) for i in self.depends_on(name)))
        return root


# what do_step answers: FMI 2.0 a bool (pythonfmu: False is fmi2Discard, which the error
# shim turns into fmi2Error as ``failed`` is set), FMI 3.0 a step result with its status
_STEP_DONE: Any = Fmi3StepResult(status=Status.ok) if FMI_VERSION == 3 else True
_STEP_FAILED: Any = Fmi3StepResult(status=Status.error) if FMI_VERSION == 3 else False
if FMI_VERSION == 3:  # pythonfmu3's names of the calls
    PhysicsSlave.get_float64 = PhysicsSlave.get_real
    PhysicsSlave.set_float64 = PhysicsSlave.set_real
    PhysicsSlave.get_int32 = PhysicsSlave.get_integer
    PhysicsSlave.set_int32 = PhysicsSlave.set_integer
