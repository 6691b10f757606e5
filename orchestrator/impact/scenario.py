"""Scenarios: declarative TOML files that describe one run and replay it exactly.

``load_scenario`` reads a [run] table (times in s), one table per component named after
it whose keys are that FMU's parameter names, and [[event]], [[input]] and [stop]; checks
every value against the FMU's own range (a ScenarioError names file, table and key) and
copies the parameters given once (``SHARED``). ``Scenario.resolved()`` writes back every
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

from orchestrator.cosim.manipulators import read_series
from orchestrator.cosim.ssp import Value

if TYPE_CHECKING:
    from fmus.fmi_slave import PhysicsSlave, Range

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
    **{("plate", key): [("controller", key)] for key in ("control_x", "control_y")},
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
}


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
        allowed = f"{left}{self.low:g}, {self.high:g}{right}"
        if isinstance(value, bool) or not isinstance(value, int | float) or (
                self.type is int and not isinstance(value, int)):
            kind = "a whole number" if self.type is int else "a number"
            return f"= {value!r} must be {kind} in {allowed}"
        inside = (self.low <= value <= self.high) if self.closed else (self.low < value < self.high)
        if not (math.isfinite(value) and inside):
            return f"= {value!r} is outside the allowed range {allowed}"
        return None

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
        parameters[var.name] = Parameter(kind, value, **_bounds(allowed),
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
        inputs[var.name] = Parameter(kind, kind(getattr(slave, var.name, 0)), **_bounds(allowed),
                                     tunable=True)
    return inputs


def _bounds(allowed: Range | None) -> dict[str, Any]:
    """A Parameter's ``low``, ``high`` and ``closed`` from a slave's declared range (none if
    it declares none: unbounded)."""
    return {"low": allowed.low, "high": allowed.high, "closed": allowed.closed} if allowed else {}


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
        """TOML of every setting and parameter: replays this run exactly."""
        tables: dict[str, Any] = {"run": self.run}
        for table in self.parameters:
            tables[table] = {k: v for k, v in self.parameters[table].items()
                             if not any((table, k) in copies for copies in SHARED.values())}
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
    _check_combinations(parameters, run, where)
    count = parameters["radiator"]["receiver_count"]
    if max(run["receivers"]) > count:
        raise ScenarioError(f"{where}[run] receivers = {run['receivers']!r} must be at most "
                            f"[radiator] receiver_count = {count}")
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
    if not isinstance(run["figures"], bool):
        raise ScenarioError(f"{where}[run] figures = {run['figures']!r} must be true or false")
    receivers = run["receivers"]
    if not (isinstance(receivers, list) and receivers and all(
            isinstance(r, int) and not isinstance(r, bool) and r >= 1 for r in receivers)):
        raise ScenarioError(f"{where}[run] receivers = {receivers!r} must be a non-empty list "
                            f"of receiver numbers >= 1")
