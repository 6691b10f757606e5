"""The generic master (``impactnoise simulate``): any FMI 2.0 or 3.0 Co-Simulation FMU or
SSP system, ours or anyone's, stepped at a fixed step by Jacobi or Gauss-Seidel.

Stop time and step come from the command line, else the SSP's DefaultExperiment (and
its base step), else the FMU's DefaultExperiment, else DEFAULT_STOP and DEFAULT_STEPS
steps. Inputs can be replayed from a CSV time series in FMPy's layout (a "time" column,
then one column per input), held (``step``) or interpolated (``linear``, Real inputs
only) between its rows, each set to its value at the start of every step
(``orchestrator.cosim.manipulators.InputSeries``). Outputs of every type are recorded,
Integers, Booleans and Enumerations as integers, Strings as text; the results go to
``results.csv`` (FMPy's layout) and ``results.mat`` (Dymola's, numbers only).
"""

from __future__ import annotations

import csv
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .algorithms import FixedStepAlgorithm
from .errors import FmuFileError
from .manipulators import InputSeries, qualified_name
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
        raise FmuFileError(f"{path}: not an FMI 2.0 or 3.0 Co-Simulation FMU")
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


def _variables(system: System, names: Sequence[str] | None) -> list[tuple[str, str]]:
    """(qualified name, type) of the variables to record: every output by default."""
    if names is None:
        return [(f"{c.name}.{v.name}", v.type) for c in system.components
                for v in model_description(c.source).modelVariables if v.causality == "output"]
    chosen = []
    for name in names:
        qualified = qualified_name(system, name)
        component, variable = split_name(qualified)
        chosen.append((qualified, system.variable(component, variable).type))
    return chosen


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
    master = FixedStepAlgorithm(step, algorithm)
    try:
        master.run(system, stop, [observer], manipulators=[series] if series else ())
        if master.terminated is not None:
            request = master.terminated
            at = request.time if request.reached is None else request.reached
            simulation.ended = (f"{request.component} asks to terminate at t = {at!r} s "
                                f"(fmi2Discard, fmi2Terminated)")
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
