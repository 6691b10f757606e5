"""The interfaces the master's parts plug into, each with its call order.

As in libcosim's ``observer.hpp`` and ``manipulator.hpp``: a slave is one model
instance, a running system holds the slaves and their links, an observer records, a
manipulator changes the system between steps (``algorithms.Algorithm``, the base of
every algorithm, states its own call order). Both the FMU slave (``slave.Slave``) and
the in-process one (``local.LocalSlave``) are ``Slave``s.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol, Self

import numpy as np

from .ssp import System, Value


class Handle(Protocol):
    """A fixed list of variables of one slave and one type, read and written as one call."""

    names: tuple[str, ...]
    values: np.ndarray
    type: str  # the variables' FMI type ("Real", "Integer", "Boolean")

    def get(self) -> np.ndarray:
        """The variables' values (the ``values`` buffer, not copied)."""
        ...

    def set(self, values: Iterable[float] | np.ndarray | None = None) -> None:
        """Set the variables to ``values`` (to the ``values`` buffer when None)."""
        ...

    def within(self, other: Self) -> None:
        """Take the values from ``other``, a handle of the same slave holding them all."""
        ...


class Slave(Protocol):
    """One model instance.

    Call order: ``set_values`` (start values), ``initialize`` (or ``setup_experiment``,
    ``enter_initialization_mode``, sets and gets, ``exit_initialization_mode``), then
    sets, ``do_step`` and gets at each communication point, ``get_state``, ``set_state``
    and ``free_state`` between steps, and ``close`` once, in every path.
    """

    instance_name: str
    variables: Mapping[str, Any]  # the variables' descriptions by name

    def variable(self, name: str, type_: str | None = None) -> Any:
        """The variable's description (fmpy's ScalarVariable names)."""
        ...

    def handle(self, names: Sequence[str]) -> Handle: ...

    def set(self, name: str, value: Value) -> None: ...

    def get(self, name: str) -> Value: ...

    def set_values(self, values: Mapping[str, Value]) -> None: ...

    def get_values(self, names: Sequence[str]) -> dict[str, Value]: ...

    def setup_experiment(self, start_time: float = 0.0, stop_time: float | None = None
                         ) -> None: ...

    def enter_initialization_mode(self) -> None: ...

    def exit_initialization_mode(self) -> None: ...

    def initialize(self, start_time: float = 0.0, stop_time: float | None = None) -> None: ...

    def do_step(self, t: float, h: float, may_roll_back: bool = False) -> None:
        """Advance from t by h [s]; ``may_roll_back``: a state saved before may be restored."""
        ...

    def get_state(self) -> Any: ...

    def set_state(self, state: Any) -> None: ...

    def free_state(self, state: Any) -> None: ...

    def close(self) -> None: ...


class RunningSystem(Protocol):
    """What a manipulator or an observer sees of a running system."""

    @property
    def system(self) -> System: ...

    @property
    def slaves(self) -> Mapping[str, Slave]: ...

    def handle(self, component: str, names: Sequence[str]) -> Handle:
        """The system's shared handle of a component's variables."""
        ...


class Observer(Protocol):
    """Records variables ('component.variable') every ``interval`` s (every call if None).

    Call order: ``start`` once the system is initialised, ``observe`` after every
    communication point (and once with ``final`` at the end), ``close`` in every path.
    """

    names: tuple[str, ...]
    interval: float | None

    def start(self, slaves: Mapping[str, Slave], time: float,
              handle: Callable[[str, Sequence[str]], Handle] | None = None) -> None: ...

    def observe(self, time: float, final: bool = False) -> None: ...

    def close(self) -> None: ...


class Manipulator(Protocol):
    """Changes a running system between steps; each method does nothing unless overridden.

    Call order: ``start`` before initialisation (start values), ``step_commencing`` before
    each step (after the connected inputs are written), ``stop`` after each step (a
    reason returned ends the run there). ``targets``: the variables it sets.
    """

    targets: tuple[str, ...] = ()

    def start(self, system: RunningSystem, time: float) -> None:
        """Before initialisation, at the start time [s]."""
        return None

    def step_commencing(self, system: RunningSystem, time: float, end: float) -> None:
        """Before the step from ``time`` to ``end`` [s]."""
        return None

    def stop(self, system: RunningSystem, time: float) -> str | None:
        """After the step that ended at ``time`` [s]: why the run ends there, or None."""
        return None
