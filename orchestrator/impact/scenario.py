"""Scenarios: declarative TOML files that describe one run and replay it exactly.

``load_scenario`` reads a [run] table (times in s), one table per component named after
it whose keys are that FMU's parameter names, and [[event]], [[input]] and [stop]; checks
every value against the FMU's own range (a ScenarioError names file, table and key),
copies the parameters given once (``SHARED``), and refuses, before anything is built, a
scenario too big to run (``_check_size``: plate modes, steps, memory) or whose values make
no sense together (``_check_plausible``). ``Scenario.resolved()`` writes back every
setting, defaults included: that file replays the run bit for bit. The format:
scenarios/README.md; what a run writes: docs/usage.md.
"""

from __future__ import annotations

import copy
import importlib
import math
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict, cast

import tomli_w

from fmus.modal_plate import CONTROL_POINTS
from orchestrator.cosim.manipulators import read_series
from orchestrator.cosim.ssp import Value

if TYPE_CHECKING:
    from fmus.fmi_slave import PhysicsSlave, Range
    from fmus.physics.materials import Plate

CONTROL_KEYS = tuple(key for point in CONTROL_POINTS for key in point)  # control_x, ...

COMPONENTS = {"contact": "SphereContact", "plate": "ModalPlate", "radiator": "AcousticRadiator"}
OPTIONAL = {"controller": "LmsController",  # in the system when the scenario has its table
            "sphere_radiator": "SphereRadiator"}
MODELS = {**COMPONENTS, **OPTIONAL}

# (table, key) given once -> where else it goes (a target table the scenario lacks: skipped)
SHARED = {
    ("plate", "youngs_modulus"): [("contact", "plate_youngs_modulus"),
                                  ("radiator", "youngs_modulus"), ("controller", "youngs_modulus")],
    ("plate", "poisson_ratio"): [("contact", "plate_poisson_ratio"),
                                 ("radiator", "poisson_ratio"), ("controller", "poisson_ratio")],
    **{("plate", key): [("radiator", key), ("controller", key), ("sphere_radiator", key)]
       for key in ("length_x", "length_y")},
    **{("plate", key): [("radiator", key), ("controller", key)] for key in (
        "thickness", "density", "loss_factor", "thesis_literal")},
    **{("plate", key): [("sphere_radiator", key)] for key in ("impact_x", "impact_y")},
    **{("contact", key): [("sphere_radiator", key)] for key in ("sphere_radius",
                                                                 "sphere_density")},
    ("plate", "acoustic_frequency_limit"): [("radiator", "acoustic_frequency_limit"),
                                            ("controller", "acoustic_frequency_limit")],
    **{("plate", key): [("controller", key)] for key in ("control_count", *CONTROL_KEYS)},
    **{("radiator", key): [("controller", key), ("sphere_radiator", key)] for key in (
        "receiver_radius", "sound_speed", "air_density", "receiver_count")},
}


class RunSettings(TypedDict):
    """A scenario's [run] table (times in s), every key given once it is checked."""

    name: str
    description: str
    stop_time: float
    macro_step: float
    fine_step: float
    output_interval: float
    figures: bool
    receivers: list[int]
    fmi_version: int  # of the FMUs the system runs: 2 or 3


class StopSettings(TypedDict, total=False):
    """A scenario's [stop] table, the keys given (``stops.StopConditions``' arguments)."""

    impacts: int
    sphere_energy_level: float  # dB re 1 pJ
    power_level: float  # dB re 1 pW


RUN_DEFAULTS: RunSettings = {
    "name": "impact",
    "description": "",
    "stop_time": 1.0,
    "macro_step": 2e-4,
    "fine_step": 1e-6,
    "output_interval": 2e-4,
    "figures": True,
    "receivers": [1],
    "fmi_version": 2,
}
FMI_VERSIONS = (2, 3)  # [run] fmi_version: the FMI 2.0 or the FMI 3.0 FMUs


INT32_MIN, INT32_MAX = -2**31, 2**31 - 1  # an FMI 2.0 Integer (fmi2Integer: int32)

# The size of a scenario, estimated before anything is built (``_check_size``; the limits:
# scenarios/README.md). The default plate keeps 5,748 modes below 500 kHz and a default
# 1 s run takes 5,000 macro steps, at most 1e6 fine ones, and about 0.15 GB (0.36 GB with
# a pressure record of 513 receivers, the study's full size).
MAX_MODES = 200_000  # plate modes below mode_frequency_limit: 35 times the default's
MAX_MEMORY = 8e9  # bytes, the estimate of what the models and the recorded series hold
MAX_MACRO_STEPS = 5_000_000  # stop_time / macro_step (and radiator sample periods): 1,000 s
MAX_FINE_STEPS = 1_000_000_000  # stop_time / fine_step, fine steps if always in contact: 1,000 s
PLATE_BYTES_PER_MODE = 1000  # ModalPlate: PlateModes 40 B, PlateDynamics 112 B, a step
# size's cached terms 160 B (2 or 3 sizes in a run), building one 200 B (measured: 0.5 kB)
ROW_BYTES = 150  # a recorded row's own cost beside its values (an array, a time, a list slot)
ELEMENTS_PER_WAVELENGTH = 6  # the Rayleigh sum's plate elements (docs/physics/radiation.md)
ELEMENTS_ACROSS = 10  # at least this many elements across the plate's smaller side
NAME_BYTES = 255  # a file name's longest (the run's folder is named after [run] name)

RUN_SHARED = {("controller", "sample_period"): "macro_step"}  # (table, key) -> [run] key
DRIVEN = {("plate", "prediction_step")}  # inputs the impact algorithm sets itself
INTERPOLATIONS = ("step", "linear")


class ScenarioError(ValueError):
    """A scenario file that cannot run; the message names the file, table and key."""


@dataclass(frozen=True)
class Parameter:
    """What a component parameter accepts: its type, default and allowed range."""

    type: type
    default: float | int | bool | str
    low: float = -math.inf
    high: float = math.inf
    closed: bool = False
    tunable: bool = False  # may change during a run (an input, or a tunable parameter)

    def check(self, value: object) -> str | None:
        """None if ``value`` is acceptable, else what is wrong with it and what is allowed."""
        if self.type is bool:
            return None if isinstance(value, bool) else f"= {value!r} must be true or false"
        if self.type is str:
            return None if isinstance(value, str) else f"= {value!r} must be a string"
        left, right = ("[", "]") if self.closed else ("(", ")")
        allowed = f"{left}{self._bound(self.low)}, {self._bound(self.high)}{right}"
        if isinstance(value, bool) or not isinstance(value, int | float) or (
                self.type is int and not isinstance(value, int)):
            kind = "a whole number" if self.type is int else "a number"
            return f"= {value!r} must be {kind} in {allowed}"
        if not _finite(value):  # nan, inf, or an integer too large for a float
            return f"= {value!r} is outside the allowed range {allowed}"
        inside = (self.low <= value <= self.high) if self.closed else (self.low < value < self.high)
        if not inside:
            fmi = (" (an FMI Integer is a 32-bit integer)" if self.fmi_integer
                   and not INT32_MIN <= value <= INT32_MAX else "")
            return f"= {value!r} is outside the allowed range {allowed}{fmi}"
        return None

    @property
    def fmi_integer(self) -> bool:
        """An FMU's Integer variable: its range lies within FMI's 32-bit Integer."""
        return self.type is int and self.low >= INT32_MIN and self.high <= INT32_MAX

    def _bound(self, bound: float) -> str:
        """A bound of the allowed range as a message gives it (an integer's exactly)."""
        if self.type is int and math.isfinite(bound):
            return str(int(bound))
        return f"{bound:g}"

    def convert(self, value: float | int | bool | str) -> float | int | bool | str:
        """A checked value in this parameter's type (an integer given for a Real: float)."""
        return float(value) if self.type is float else value


SLAVE_CLASSES = {"contact": ("sphere_contact", "SphereContact"),
                 "plate": ("modal_plate", "ModalPlate"),
                 "radiator": ("acoustic_radiator", "AcousticRadiator"),
                 "controller": ("lms_controller", "LmsController"),
                 "sphere_radiator": ("sphere_radiator", "SphereRadiator")}


def slave_class(table: str) -> type:
    """The pythonfmu slave class of a component (the FMU's source), its module imported
    only when asked for (the controller's imports scipy)."""
    module, name = SLAVE_CLASSES[table]
    return getattr(importlib.import_module(f"fmus.{module}"), name)


@cache
def _declared(table: str) -> PhysicsSlave:
    """An instance of a component's slave class as declared: every default (made once;
    compact, its array outputs without a variable per element; not to be changed)."""
    return slave_class(table)(instance_name="scenario", compact=True)


@cache
def component_parameters(table: str) -> dict[str, Parameter]:
    """The parameters of a component's FMU, read from its slave class (no FMU built)."""
    slave = _declared(table)
    parameters = {}
    for var in slave.vars.values():
        if var.causality is None or var.causality.name != "parameter":
            continue
        value = getattr(slave, var.name)
        allowed = slave._ranges.get(var.name)
        kind = next(t for t in (bool, int, str, float) if isinstance(value, t))
        parameters[var.name] = Parameter(kind, value, **_bounds(allowed, kind),
                                         tunable=var.variability.name == "tunable")
    return parameters


@cache
def component_inputs(table: str) -> dict[str, Parameter]:
    """The inputs of a component's FMU (array elements as name[k]), from its slave class."""
    slave = _declared(table)
    kinds = {"Real": float, "Integer": int, "Boolean": bool}
    inputs = {}
    for vr, var in slave.vars.items():
        if var.causality is None or var.causality.name != "input":
            continue
        kind = kinds[type(var).__name__]
        allowed = slave._set_ranges.get(vr, (None, None, None))[1]
        inputs[var.name] = Parameter(kind, kind(getattr(slave, var.name, 0)),
                                     **_bounds(allowed, kind), tunable=True)
    return inputs


def _bounds(allowed: Range | None, kind: type = float) -> dict[str, Any]:
    """A Parameter's ``low``, ``high`` and ``closed`` from a slave's declared range (none if
    it declares none: unbounded); an Integer's (``kind`` int) as a closed range of whole
    numbers within FMI's 32-bit Integer, INT32_MIN..INT32_MAX: a larger value would reach
    the FMU wrapped (4294967297 as 1)."""
    if kind is not int:
        return {"low": allowed.low, "high": allowed.high, "closed": allowed.closed} \
            if allowed else {}
    low, high, closed = (allowed.low, allowed.high, allowed.closed) if allowed else \
        (-math.inf, math.inf, True)
    if math.isfinite(low):
        low = math.ceil(low) if closed else math.floor(low) + 1
    if math.isfinite(high):
        high = math.floor(high) if closed else math.ceil(high) - 1
    return {"low": max(low, INT32_MIN), "high": min(high, INT32_MAX), "closed": True}


def _finite(value: float) -> bool:
    """True for a finite float, or an integer a float can hold."""
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond 1.8e308
        return False


def settable(table: str) -> dict[str, Parameter]:
    """What an event may set in a component during a run: its inputs (but those the
    impact algorithm sets) and its tunable parameters."""
    chosen = {name: p for name, p in component_parameters(table).items() if p.tunable}
    chosen.update((name, p) for name, p in component_inputs(table).items()
                  if (table, name) not in DRIVEN)
    return chosen


def _names(names: Iterable[str]) -> list[str]:
    """Sorted names for a message, the elements of an array as one name[k]."""
    return sorted({re.sub(r"\[\d+\]", "[k]", name) for name in names})


@dataclass
class Scenario:
    """A loaded, checked scenario: run settings and every FMU's parameter values."""

    run: RunSettings
    parameters: dict[str, dict[str, Value]]  # component -> name -> value
    source: Path | None = None
    given: dict[str, dict] = field(default_factory=dict)  # as written in the file
    events: list[tuple[float, dict[str, Value]]] = field(default_factory=list)
    # (time [s], {"component.variable": value}), in the file's order
    inputs: list[dict[str, str]] = field(default_factory=list)  # {file, interpolation}
    stop: StopSettings = field(default_factory=StopSettings)  # [stop] as given

    @property
    def name(self) -> str:
        return str(self.run["name"])

    @property
    def components(self) -> tuple[str, ...]:
        """The components of this scenario's system."""
        return tuple(self.parameters)

    def resolved(self) -> str:
        """TOML of every setting and parameter (but the control points beyond
        control_count): replays this run exactly."""
        tables: dict[str, Any] = {"run": self.run}
        for table in self.parameters:
            tables[table] = {k: v for k, v in self.parameters[table].items()
                             if not any((table, k) in copies for copies in SHARED.values())
                             and (table, k) not in RUN_SHARED}
        unused = CONTROL_POINTS[int(self.parameters["plate"]["control_count"]):]
        for key in (key for point in unused for key in point):  # they act on nothing
            del tables["plate"][key]
        events = []
        for time, values in self.events:
            event: dict = {"time": time}
            for name, value in values.items():
                component, _, variable = name.partition(".")
                event.setdefault(component, {})[variable] = value
            events.append(event)
        for key, entries in (("event", events), ("input", self.inputs), ("stop", self.stop)):
            if entries:
                tables[key] = entries
        return tomli_w.dumps(tables)


def read_toml(path: Path, what: str, error: type[Exception] = ValueError) -> dict:
    """The tables of a TOML file; ``error`` names a missing file as a ``what`` file, and a
    malformed one with the parser's line and column."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except tomllib.TOMLDecodeError as decode:
        raise error(f"{path}: not valid TOML: {decode}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file; raises ScenarioError naming what is wrong."""
    path = Path(path)
    return scenario_from_dict(read_toml(path, "scenario", ScenarioError), path)


def scenario_from_dict(data: dict, source: Path | None = None) -> Scenario:
    """Check a scenario given as nested tables (the parsed TOML)."""
    where = f"{source}: " if source else ""
    unknown = set(data) - {"run", *MODELS, "event", "input", "stop"}
    if unknown:
        raise ScenarioError(f"{where}unknown table(s) {sorted(unknown)}; allowed: "
                            f"{['run', *MODELS, 'event', 'input', 'stop']}")
    for key, kind in (("run", dict), *((t, dict) for t in MODELS), ("stop", dict),
                      ("event", list), ("input", list)):
        if not isinstance(data.get(key, kind()), kind):
            form = f"[[{key}]] tables" if kind is list else f"a [{key}] table"
            raise ScenarioError(f"{where}{key} = {data[key]!r} must be {form}")
    run: dict[str, Any] = dict(RUN_DEFAULTS)
    for key, value in data.get("run", {}).items():
        if key not in RUN_DEFAULTS:
            raise ScenarioError(f"{where}[run] unknown key {key!r}; allowed: "
                                f"{sorted(RUN_DEFAULTS)}")
        run[key] = value
    _check_run(run, where)
    parameters: dict[str, dict[str, Value]] = {}
    tables = [*COMPONENTS, *(t for t in OPTIONAL if t in data)]
    for table in tables:
        accepted = component_parameters(table)
        values = {name: p.default for name, p in accepted.items()}
        for key, value in data.get(table, {}).items():
            if key not in accepted:
                raise ScenarioError(f"{where}[{table}] unknown parameter {key!r}; "
                                    f"allowed: {sorted(accepted)}")
            if any((table, key) in copies for copies in SHARED.values()):
                origin = next(src for src, copies in SHARED.items() if (table, key) in copies)
                raise ScenarioError(f"{where}[{table}] {key} is set from [{origin[0]}] "
                                    f"{origin[1]}; give it there")
            if (table, key) in RUN_SHARED:
                raise ScenarioError(f"{where}[{table}] {key} is set from [run] "
                                    f"{RUN_SHARED[(table, key)]}; give it there")
            problem = accepted[key].check(value)
            if problem:
                raise ScenarioError(f"{where}[{table}] {key} {problem}")
            values[key] = accepted[key].convert(value)
        parameters[table] = values
    for (table, key), copies in SHARED.items():
        for target, target_key in copies:
            if target in parameters:
                parameters[target][target_key] = parameters[table][key]
    for (table, key), run_key in RUN_SHARED.items():
        if table in parameters:
            parameters[table][key] = run[run_key]
    _check_control_points(parameters["plate"], data.get("plate", {}), where)
    _check_size(parameters, run, data.get("plate", {}), where)
    _check_combinations(parameters, run, where)
    _check_plausible(parameters, where)
    count = parameters["radiator"]["receiver_count"]
    if max(run["receivers"]) > count:
        raise ScenarioError(f"{where}[run] receivers = {run['receivers']!r} must be distinct "
                            f"receiver numbers from 1 to [radiator] receiver_count = {count}")
    replayed: dict[str, str] = {}  # column -> the [[input]] table that replays it
    inputs = _inputs(data.get("input", []), tuple(parameters), replayed, where)
    events = _events(data.get("event", []), run, tuple(parameters), replayed, where)
    return Scenario(cast(RunSettings, run), parameters, source, data, events, inputs,
                    _stop(data.get("stop", {}), where))


def _events(given: list, run: dict, components: tuple[str, ...], replayed: dict[str, str],
            where: str) -> list[tuple[float, dict[str, Value]]]:
    """The checked [[event]] tables: (time [s], {"component.variable": value}); none may
    set a variable ``replayed`` from an input file."""
    events = []
    stop, step = run["stop_time"], run["macro_step"]
    for number, event in enumerate(given, start=1):
        label = f"{where}[[event]] {number}"
        if not isinstance(event, dict):
            raise ScenarioError(f"{label}: must be a table, got {event!r}")
        unknown = set(event) - {"time", *components}
        if unknown:
            raise ScenarioError(f"{label}: unknown key(s) {sorted(unknown)}; allowed: "
                                f"{['time', *components]}")
        time = event.get("time")
        if isinstance(time, bool) or not isinstance(time, int | float):
            raise ScenarioError(f"{label}: time = {time!r} must be a number of seconds, "
                                f"0 < time < [run] stop_time = {stop!r} s")
        if not 0 < time < stop:
            raise ScenarioError(f"{label}: time = {time!r} s is outside the run: allowed "
                                f"0 < time < [run] stop_time = {stop!r} s")
        n = time / step
        if abs(n - round(n)) > 1e-9 * n:
            raise ScenarioError(
                f"{label}: time = {time!r} s is off the macro grid: events take effect at "
                f"communication points, whole multiples of [run] macro_step = {step!r} s "
                f"(nearest: {math.floor(n) * step!r} s and {math.ceil(n) * step!r} s)")
        values = {}
        for table in (key for key in event if key != "time"):
            if not isinstance(event[table], dict):
                raise ScenarioError(f"{label}: {table} = {event[table]!r} must be a table "
                                    f"of {table}'s variables, e.g. {table}.name = value")
            accepted = settable(table)
            for key, value in event[table].items():
                if key not in accepted:
                    if key in component_parameters(table):
                        why = "is a fixed parameter: it cannot change during a run"
                    elif (table, key) in DRIVEN:
                        why = "is set by the impact algorithm"
                    else:
                        why = "is not a variable of this component"
                    raise ScenarioError(f"{label}: {table}.{key} {why}; settable: "
                                        f"{_names(accepted)}")
                problem = accepted[key].check(value)
                if problem:
                    raise ScenarioError(f"{label}: {table}.{key} {problem}")
                if f"{table}.{key}" in replayed:
                    raise ScenarioError(f"{label}: {table}.{key} is replayed from "
                                        f"{replayed[f'{table}.{key}']}; an event cannot set it")
                values[f"{table}.{key}"] = accepted[key].convert(value)
        if not values:
            raise ScenarioError(f"{label}: sets nothing; give component.variable = value")
        events.append((float(time), values))
    return events


def _inputs(given: list, components: tuple[str, ...], replayed: dict[str, str],
            where: str) -> list[dict[str, str]]:
    """The checked [[input]] tables: {file, interpolation}; each file is read now, and its
    columns entered in ``replayed`` (one file per input)."""
    inputs = []
    for number, table in enumerate(given, start=1):
        label = f"{where}[[input]] {number}"
        if not isinstance(table, dict):
            raise ScenarioError(f"{label}: must be a table, got {table!r}")
        unknown = set(table) - {"file", "interpolation"}
        if unknown:
            raise ScenarioError(f"{label}: unknown key(s) {sorted(unknown)}; allowed: "
                                f"['file', 'interpolation']")
        file, interpolation = table.get("file"), table.get("interpolation", "step")
        if not isinstance(file, str) or not file:
            raise ScenarioError(f"{label}: file = {file!r} must name a CSV file")
        if interpolation not in INTERPOLATIONS:
            raise ScenarioError(f"{label}: interpolation = {interpolation!r} must be one of "
                                f"{list(INTERPOLATIONS)}")
        try:
            names, _, _ = read_series(file)
        except (OSError, ValueError) as error:
            raise input_file_error(label, file, error) from None
        for name in names:
            component, _, variable = name.partition(".")
            accepted = component_inputs(component) if component in components else {}
            if variable not in accepted or (component, variable) in DRIVEN:
                choices = [f"{c}.{v}" for c in components for v in _names(component_inputs(c))
                           if (c, v) not in DRIVEN]
                raise ScenarioError(f"{label}: file = {file!r}: column {name!r} is not an "
                                    f"input of the scenario's components; allowed: {choices}")
            if name in replayed:
                raise ScenarioError(f"{label}: file = {file!r}: column {name!r} is already "
                                    f"replayed from {replayed[name]}")
            replayed[name] = f"[[input]] {number}"
        inputs.append({"file": file, "interpolation": interpolation})
    return inputs


def input_file_error(label: str, file: str, error: Exception) -> ScenarioError:
    """The error of an [[input]] table (``label``) whose ``file`` is refused with ``error``
    (a message that begins with the file's name)."""
    return ScenarioError(f"{label}: file = {file!r}: {str(error).removeprefix(f'{Path(file)}: ')}")


STOP = {"impacts": Parameter(int, 1, 1, math.inf, closed=True),
        "sphere_energy_level": Parameter(float, 0.0),  # dB re 1 pJ
        "power_level": Parameter(float, 0.0)}  # dB re 1 pW


def _stop(given: dict, where: str) -> StopSettings:
    """The checked [stop] table."""
    for key, value in given.items():
        if key not in STOP:
            raise ScenarioError(f"{where}[stop] unknown key {key!r}; allowed: {sorted(STOP)}")
        problem = STOP[key].check(value)
        if problem:
            raise ScenarioError(f"{where}[stop] {key} {problem}")
    return cast(StopSettings, {key: STOP[key].convert(value) for key, value in given.items()})


def _check_combinations(parameters: dict, run: dict, where: str) -> None:
    """What each FMU would refuse at initialisation, and steps the radiator cannot take."""
    slaves = {}
    for table in parameters:
        slave = slaves[table] = copy.copy(_declared(table))  # its own parameter values
        for key, value in parameters[table].items():
            setattr(slave, key, value)
        problems = slave.check()
        if problems:
            raise ScenarioError(f"{where}[{table}] " + "; ".join(problems))
    longest = parameters["contact"]["max_contact_step"]
    if run["fine_step"] > longest * (1.0 + 1e-9):
        raise ScenarioError(f"{where}[run] fine_step = {run['fine_step']!r} s must be at most "
                            f"[contact] max_contact_step = {longest!r} s: the contact steps "
                            f"at fine_step and refuses longer steps in contact")
    period = parameters["contact"]["drop_period"] / run["macro_step"]
    if period and abs(period - round(period)) > 1e-9 * period:
        raise ScenarioError(f"{where}[contact] drop_period = "
                            f"{parameters['contact']['drop_period']!r} s must be a whole "
                            f"multiple of [run] macro_step = {run['macro_step']!r} s (the sphere "
                            f"is released at a communication point)")
    if "controller" in parameters:
        _check_controller(run, where)
    longest = slaves["radiator"].max_step()
    if run["macro_step"] > longest:
        raise ScenarioError(f"{where}[run] macro_step = {run['macro_step']!r} s must not exceed "
                            f"{longest:g} s, the sound's travel time to the nearest receiver "
                            f"less one sample period")


# the [plate] keys the mode count depends on, with their units (for a message)
MODE_KEYS = {"length_x": "m", "length_y": "m", "thickness": "m", "density": "kg/m3",
             "youngs_modulus": "Pa", "poisson_ratio": "", "thesis_literal": ""}


def _plate(values: dict) -> Plate:
    """The Plate of a component's plate parameters (``declare_plate``'s)."""
    from fmus.physics.materials import Plate
    return Plate(values["length_x"], values["length_y"], values["thickness"],
                 values["density"], values["youngs_modulus"], values["poisson_ratio"],
                 values["loss_factor"], bool(values["thesis_literal"]))


def mode_count(plate: Plate, frequency: float) -> float:
    """How many modes ``plate_modes`` keeps below ``frequency`` (Hz), counted without
    enumerating them: omega_nm = c (k_n^2 + k_m^2) < omega, c = sqrt(B / (rho h)), with
    k_n = n pi / Lx, k_m = m pi / Ly: the number of m for each n, summed, in the same
    floating-point expression as ``plate_modes``; with more than 10^6 values of n, Weyl's
    estimate (the quarter ellipse's area less half its axes), a float. inf if the plate's
    wave speed is not a positive finite number."""
    speed = _wave_speed(plate)
    omega = 2.0 * math.pi * frequency
    if not (math.isfinite(speed) and speed > 0.0 and math.isfinite(omega / speed)):
        return math.inf
    kx, ky = math.pi / plate.length_x, math.pi / plate.length_y
    bound = omega / speed  # k_n^2 + k_m^2 below it
    if math.sqrt(bound) / kx > 1e6:
        return max(math.pi * bound / (4.0 * kx * ky)
                   - 0.5 * math.sqrt(bound) * (1.0 / kx + 1.0 / ky), 0.0)
    import numpy as np

    n = np.arange(1, int(math.sqrt(bound) / kx) + 2)
    rest = np.maximum(bound - (n * kx) ** 2, 0.0)
    m = np.floor(np.sqrt(rest) / ky) + 1.0  # the first m not kept, give or take one
    for _ in range(2):  # the exact boundary: plate_modes' own test
        m = np.where(speed * ((n * kx) ** 2 + (m * ky) ** 2) < omega, m + 1.0, m)
        m = np.where((m > 1.0) & (speed * ((n * kx) ** 2 + ((m - 1.0) * ky) ** 2) >= omega),
                     m - 1.0, m)
    return int(np.sum(m - 1.0))


def _wave_speed(plate: Plate) -> float:
    """sqrt(B / (rho h)) (m^2/s) of ``plate``: omega = it times the wavenumber squared (nan
    if it overflows)."""
    try:
        return math.sqrt(plate.bending_stiffness / plate.mass_per_area)
    except (OverflowError, ZeroDivisionError, ValueError):
        return math.nan


def _check_size(parameters: dict, run: dict, given_plate: dict, where: str) -> None:
    """Refuse a scenario too big to run, before anything is built: over MAX_MODES plate
    modes (ModalPlate keeps every mode below mode_frequency_limit), MAX_MACRO_STEPS or
    MAX_FINE_STEPS steps, or MAX_MEMORY bytes (``memory_estimate``); the message gives
    the numbers (scenarios/README.md)."""
    plate = parameters["plate"]
    physical = _plate(plate)
    material = "".join(f", {key} = {plate[key]!r}" + (f" {unit}" if unit else "")
                       for key, unit in MODE_KEYS.items() if key in given_plate)
    material = f" (with{material[1:]})" if material else ""
    speed = _wave_speed(physical)
    if not (math.isfinite(speed) and speed > 0.0):  # B = E h^3 / (12 (1 - nu^2)) overflows
        raise ScenarioError(                         # or vanishes in floating point
            f"{where}[plate] the plate{material} has no finite bending wave speed "
            f"sqrt(B / (rho h)) = {speed:g} m^2/s: its bending stiffness B = E h^3 / "
            f"(12 (1 - nu^2)) is not a positive finite number")
    modes = mode_count(physical, plate["mode_frequency_limit"])
    if modes > MAX_MODES:
        raise ScenarioError(
            f"{where}[plate] mode_frequency_limit = {plate['mode_frequency_limit']!r} Hz keeps "
            f"about {_count(modes)} modes of the plate{material}, about "
            f"{_gigabytes(modes * PLATE_BYTES_PER_MODE)} for the ModalPlate; the limit is "
            f"{MAX_MODES:,} modes (about {_gigabytes(MAX_MODES * PLATE_BYTES_PER_MODE)}): "
            f"lower mode_frequency_limit (the default plate keeps 5,748 below 500 kHz)")
    from fmus.modal_plate import ACOUSTIC_MODE_SLOTS
    acoustic = mode_count(physical, plate["acoustic_frequency_limit"])
    if acoustic > MAX_MODES:  # more than 24 are refused, but the FMUs' checks list them all
        raise ScenarioError(
            f"{where}[plate] acoustic_frequency_limit = {plate['acoustic_frequency_limit']!r} Hz"
            f" selects about {_count(acoustic)} modes of the plate{material}; at most "
            f"{ACOUSTIC_MODE_SLOTS} radiate, and it must not exceed mode_frequency_limit = "
            f"{plate['mode_frequency_limit']!r} Hz")
    stop = run["stop_time"]
    grids = [("[run] stop_time", "[run] macro_step", run["macro_step"], "macro steps",
              MAX_MACRO_STEPS),
             ("[run] stop_time", "[run] fine_step", run["fine_step"],
              "fine steps if the sphere stays in contact", MAX_FINE_STEPS),
             ("[run] stop_time", "[radiator] sample_period",
              parameters["radiator"]["sample_period"], "radiator sample periods",
              MAX_MACRO_STEPS)]
    if "sphere_radiator" in parameters:
        grids.append(("[run] stop_time", "[sphere_radiator] sample_period",
                      parameters["sphere_radiator"]["sample_period"],
                      "sphere radiator sample periods", MAX_FINE_STEPS))
    for _, key, step, what, limit in grids:
        steps = stop / step
        if steps > limit:
            raise ScenarioError(f"{where}[run] stop_time = {stop!r} s over {key} = {step!r} s "
                                f"gives {steps:.3g} {what}; the limit is {limit:,}")
    parts = memory_estimate(parameters, run, min(modes, MAX_MODES), acoustic)
    total = sum(size for size, _ in parts.values())
    if total > MAX_MEMORY:
        largest, (size, what) = max(parts.items(), key=lambda item: item[1][0])
        listed = ", ".join(f"{name} {_gigabytes(size)}" for name, (size, _) in parts.items())
        raise ScenarioError(f"{where}{what} needs about {_gigabytes(size)} for the {largest}: "
                            f"the run would need about {_gigabytes(total)} ({listed}); the limit "
                            f"is {_gigabytes(MAX_MEMORY)}")


def memory_estimate(parameters: dict, run: dict, modes: float, acoustic: float
                    ) -> dict[str, tuple[float, str]]:
    """What a run holds at its peak, in bytes, by part -> (bytes, the keys that set it, for
    a message): the plate's ``modes``, the radiator's ``acoustic`` modes (at most 24) in
    its kernel (built over every plate element and receiver) and its history (the sound's
    travel time in sample periods), the pressure record, the recorded series, and the
    sphere radiator's ring. From the code's arrays (fmus/physics/plate.py, radiation.py,
    acceleration_noise.py, acoustic_radiator.py; orchestrator/cosim/observers.py);
    the interpreter and its libraries (about 0.1 GB) are not counted."""
    from fmus.acoustic_radiator import QUADRATURE_SLOTS, RECEIVER_SLOTS
    from fmus.modal_plate import ACOUSTIC_MODE_SLOTS
    from fmus.physics.radiation import gauss_count

    radiator = parameters["radiator"]
    lx, ly = radiator["length_x"], radiator["length_y"]
    size, period = radiator["element_size"], radiator["sample_period"]
    c0, radius = radiator["sound_speed"], radiator["receiver_radius"]
    k = min(acoustic, ACOUSTIC_MODE_SLOTS)  # more is refused by the FMUs' checks
    receivers = min(radiator["receiver_count"], RECEIVER_SLOTS)
    elements = _ceil(lx / size - 1e-9) * _ceil(ly / size - 1e-9)
    diagonal = math.hypot(lx, ly)
    spread = diagonal / (c0 * period) + 2.0  # delay bins J: the delays to one receiver
    delay = max(radius - 0.5 * diagonal, 0.0) / (c0 * period)  # bulk delay D, samples
    # _build_kernel: 10 (R, I) float arrays, 8 (32, I, K) ones per receiver chunk, the
    # shapes (I, K); the kernel (K, J + 1, R) complex, 4 times (built, cached, loaded, block)
    kernel = (8.0 * elements * (10.0 * receivers + 8.0 * min(receivers, 32) * k + 3.0 * k)
              + 4 * 16.0 * k * (spread + 1.0) * receivers)
    history = 2 * 16.0 * k * (delay + spread + 16.0)  # (D + J + 16, K) complex, and a state's
    parts = {
        "plate modes": (modes * PLATE_BYTES_PER_MODE,
                        f"[plate] mode_frequency_limit = "
                        f"{parameters['plate']['mode_frequency_limit']!r} Hz ({_count(modes)} "
                        f"modes)"),
        "radiator kernel": (kernel, f"[radiator] element_size = {size!r} m ({_count(elements)} "
                                    f"plate elements) with receiver_count = {receivers}"),
        "radiator history": (history, f"[radiator] receiver_radius = {radius!r} m (a delay of "
                                      f"{delay:.3g} sample periods of {period!r} s)"),
    }
    stop, macro = run["stop_time"], run["macro_step"]
    if radiator["pressure_record_file"]:  # (R, n + 1) and (R, n, G), allocated at the start
        intervals = math.ceil(stop / period)
        nodes = min(gauss_count(4.0 * math.pi * radiator["acoustic_frequency_limit"] * period),
                    QUADRATURE_SLOTS)
        parts["pressure record"] = (
            8.0 * receivers * (intervals + 1) * (nodes + 1),
            f"[radiator] pressure_record_file with [run] stop_time = {stop!r} s "
            f"({intervals:,} sample periods x {receivers} receivers x {nodes + 1} values)")
    listened = len(run["receivers"]) * (2 if "sphere_radiator" in parameters else 1)
    rows = stop / macro  # contact: every macro step (more through contacts), acoustics fewer
    columns = (9 + 1) + (5 + listened) * macro / run["output_interval"]
    parts["recorded series"] = (
        rows * (2 * 8.0 * columns + 2 * ROW_BYTES),
        f"[run] stop_time = {stop!r} s over macro_step = {macro!r} s ({rows:.3g} rows)")
    if "sphere_radiator" in parameters:  # its ring: Y, Y', Y'' and a flag per sample
        sphere = parameters["sphere_radiator"]
        ring = (radius + diagonal) / (sphere["sound_speed"] * sphere["sample_period"])
        parts["sphere radiator"] = (25.0 * ring, f"[sphere_radiator] sample_period = "
                                                 f"{sphere['sample_period']!r} s with [radiator] "
                                                 f"receiver_radius = {radius!r} m")
    return parts


def _ceil(value: float) -> float:
    """The ceiling of a float, at least 1 (inf stays inf)."""
    return max(1.0, float(math.ceil(value))) if math.isfinite(value) else math.inf


def _count(count: float) -> str:
    """A count for a message: whole below a million, else two significant digits."""
    return f"{count:,.0f}" if count < 1e6 else f"{count:.2g}"


def _gigabytes(size: float) -> str:
    """Bytes as GB for a message."""
    gb = size / 1e9
    return f"{gb:.2g} GB" if gb < 10 else f"{gb:,.0f} GB"


def _check_plausible(parameters: dict, where: str) -> None:
    """Values each FMU accepts but that make no sense together: a sphere that does not
    fit over the plate at the impact point, plate elements too large for the radiated
    band, a pressure record that would overwrite a file."""
    plate, contact, radiator = (parameters[t] for t in ("plate", "contact", "radiator"))
    lx, ly, x, y = (plate[k] for k in ("length_x", "length_y", "impact_x", "impact_y"))
    room = min(x, lx - x, y, ly - y)  # the impact point's distance to the nearest edge
    if contact["sphere_radius"] > room + 1e-9 * max(lx, ly):  # round-off: 0.7 - 0.68 > 0.02
        raise ScenarioError(f"{where}[contact] sphere_radius = {contact['sphere_radius']!r} m "
                            f"must be at most {room:g} m, the distance from the impact point "
                            f"([plate] impact_x, impact_y = ({x!r}, {y!r}) m) to the nearest "
                            f"edge of the {lx:g} x {ly:g} m plate: the sphere must lie over "
                            f"the plate")
    frequency, c0 = radiator["acoustic_frequency_limit"], radiator["sound_speed"]
    acoustic = c0 / frequency / ELEMENTS_PER_WAVELENGTH
    wave_speed = _wave_speed(_plate(plate))
    bending = 2.0 * math.pi * math.sqrt(wave_speed / (2.0 * math.pi * frequency)) \
        / ELEMENTS_PER_WAVELENGTH
    across = min(lx, ly) / ELEMENTS_ACROSS
    largest = min(acoustic, bending, across)
    if radiator["element_size"] > largest:
        raise ScenarioError(
            f"{where}[radiator] element_size = {radiator['element_size']!r} m must be at most "
            f"{largest:.3g} m: a sixth of the acoustic wavelength ({acoustic:.3g} m) and of "
            f"the plate's bending wavelength ({bending:.3g} m) at [plate] "
            f"acoustic_frequency_limit = {frequency:g} Hz, the highest frequency radiated, "
            f"and the plate's smaller side / {ELEMENTS_ACROSS} ({across:.3g} m)")
    record = radiator["pressure_record_file"]
    if record and _plain_name_problem(record) is not None:  # a plain name: the run's folder
        from fmus.fmi_slave import file_parameter

        file, named = file_parameter("pressure_record_file", record)
        if file.exists():
            kind = "folder" if file.is_dir() else "file"
            raise ScenarioError(f"{where}[radiator] {named} names an existing {kind}: the run "
                                f"would overwrite it with its pressure record; give a file "
                                f"that does not exist, or a plain file name (written in the "
                                f"run's output folder)")


def _check_control_points(plate: dict, given: dict, where: str) -> None:
    """A control point given beyond ``control_count`` would not act: refused, not ignored."""
    count = plate["control_count"]
    for k, point in enumerate(CONTROL_POINTS[count:], start=count + 1):
        named = [key for key in point if key in given]
        if named:
            raise ScenarioError(f"{where}[plate] {', '.join(named)} given, but control_count = "
                                f"{count} uses control points 1 to {count} only; set "
                                f"control_count = {k} (at most {len(CONTROL_POINTS)}) to use "
                                f"control point {k}")


def _check_controller(run: dict, where: str) -> None:
    """The controller steps at the macro step, to the stop time."""
    T, steps = run["macro_step"], run["stop_time"] / run["macro_step"]
    if abs(steps - round(steps)) > 1e-9 * steps:
        raise ScenarioError(f"{where}[run] stop_time = {run['stop_time']!r} s must be a whole "
                            f"multiple of macro_step = {T!r} s: the controller steps at it")


def _check_run(run: dict, where: str) -> None:
    for key in ("stop_time", "macro_step", "fine_step", "output_interval"):
        value = run[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
                math.isfinite(value) and value > 0):
            raise ScenarioError(f"{where}[run] {key} = {value!r} must be a number > 0 (s)")
        run[key] = float(value)
    intervals = run["output_interval"] / run["macro_step"]
    if abs(intervals - round(intervals)) > 1e-9 or intervals < 0.5:
        raise ScenarioError(f"{where}[run] output_interval = {run['output_interval']!r} s must be "
                            f"a whole multiple of macro_step = {run['macro_step']!r} s (the "
                            f"radiator's outputs exist at macro steps)")
    ratio = run["macro_step"] / run["fine_step"]
    if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
        raise ScenarioError(f"{where}[run] macro_step = {run['macro_step']!r} s must be a whole "
                            f"multiple of fine_step = {run['fine_step']!r} s")
    for key in ("name", "description"):
        if not isinstance(run[key], str) or (key == "name" and not run[key]):
            raise ScenarioError(f"{where}[run] {key} = {run[key]!r} must be a "
                                f"{'non-empty ' if key == 'name' else ''}string")
    problem = _plain_name_problem(run["name"])
    if problem:
        raise ScenarioError(f"{where}[run] name = {run['name']!r} must be a plain name, the "
                            f"run's folder's (runs/<name>): {problem}")
    if not isinstance(run["figures"], bool):
        raise ScenarioError(f"{where}[run] figures = {run['figures']!r} must be true or false")
    if isinstance(run["fmi_version"], bool) or run["fmi_version"] not in FMI_VERSIONS:
        raise ScenarioError(f"{where}[run] fmi_version = {run['fmi_version']!r} must be one of "
                            f"{', '.join(map(str, FMI_VERSIONS))} (the FMI version of the FMUs "
                            f"the system runs)")
    run["fmi_version"] = int(run["fmi_version"])
    receivers = run["receivers"]
    from fmus.acoustic_radiator import RECEIVER_SLOTS
    if not (isinstance(receivers, list) and receivers and all(
            isinstance(r, int) and not isinstance(r, bool) and 1 <= r <= RECEIVER_SLOTS
            for r in receivers)) or len(set(receivers)) < len(receivers):
        twice = sorted({r for r in receivers if receivers.count(r) > 1}) \
            if isinstance(receivers, list) else []
        raise ScenarioError(f"{where}[run] receivers = {receivers!r} must be a non-empty list "
                            f"of distinct receiver numbers from 1 to {RECEIVER_SLOTS}, each at "
                            f"most [radiator] receiver_count (one column each)"
                            + (f"; given twice: {twice}" if twice else ""))


def _plain_name_problem(name: str) -> str | None:
    """What keeps ``name`` from being a plain file name (None: nothing): a path
    separator, ``.`` or ``..``, an absolute path, blank, a NUL, or too long."""
    if not name.strip():
        return "it is blank"
    if "/" in name or "\\" in name:
        return "it holds a path separator"
    if name in (".", ".."):
        return f"{name!r} names a folder, not a new one"
    if "\0" in name:
        return "it holds a NUL character"
    if len(name.encode("utf-8", "surrogatepass")) > NAME_BYTES:
        return f"it is longer than {NAME_BYTES} bytes"
    return None
