"""Algorithms: who steps when. A running system and the generic fixed-step master.

:class:`SystemInstance` instantiates the slaves of a :class:`~orchestrator.cosim.ssp.System`,
applies the parameter bindings and caches one value handle per slave and type for its
connected outputs and inputs, so a data exchange is at most one fmi2Get*/fmi2Set* call
per slave and type (none for values the slave cannot have changed, or already has).

:class:`Algorithm` is the plug-in interface: ``run(system, stop_time, observers,
manipulators=...)`` initializes, calls ``setup`` once and ``step`` until the stop time
(or a manipulator's stop condition), samples the observers after every step, and
closes observers and slaves in every path. A new algorithm implements ``setup`` and
``step``; it calls ``self.manipulate(system, t, t_end)`` before each of its steps, may
sub-step slaves, roll them back with ``Slave.get_state``/``set_state`` and call
``self.notify(t)`` at sub-steps.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass

import numpy as np

from . import instances, interrupts
from .errors import SystemStructureError, Terminated
from .fmi3 import open_slave
from .protocols import Handle, Manipulator, Observer, Slave
from .slave import Slave as FmuSlave
from .ssp import Component, Connection, System, split_name


@dataclass
class _Feed:
    """Values copied from one source handle into positions of one input handle."""

    source: Handle
    source_index: np.ndarray
    target_index: np.ndarray


class SystemInstance:
    """The instantiated slaves of a system, in component order, with cached links."""

    def __init__(self, system: System,
                 make_slave: Callable[[Component], Slave] | None = None) -> None:
        """``make_slave`` makes each component's slave (default: its FMU, through FMI;
        ``orchestrator.impact.in_process.local_slave`` runs the project's models in process;
        inside ``instances.keep()`` the FMUs' instances are kept between runs)."""
        system.validate()
        self.system = system
        self.slaves: dict[str, Slave] = {}
        self._kept = None if make_slave else instances.kept()
        try:
            for comp in system.components:
                if make_slave:
                    slave = make_slave(comp)
                elif self._kept is not None:
                    slave = self._kept.take(comp.source, comp.name)
                else:
                    slave = open_slave(comp.source, comp.name)
                self.slaves[comp.name] = slave
                slave.set_values(comp.parameters)
            self._read_also: dict[tuple[str, str], list[str]] = {}
            self._outputs, self._inputs = self._link()
        except BaseException:
            self.close(failed=True)
            raise

    @classmethod
    def of(cls, slaves: Mapping[str, Slave], connections: Sequence[Connection],
           name: str = "system") -> SystemInstance:
        """A running system of slaves made elsewhere (in process, say), with no FMU files
        to validate against: the connections are taken as given."""
        instance = cls.__new__(cls)
        instance.system = System(name, [], list(connections))
        instance.slaves = dict(slaves)
        instance._kept = None
        instance._read_also = {}
        instance._outputs, instance._inputs = instance._link()
        return instance

    def read_also(self, names: Iterable[str]) -> None:
        """Add the variables ``names`` ("component.variable", e.g. an observer's) to the
        system's handle of each component's outputs of their type, so one call a step
        reads what the exchange and they need (before any handle is shared: call it
        before the algorithm's setup)."""
        for qualified in names:
            component, variable = split_name(qualified)
            slave = self.slaves.get(component)
            if slave is None or variable not in slave.variables:
                continue  # the observer names it when it starts
            var_type = slave.variable(variable).type
            if var_type == "String":
                continue
            extra = self._read_also.setdefault((component, var_type), [])
            if variable not in extra:
                extra.append(variable)
        self._outputs, self._inputs = self._link()

    def _link(self) -> tuple[dict[str, list[Handle]], dict[str, list[tuple[Handle, list[_Feed]]]]]:
        """Output handles per source slave; input handles with their feeds per target."""
        out_names: dict[tuple[str, str], list[str]] = {}
        for c in self.system.connections:
            var_type = self.slaves[c.start_component].variable(c.start_variable).type
            names = out_names.setdefault((c.start_component, var_type), [])
            if c.start_variable not in names:
                names.append(c.start_variable)
        # the extra names after the connected ones: the feeds' positions stay
        for key, extra in self._read_also.items():
            names = out_names.setdefault(key, [])
            names += [name for name in extra if name not in names]
        out_handles = {key: self.slaves[key[0]].handle(names) for key, names in out_names.items()}
        self._handles = {(key[0], handle.names): handle for key, handle in out_handles.items()}
        self._given: dict[tuple[str, tuple[str, ...]], Handle] = {}  # by ``handle``
        in_conns: dict[tuple[str, str], list] = {}
        for c in self.system.connections:
            var_type = self.slaves[c.end_component].variable(c.end_variable).type
            in_conns.setdefault((c.end_component, var_type), []).append(c)
        outputs: dict[str, list[Handle]] = {name: [] for name in self.slaves}
        for (comp, _), handle in out_handles.items():
            outputs[comp].append(handle)
        inputs: dict[str, list[tuple[Handle, list[_Feed]]]] = {name: [] for name in self.slaves}
        for (comp, var_type), conns in in_conns.items():
            target = self.slaves[comp].handle([c.end_variable for c in conns])
            self._handles[(comp, target.names)] = target
            by_source: dict[str, tuple[list[int], list[int]]] = {}
            for position, c in enumerate(conns):
                src, dst = by_source.setdefault(c.start_component, ([], []))
                src.append(out_names[(c.start_component, var_type)].index(c.start_variable))
                dst.append(position)
            feeds = [
                _Feed(out_handles[(source, var_type)], np.array(s, np.intp), np.array(d, np.intp))
                for source, (s, d) in by_source.items()
            ]
            inputs[comp].append((target, feeds))
        return outputs, inputs

    def handle(self, component: str, names: Sequence[str]) -> Handle:
        """The system's own handle of exactly these variables of a component (its
        connected outputs or inputs of one type) if it has one, else a new handle, which
        takes its values from a system handle holding them all while that one is up to
        date. A handle given out before for the same variables is given again: two
        observers of the same variables read them once a sample.

        Sharing lets a handle skip a read of values already read, or a write of values
        the slave already has; only for an algorithm whose own reads and writes of these
        variables agree with the data exchange (the values a step reads are those the
        exchange would see).
        """
        key = (component, tuple(names))
        shared = self._handles.get(key)
        if shared is None:
            shared = self._given.get(key)
        if shared is not None:
            return shared
        handle = self._given[key] = self.slaves[component].handle(key[1])
        holder = next((h for (c, held), h in self._handles.items()
                       if c == component and h.type == handle.type and set(key[1]) <= set(held)),
                      None)
        if holder is not None:
            handle.within(holder)
        return handle

    def input_handle(self, component: str, name: str) -> tuple[Handle, int] | None:
        """The system's handle of the component's connected inputs that holds ``name``
        (set from the outputs by ``write_inputs``) and the variable's position in it, or
        None if ``name`` is not a connected input."""
        for target, _ in self._inputs[component]:
            if name in target.names:
                return target, target.names.index(name)
        return None

    def read_outputs(self, names: Iterable[str] | None = None) -> None:
        """Read the connected outputs of the named slaves (all when None) into the cache."""
        for name in self.slaves if names is None else names:
            for handle in self._outputs[name]:
                handle.get()

    def write_inputs(self, names: Iterable[str] | None = None) -> None:
        """Set the connected inputs of the named slaves from the cached outputs."""
        for name in self.slaves if names is None else names:
            for target, feeds in self._inputs[name]:
                for feed in feeds:
                    target.values[feed.target_index] = feed.source.values[feed.source_index]
                target.set()

    def exchange(self, names: Iterable[str] | None = None) -> None:
        """Read all connected outputs, then set the inputs of the named slaves."""
        self.read_outputs()
        self.write_inputs(names)

    def initialize(self, start_time: float, stop_time: float | None) -> None:
        """Set up, enter initialization, propagate values N times, exit, read outputs.

        N is the number of slaves, enough to carry start values along any chain of
        direct feedthrough (libcosim does the same).
        """
        for slave in self.slaves.values():
            slave.setup_experiment(start_time, stop_time)
            slave.enter_initialization_mode()
        for _ in self.slaves:
            self.exchange()
        for slave in self.slaves.values():
            slave.exit_initialization_mode()
        self.read_outputs()

    def close(self, failed: bool = False) -> None:
        """Terminate and free every slave (each one, even if another fails); kept
        instances are given back instead, unless the run ``failed``."""
        with ExitStack() as stack:
            for slave in self.slaves.values():
                if self._kept is not None and isinstance(slave, FmuSlave):
                    stack.callback(self._kept.give, slave, failed)
                else:
                    stack.callback(slave.close)

    def __enter__(self) -> SystemInstance:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class Algorithm(ABC):
    """Plug-in interface of a master algorithm; ``run`` is shared by all of them."""

    def __init__(self) -> None:
        self._observers: Sequence[Observer] = ()
        self._manipulators: Sequence[Manipulator] = ()
        self.stopped: str | None = None

    def run(
        self,
        system: System | SystemInstance,
        stop_time: float,
        observers: Sequence[Observer] = (),
        start_time: float | None = None,
        manipulators: Sequence[Manipulator] = (),
    ) -> float:
        """Simulate from start_time (the system's when None) to stop_time [s].

        Returns the final time. Observers and slaves are closed in every path; a
        failing FMI call raises SimulationError naming component, call and time. A
        slave that asks to terminate (fmi2Discard, fmi2Terminated) ends the run at the
        start of that step, kept in ``terminated`` (a system of that slave alone at the
        time it reached, its last successful time, sampled there); a manipulator's stop
        condition ends it after the step that met it, its reason kept in ``stopped``.
        """
        with ExitStack() as stack:
            instance = system if isinstance(system, SystemInstance) else SystemInstance(system)
            stack.push(lambda kind, error, trace: instance.close(failed=kind is not None))
            for observer in observers:
                stack.callback(observer.close)
            t = instance.system.start_time if start_time is None else start_time
            self._manipulators = manipulators
            for manipulator in manipulators:
                manipulator.start(instance, t)
            instance.read_also(name for observer in observers if observer.interval is None
                               for name in observer.names)  # those read at every step
            instance.initialize(t, stop_time)
            self._observers = observers
            self.setup(instance, t, stop_time)
            for observer in observers:
                observer.start(instance.slaves, t, instance.handle)
            self.terminated: Terminated | None = None
            self.stopped = None
            try:
                while not self.finished(t, stop_time):
                    interrupts.check()
                    t = self.step(instance, t)
                    self.notify(t)
                    reasons = [m.stop(instance, t) for m in manipulators]
                    self.stopped = next((r for r in reasons if r), None)
                    if self.stopped:
                        break
            except Terminated as request:  # a slave ends the run: results up to t stand
                self.terminated = request
                if len(instance.slaves) == 1 and request.reached is not None:
                    t = max(t, request.reached)  # its outputs there are its last (FMI 2.0)
            for observer in observers:
                observer.observe(t, final=True)
            return t

    def manipulate(self, system: SystemInstance, time: float, end: float) -> None:
        """Let the manipulators act before the step from time to end [s]."""
        for manipulator in self._manipulators:
            manipulator.step_commencing(system, time, end)

    def notify(self, time: float) -> None:
        """Let the observers sample at time [s] (each samples when its interval is due)."""
        for observer in self._observers:
            observer.observe(time)

    def finished(self, time: float, stop_time: float) -> bool:
        """True once time [s] has reached stop_time (to round-off)."""
        return time >= stop_time - 1e-12 * max(1.0, abs(stop_time))

    @abstractmethod
    def setup(self, system: SystemInstance, start_time: float, stop_time: float) -> None:
        """Prepare for a run of the initialized system (times in s)."""

    @abstractmethod
    def step(self, system: SystemInstance, time: float) -> float:
        """Advance the system from time [s]; return the new time."""


class FixedStepAlgorithm(Algorithm):
    """Fixed base step h [s], Jacobi or Gauss-Seidel, optional decimation per slave.

    Jacobi (libcosim's scheme): every due slave steps from the same outputs, read at
    the end of the previous step. Gauss-Seidel: slaves step in ``order`` (component
    order when None) and each reads the outputs its predecessors just produced.
    A slave with a step size hint k*h steps every k base steps over k*h; its inputs
    are set just before its step, its outputs read when its step is done.
    Communication points are t0 + n*h (no drift); the last step ends at stop_time.
    """

    def __init__(
        self,
        step_size: float | None = None,
        scheme: str = "jacobi",
        order: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if scheme not in ("jacobi", "gauss-seidel"):
            raise ValueError(f"scheme must be 'jacobi' or 'gauss-seidel', got {scheme!r}")
        self.step_size = step_size
        self.scheme = scheme
        self.order = order

    def setup(self, system: SystemInstance, start_time: float, stop_time: float) -> None:
        h = self.step_size or system.system.base_step_size
        if not h or h <= 0:
            raise SystemStructureError(
                f"system {system.system.name!r}: no positive step size given or in the system"
            )
        order = list(self.order or system.slaves)
        unknown = set(order) ^ set(system.slaves)
        if unknown or len(order) != len(set(order)):
            raise SystemStructureError(
                f"Gauss-Seidel order {order} must list each of the components "
                f"{sorted(system.slaves)} once"
            )
        self._h = h
        self._start = start_time
        self._stop = stop_time
        self._n = 0
        self._order = [(name, system.slaves[name]) for name in order]
        self._factor = {
            comp.name: _decimation(comp.step_size_hint, h) for comp in system.system.components
        }

    def _time(self, n: int) -> float:
        return end_of_step(self._start + n * self._h, self._stop, self._h)

    def step(self, system: SystemInstance, time: float) -> float:
        n = self._n
        self.manipulate(system, time, self._time(n + 1))
        due = [(name, s) for name, s in self._order if n % self._factor[name] == 0]
        if self.scheme == "jacobi":
            system.write_inputs(name for name, _ in due)
            for name, slave in due:
                slave.do_step(time, self._time(n + self._factor[name]) - time)
            system.read_outputs(
                name for name, _ in self._order if (n + 1) % self._factor[name] == 0
            )
        else:
            for name, slave in due:
                system.write_inputs([name])
                slave.do_step(time, self._time(n + self._factor[name]) - time)
                system.read_outputs([name])
        self._n = n + 1
        return self._time(n + 1)


def end_of_step(end: float, stop_time: float, step: float) -> float:
    """The end [s] of a step that would end at ``end``: ``stop_time`` if it is past it or
    closer than 1e-9 of a step (no sliver of a last step)."""
    return stop_time if end > stop_time - 1e-9 * step else end


def step_between(time: float, end: float, nominal: float) -> float:
    """The step size [s] from ``time`` to ``end``: ``nominal`` when end - time differs
    from it by round-off only (1e-9 of it), so a run passes the same step sizes to the
    bit and the slaves' work kept per step size is reused; else end - time. (The
    fixed-step algorithm passes end - time, as libcosim does, to agree with it.)"""
    h = end - time
    return nominal if abs(h - nominal) <= 1e-9 * nominal else h


def _decimation(hint: float | None, h: float) -> int:
    """Steps of h per step of a slave with step size hint [s] (at least 1)."""
    if hint is None:
        return 1
    factor = round(hint / h)
    if factor < 1 or abs(hint / h - factor) > 1e-9 * max(1, factor):
        raise SystemStructureError(f"step size hint {hint!r} s is not a whole multiple of the "
                                   f"base step {h!r} s")
    return factor
