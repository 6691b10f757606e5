"""Observers: record chosen variables at chosen intervals, in memory, CSV or MAT v4.

Variables are named 'component.variable'. An observer is started with the running
slaves, asked to ``observe(t)`` after every communication point (it samples only when
its interval is due), and closed in every path, so a failed run leaves the samples up
to the failure time on disk.

CSV: FMPy's layout (quoted header ``"time","comp.var"``, full precision via repr).
MAT: Dymola's v4 result layout (Aclass, name, description, dataInfo, data_1 for
parameters, data_2 for time series), read by DyMat and Modelica tools, and back by
``read_dymola_mat``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np

from .errors import ModelError
from .protocols import Handle, Slave
from .ssp import Value, split_name

if TYPE_CHECKING:
    from tqdm import tqdm

_TIME_TOL = 1e-9  # relative to the interval: a sample counts as due this much early


class Observer(ABC):
    """Samples ``variables`` every ``interval`` seconds (every call when None)."""

    def __init__(self, variables: Sequence[str], interval: float | None = None) -> None:
        if interval is not None and interval <= 0:
            raise ValueError(f"observer interval must be positive, got {interval!r}")
        self.names = tuple(variables)
        self.interval = interval
        self._reads: list[tuple[Callable[[], Sequence | np.ndarray], np.ndarray]] = []
        self._row = np.zeros(len(self.names))
        self._start = 0.0
        self._next = -math.inf
        self._last: float | None = None
        self._slaves: Mapping[str, Slave] = {}

    def start(self, slaves: Mapping[str, Slave], time: float,
              handle: Callable[[str, Sequence[str]], Handle] | None = None) -> None:
        """Resolve the variables to cached handles (``handle(component, names)``, the
        running system's, shares its reads; a new handle of each slave by default), open
        the sink, sample time [s]."""
        self._slaves = slaves
        groups: dict[tuple[str, str], list[int]] = {}
        for column, qualified in enumerate(self.names):
            component, variable = split_name(qualified)
            if component not in slaves:
                raise ModelError(f"observer: no component named {component!r} ({qualified})")
            var_type = slaves[component].variable(variable).type
            groups.setdefault((component, var_type), []).append(column)
        self._reads = []  # (read() -> the values, their columns), one per slave and type
        for (comp, var_type), columns in groups.items():
            names = [split_name(self.names[c])[1] for c in columns]
            read: Callable[[], Sequence | np.ndarray]
            if var_type == "String":  # read by name, kept as text
                self._row = self._row.astype(object)
                read = partial(_text, slaves[comp], names)
            else:
                read = (handle(comp, names) if handle else slaves[comp].handle(names)).get
            self._reads.append((read, np.array(columns, dtype=np.intp)))
        self._start = time
        self._next = -math.inf
        self._last = None
        self._open()
        self.observe(time)

    def observe(self, time: float, final: bool = False) -> None:
        """Sample at time [s] if the interval is due (and time is new); ``final``
        samples the end of the run whatever the interval."""
        if (time < self._next and not final) or (self._last is not None and time <= self._last):
            return
        for read, columns in self._reads:
            self._row[columns] = read()
        self._record(time, self._row)
        self._last = time
        if self.interval is not None:
            k = math.floor((time - self._start) / self.interval + _TIME_TOL) + 1
            self._next = self._start + (k - _TIME_TOL) * self.interval

    def describe(self, qualified: str) -> str:
        """The model description text of a 'component.variable' (empty if none)."""
        component, variable = split_name(qualified)
        return self._slaves[component].variable(variable).description or ""

    def is_parameter(self, qualified: str) -> bool:
        """True for a fixed or constant parameter (constant over the run)."""
        component, variable = split_name(qualified)
        var = self._slaves[component].variable(variable)
        return var.causality == "parameter" and var.variability in ("fixed", "constant")

    def __getstate__(self) -> dict:
        """Settings and samples without the links to the slaves (for another process)."""
        return {**self.__dict__, "_reads": [], "_slaves": {}}

    @abstractmethod
    def _open(self) -> None:
        """Prepare the sink (called by start)."""

    @abstractmethod
    def _record(self, time: float, row: np.ndarray) -> None:
        """Store one sample: time [s] and the row of values (reused buffer)."""

    @abstractmethod
    def close(self) -> None:
        """Flush and close the sink; safe to call more than once."""


def _text(slave: Slave, names: Sequence[str]) -> list[Value]:
    """String variables of a slave, in ``names`` order."""
    values = slave.get_values(names)
    return [values[name] for name in names]


class MemoryObserver(Observer):
    """Keeps the samples in memory: ``time`` (n,), ``values`` (n, m), ``self[name]``."""

    def __init__(self, variables: Sequence[str], interval: float | None = None) -> None:
        super().__init__(variables, interval)
        self._open()  # empty, readable even if the run fails before it starts

    def _open(self) -> None:
        self._times: list[float] = []
        self._rows: list[np.ndarray] = []

    def _record(self, time: float, row: np.ndarray) -> None:
        self._times.append(time)
        self._rows.append(row.copy())

    def close(self) -> None:
        """Nothing to flush: the samples stay readable."""

    @property
    def time(self) -> np.ndarray:
        """Sample times [s]."""
        return np.array(self._times)

    @property
    def values(self) -> np.ndarray:
        """Samples, one row per time, one column per variable (float64; objects if a
        String variable is recorded)."""
        return np.array(self._rows).reshape(len(self._rows), len(self.names))

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]


class ProgressObserver(Observer):
    """A progress bar on stderr: simulated time, its rate and the time left."""

    def __init__(self, stop_time: float, steps: int = 200) -> None:
        super().__init__((), stop_time / steps)
        self.stop_time = stop_time
        self._bar: tqdm | None = None

    def _open(self) -> None:
        from tqdm import tqdm

        self._bar = tqdm(total=self.stop_time, unit="s", unit_scale=True, desc="simulated",
                         bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s "
                         "[{elapsed}<{remaining}, {rate_fmt}]")

    def _record(self, time: float, row: np.ndarray) -> None:
        assert self._bar is not None, "recorded between _open and close"
        self._bar.update(time - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class CsvObserver(Observer):
    """Writes samples to a CSV file as FMPy does, at full double precision."""

    def __init__(
        self, path: str | Path, variables: Sequence[str], interval: float | None = None
    ) -> None:
        super().__init__(variables, interval)
        self.path = Path(path)
        self._file: IO[str] | None = None

    def _open(self) -> None:
        self._file = self.path.open("w", newline="")
        self._file.write(",".join(f'"{n}"' for n in ("time", *self.names)) + "\n")

    def _record(self, time: float, row: np.ndarray) -> None:
        assert self._file is not None, "recorded between _open and close"
        self._file.write(",".join(map(repr, (float(time), *row.tolist()))) + "\n")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class MatObserver(MemoryObserver):
    """Writes a Dymola-layout MAT v4 result file on close (also after a failure).

    Fixed/constant parameters go to data_1 (values at start and end), all other
    variables to data_2, with the time in the first row of each block.
    """

    def __init__(
        self, path: str | Path, variables: Sequence[str], interval: float | None = None
    ) -> None:
        super().__init__(variables, interval)
        self.path = Path(path)
        self._written = True

    def _open(self) -> None:
        super()._open()
        self._written = False

    def close(self) -> None:
        if self._written:
            return
        self._written = True
        write_dymola_mat(
            self.path,
            self.time,
            self.values,
            self.names,
            [self.describe(n) for n in self.names],
            [self.is_parameter(n) for n in self.names],
        )


def write_dymola_mat(
    path: str | Path,
    time: np.ndarray,
    values: np.ndarray,
    names: Sequence[str],
    descriptions: Sequence[str],
    parameters: Sequence[bool],
) -> Path:
    """Write a Dymola 'binTrans' MAT v4 file: time (n,) [s], values (n, m)."""
    import scipy.io  # here: its import would slow every run's start-up
    time = np.asarray(time, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(time), len(names))
    span = time[[0, -1]] if len(time) else np.zeros(2)
    info = [[0, 1, 0, -1]]
    data_1, data_2 = [span], [time]
    for column, is_param in enumerate(parameters):
        series = values[:, column]
        if is_param:
            data_1.append(series[[0, -1]] if len(series) else np.zeros(2))
            info.append([1, len(data_1), 0, 0])
        else:
            data_2.append(series)
            info.append([2, len(data_2), 0, -1])
    scipy.io.savemat(
        str(path),
        {
            "Aclass": np.ascontiguousarray(_char_matrix(["Atrajectory", "1.1", "", "binTrans"]).T),
            "name": _char_matrix(["Time", *names]),
            "description": _char_matrix(["Time in [s]", *descriptions]),
            "dataInfo": np.ascontiguousarray(np.array(info, dtype=np.int32).T),
            "data_1": np.array(data_1, dtype=float),
            "data_2": np.array(data_2, dtype=float),
        },
        format="4",
    )
    return Path(path)


def read_dymola_mat(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every variable of a Dymola 'binTrans' MAT file: name -> (abscissa in s, values).

    A time series comes with the time row of data_2; a parameter with data_1's start
    and end times.
    """
    import scipy.io

    mat = scipy.io.loadmat(str(path), chars_as_strings=False)
    names = ["".join(column).rstrip() for column in mat["name"].T]
    series = {}
    for name, (block, row, *_) in zip(names[1:], mat["dataInfo"].T[1:], strict=True):
        data = mat[f"data_{block}"]
        series[name] = (data[0], np.sign(row) * data[abs(row) - 1])
    return series


def _char_matrix(strings: Sequence[str]) -> np.ndarray:
    """Strings as the columns of a blank-padded char matrix (the 'binTrans' layout).

    Contiguous, because scipy's v4 writer stores a transposed view in memory order.
    """
    width = max(1, *(len(s) for s in strings))
    return np.ascontiguousarray(np.array([list(s.ljust(width)) for s in strings], dtype="U1").T)
