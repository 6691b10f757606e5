"""The generic master (``impactnoise simulate``): any FMI 2.0 Co-Simulation FMU or SSP
system, ours or anyone's, stepped at a fixed step by Jacobi or Gauss-Seidel.

Stop time and step come from the command line, else the SSP's DefaultExperiment (and
its base step), else the FMU's DefaultExperiment, else DEFAULT_STOP and DEFAULT_STEPS
steps. Inputs can be replayed from a CSV time series in FMPy's layout (a "time" column,
then one column per input), held (``step``) or interpolated (``linear``, Real inputs
only) between its rows. Outputs of every type are recorded, Integers, Booleans and
Enumerations as integers, Strings as text; the results go to ``results.csv`` (FMPy's
layout) and ``results.mat`` (Dymola's, numbers only).
"""

from __future__ import annotations

import csv
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .algorithms import FixedStepAlgorithm, SystemInstance
from .errors import FmuFileError
from .observers import MemoryObserver, write_dymola_mat
from .ssp import Component, System, model_description, read_system, split_name

DEFAULT_STOP = 1.0  # s, when neither the system nor its FMUs give a stop time
DEFAULT_STEPS = 500  # steps of a run whose step size nobody gives
NUMERIC = ("Real", "Integer", "Boolean", "Enumeration")


@dataclass
class Simulation:
    """What ``simulate`` did: times (s) and each recorded variable's samples, the stop
    time, step and algorithm used with where they came from, and the output files."""

    time: np.ndarray
    values: dict[str, list]
    stop_time: float
    step_size: float
    algorithm: str
    sources: dict[str, str]
    files: list[Path] = field(default_factory=list)
    ended: str | None = None  # why the run ended before the stop time, if it did


def load_target(path: str | Path) -> System:
    """The system of an FMU (one component) or an SSP archive; anything else is refused
    before it is read, with one line saying what was expected."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    kind = path.suffix.lower()
    if kind not in (".fmu", ".ssp"):
        raise ValueError(f"{path}: expected an FMU (.fmu) or an SSP archive (.ssp), not "
                         f"{'a ' + kind + ' file' if kind else 'a file without extension'}")
    if not zipfile.is_zipfile(path):
        raise FmuFileError(f"{path}: not a zip archive, as every {kind} file is")
    if kind == ".ssp":
        return read_system(path)
    md = model_description(path)
    if md.coSimulation is None:
        raise FmuFileError(f"{path}: not an FMI 2.0 Co-Simulation FMU")
    experiment = md.defaultExperiment
    return System(name=md.modelName, components=[Component(md.coSimulation.modelIdentifier,
                                                           path)],
                  start_time=float(experiment.startTime or 0.0) if experiment else 0.0,
                  stop_time=float(experiment.stopTime) if experiment and
                  experiment.stopTime is not None else None)


def _experiment(system: System, stop: float | None, step: float | None
                ) -> tuple[float, float, dict[str, str]]:
    """Stop time and step (s), and where each came from."""
    sources = {}
    experiments = [model_description(c.source).defaultExperiment for c in system.components]
    if stop is not None:
        sources["stop"] = "the command line"
    elif system.stop_time is not None:
        stop, sources["stop"] = system.stop_time, "the system's DefaultExperiment"
    else:
        stop, sources["stop"] = DEFAULT_STOP, f"the default ({DEFAULT_STOP:g} s)"
    if step is not None:
        sources["step"] = "the command line"
    elif system.base_step_size:
        step, sources["step"] = system.base_step_size, "the system's base step"
    elif any(e is not None and e.stepSize for e in experiments):
        step = min(float(e.stepSize) for e in experiments if e is not None and e.stepSize)
        sources["step"] = "the FMUs' DefaultExperiment"
    else:
        step = (stop - system.start_time) / DEFAULT_STEPS
        sources["step"] = f"the default ({DEFAULT_STEPS} steps)"
    for name, value in (("stop time", stop), ("step", step)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r} s must be a finite number > 0")
    if stop <= system.start_time:
        raise ValueError(f"stop time = {stop!r} s must be after the start time "
                         f"{system.start_time!r} s")
    return float(stop), float(step), sources


def _qualified(system: System, name: str) -> str:
    """'component.variable', a bare variable name allowed for a one-FMU system."""
    if len(system.components) == 1 and not name.startswith(f"{system.components[0].name}."):
        return f"{system.components[0].name}.{name}"
    return name


def _variables(system: System, names: Sequence[str] | None) -> list[tuple[str, str]]:
    """(qualified name, type) of the variables to record: every output by default."""
    if names is None:
        return [(f"{c.name}.{v.name}", v.type) for c in system.components
                for v in model_description(c.source).modelVariables if v.causality == "output"]
    chosen = []
    for name in names:
        qualified = _qualified(system, name)
        component, variable = split_name(qualified)
        chosen.append((qualified, system.variable(component, variable).type))
    return chosen


class InputSeries:
    """Inputs replayed from a CSV file (FMPy's layout): ``apply(instance, t)`` sets each
    to its value at t s, held from the last row at or before t, or linear in between."""

    def __init__(self, path: str | Path, system: System, interpolation: str = "step") -> None:
        if interpolation not in ("step", "linear"):
            raise ValueError(f"interpolation {interpolation!r} must be 'step' or 'linear'")
        path = Path(path)
        with path.open(newline="") as file:
            rows = list(csv.reader(file))
        if len(rows) < 2 or rows[0][0].strip() != "time":
            raise ValueError(f"{path}: expected a header \"time\",<input>,... and at least "
                             f"one row")
        self.names = [_qualified(system, n.strip()) for n in rows[0][1:]]
        data = np.array([[float(x) for x in row] for row in rows[1:] if row], dtype=float)
        self.time, self.data = data[:, 0], data[:, 1:]
        if np.any(np.diff(self.time) < 0):
            raise ValueError(f"{path}: the time column must not decrease")
        connected = {(c.end_component, c.end_variable) for c in system.connections}
        self.types = []
        for name in self.names:
            component, variable = split_name(name)
            var = system.variable(component, variable)
            if var.causality != "input" or (component, variable) in connected:
                raise ValueError(f"{path}: column {name!r} is not an unconnected input")
            self.types.append(var.type)
        self.interpolation = interpolation

    def values(self, t: float) -> np.ndarray:
        """Every input's value at t s."""
        row = max(int(np.searchsorted(self.time, t, side="right")) - 1, 0)
        held = self.data[row].copy()
        if self.interpolation == "linear":
            for i, kind in enumerate(self.types):
                if kind == "Real":
                    held[i] = np.interp(t, self.time, self.data[:, i])
        return held

    def apply(self, instance: SystemInstance, t: float) -> None:
        values = self.values(t)
        for name, kind, value in zip(self.names, self.types, values, strict=True):
            component, variable = split_name(name)
            typed = float(value) if kind == "Real" else bool(value) if kind == "Boolean" \
                else int(round(value))
            instance.slaves[component].set_values({variable: typed})


class ReplayAlgorithm(FixedStepAlgorithm):
    """The fixed-step master with inputs replayed from an ``InputSeries`` at the start of
    every step (after the connected inputs are written)."""

    def __init__(self, step_size: float, scheme: str, series: InputSeries | None) -> None:
        super().__init__(step_size, scheme)
        self.series = series

    def setup(self, system: SystemInstance, start_time: float, stop_time: float) -> None:
        super().setup(system, start_time, stop_time)
        if self.series is not None:
            self.series.apply(system, start_time)

    def step(self, system: SystemInstance, time: float) -> float:
        if self.series is not None:
            self.series.apply(system, time)
        return super().step(system, time)


def simulate(path: str | Path, stop: float | None = None, step: float | None = None,
             algorithm: str = "jacobi", inputs: str | Path | None = None,
             interpolation: str = "step", outputs: Sequence[str] | None = None,
             folder: str | Path | None = None) -> Simulation:
    """Run the FMU or SSP at ``path``; with ``folder`` write results.csv and results.mat
    there (also when the run fails: what was computed is kept)."""
    system = load_target(path)
    stop, step, sources = _experiment(system, stop, step)
    series = InputSeries(inputs, system, interpolation) if inputs is not None else None
    chosen = _variables(system, outputs)
    observer = MemoryObserver([name for name, _ in chosen])
    simulation = Simulation(np.zeros(0), {}, stop, step, algorithm, sources)
    master = ReplayAlgorithm(step, algorithm, series)
    try:
        master.run(system, stop, [observer])
        if master.terminated is not None:
            simulation.ended = (f"{master.terminated.component} asks to terminate at t = "
                                f"{master.terminated.time!r} s (fmi2Discard, fmi2Terminated)")
    finally:
        _collect(simulation, observer, chosen)
        if folder is not None:
            simulation.files = _write(simulation, chosen, Path(folder))
    return simulation


def _collect(simulation: Simulation, observer: MemoryObserver,
             chosen: Sequence[tuple[str, str]]) -> None:
    """The observer's samples by variable, each in its own type."""
    simulation.time = observer.time
    convert = {"Integer": int, "Enumeration": int, "Boolean": bool, "Real": float, "String": str}
    values = observer.values
    for column, (name, kind) in enumerate(chosen):
        simulation.values[name] = [convert[kind](v) for v in values[:, column]]


def _write(simulation: Simulation, chosen: Sequence[tuple[str, str]], folder: Path
           ) -> list[Path]:
    """results.csv (every variable; integers as integers, text quoted) and results.mat."""
    folder.mkdir(parents=True, exist_ok=True)
    names = [name for name, _ in chosen if name in simulation.values]
    table = folder / "results.csv"
    with table.open("w", newline="") as file:
        writer = csv.writer(file, quoting=csv.QUOTE_NONNUMERIC)
        writer.writerow(["time", *names])
        for i, t in enumerate(simulation.time):
            row = [float(t)]
            for name in names:
                value = simulation.values[name][i]
                row.append(int(value) if isinstance(value, bool) else value)
            writer.writerow(row)
    files = [table]
    kinds = dict(chosen)
    numbers = [name for name in names if kinds[name] in NUMERIC]
    if numbers and simulation.time.size:
        values = np.column_stack([np.asarray(simulation.values[n], dtype=float) for n in numbers])
        files.append(write_dymola_mat(folder / "results.mat", simulation.time, values, numbers,
                                      [""] * len(numbers), [False] * len(numbers)))
    return files


def describe(simulation: Simulation) -> str:
    """Two lines for the console: what ran and what was written."""
    where = ", ".join(f"{key} from {value}" for key, value in simulation.sources.items())
    end = float(simulation.time[-1]) if simulation.time.size else math.nan
    lines = [f"simulated to t = {end:g} s (stop {simulation.stop_time:g} s, step "
             f"{simulation.step_size:g} s, {simulation.algorithm}; {where})"]
    if simulation.ended:
        lines.append(f"ended early: {simulation.ended}")
    lines += [f"wrote {path}" for path in simulation.files]
    return "\n".join(lines) + "\n"
