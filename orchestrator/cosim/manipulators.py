"""Manipulators: changes applied to a running system between its steps (libcosim's word).

Every algorithm calls the one interface, ``protocols.Manipulator``: ``start`` before the
system is initialised (start values), ``step_commencing`` before each step (after the
connected inputs are written: a manipulated input is never a connected one) and ``stop``
after each step (a reason given ends the run there, its results kept). Two kinds:

- :class:`InputSeries`: inputs replayed from a CSV time series in FMPy's layout (a
  "time" column, then one column per input), held (``step``) or interpolated
  (``linear``, Real inputs only) between its rows;
- :class:`TimeEvents`: inputs and tunable parameters set at given times.

A manipulated variable is a signal u(t) [s]. Before the step from t to t' it is given
u(t), or u(t') if its FMU reads it as its value at the step's end (``ahead``: the
ModalPlate's forces, linear between communication points), so that such a force equals
u at every communication point.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .protocols import Manipulator, RunningSystem
from .ssp import System, Value, split_name


def qualified_name(system: System, name: str) -> str:
    """'component.variable', a bare variable name allowed for a one-FMU system."""
    if len(system.components) == 1 and not name.startswith(f"{system.components[0].name}."):
        return f"{system.components[0].name}.{name}"
    return name


def read_series(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Column names, times (n,) [s] and values (n, m) of a CSV time series in FMPy's
    layout; FileNotFoundError or ValueError naming the file, line and column at fault."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with path.open(newline="") as file:
        reader = csv.reader(file)
        rows = [(reader.line_num, row) for row in reader if row]
    header = [name.strip() for name in rows[0][1]] if rows else []
    if len(rows) < 2 or len(header) < 2 or header[0] != "time":
        raise ValueError(f"{path}: expected a header \"time\",<input>,... and at least one row")
    names = header[1:]
    for name in names:
        if not name or names.count(name) > 1:
            raise ValueError(f"{path}: column {name!r} must be named, and once")
    data = np.zeros((len(rows) - 1, len(header)))
    for i, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise ValueError(f"{path}: line {line} has {len(row)} values; the header names "
                             f"{len(header)} columns")
        for j, cell in enumerate(row):
            try:
                data[i, j] = float(cell)
            except ValueError:
                data[i, j] = np.nan
            if not np.isfinite(data[i, j]):
                raise ValueError(f"{path}: line {line}, column {header[j]!r}: {cell!r} is not "
                                 f"a finite number")
    if np.any(np.diff(data[:, 0]) < 0):
        raise ValueError(f"{path}: the time column must not decrease")
    return names, data[:, 0], data[:, 1:]


def _set(system: RunningSystem, values: Mapping[str, Value]) -> None:
    """Set 'component.variable' values, one call per component."""
    by_component: dict[str, dict[str, Value]] = {}
    for name, value in values.items():
        component, variable = split_name(name)
        by_component.setdefault(component, {})[variable] = value
    for component, chosen in by_component.items():
        system.slaves[component].set_values(chosen)


class InputSeries(Manipulator):
    """Inputs of ``system`` replayed from the CSV file at ``path``: each column is an
    unconnected input, given its value at t, held from the last row at or before t or
    (``linear``) interpolated between rows; ``ahead`` names the inputs read at the step's
    end."""

    def __init__(self, path: str | Path, system: System, interpolation: str = "step",
                 ahead: Iterable[str] = ()) -> None:
        if interpolation not in ("step", "linear"):
            raise ValueError(f"interpolation {interpolation!r} must be 'step' or 'linear'")
        names, self.time, self.data = read_series(path)
        self.names = [qualified_name(system, name) for name in names]
        connected = {(c.end_component, c.end_variable): c for c in system.connections}
        self.types = []
        for name in self.names:
            component, variable = split_name(name)
            var = system.variable(component, variable)
            driver = connected.get((component, variable))
            if var.causality != "input" or driver is not None:
                why = (f"set from {driver.start_component}.{driver.start_variable}" if driver
                       else f"a {var.causality}, not an input")
                raise ValueError(f"{path}: column {name!r} is not an unconnected input ({why})")
            self.types.append(var.type)
        self.targets = tuple(self.names)
        self.interpolation = interpolation
        ahead = set(ahead)
        self.ahead = np.array([name in ahead for name in self.names], dtype=bool)

    def values(self, t: float) -> np.ndarray:
        """Every input's value at t s."""
        row = max(int(np.searchsorted(self.time, t, side="right")) - 1, 0)
        held = self.data[row].copy()
        if self.interpolation == "linear":
            for i, kind in enumerate(self.types):
                if kind == "Real":
                    held[i] = np.interp(t, self.time, self.data[:, i])
        return held

    def apply(self, system: RunningSystem, values: np.ndarray) -> None:
        """Set every input to its entry in ``values``, converted to its type."""
        typed = {name: float(value) if kind == "Real" else bool(value) if kind == "Boolean"
                 else int(round(value))
                 for name, kind, value in zip(self.names, self.types, values, strict=True)}
        _set(system, typed)

    def start(self, system: RunningSystem, time: float) -> None:
        self.apply(system, self.values(time))

    def step_commencing(self, system: RunningSystem, time: float, end: float) -> None:
        values = self.values(time)
        if self.ahead.any():
            values[self.ahead] = self.values(end)[self.ahead]
        self.apply(system, values)


class TimeEvents(Manipulator):
    """Values set once each at given times: ``events`` are (time [s], {'component.variable':
    value}); a value is set before the step that begins at its time, or, for a variable in
    ``ahead``, before the step that ends then."""

    def __init__(self, events: Sequence[tuple[float, Mapping[str, Value]]],
                 ahead: Iterable[str] = ()) -> None:
        self.events = sorted(((time, name, value) for time, values in events
                              for name, value in values.items()), key=lambda event: event[0])
        self.targets = tuple(dict.fromkeys(name for _, name, _ in self.events))
        self.ahead = frozenset(ahead)
        self._pending = list(self.events)

    def start(self, system: RunningSystem, time: float) -> None:
        self._pending = list(self.events)

    def step_commencing(self, system: RunningSystem, time: float, end: float) -> None:
        slack = 1e-9 * (end - time)
        due = [event for event in self._pending
               if event[0] <= (end if event[1] in self.ahead else time) + slack]
        if due:
            _set(system, {name: value for _, name, value in due})
            self._pending = [event for event in self._pending if event not in due]
