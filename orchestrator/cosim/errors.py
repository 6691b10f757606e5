"""One exception hierarchy for the orchestrator.

Every message names what failed: the component (instance name), the variable or FMI
call, and the simulation time when there is one.
"""

from __future__ import annotations

from collections.abc import Sequence


class CosimError(Exception):
    """Base of all orchestrator errors."""


class FmuFileError(CosimError):
    """An .fmu/.ssp file is missing, not a zip, unsafe, or lacks a required entry."""


class ModelError(CosimError):
    """A variable is unknown, or has the wrong type or causality for the request."""


class SystemStructureError(CosimError):
    """A system description is inconsistent (connections, bindings, components)."""


class StudyError(CosimError):
    """A study could not finish every part: what finished is reported, what failed named."""


class SimulationError(CosimError):
    """An FMI call failed while a slave was running.

    Attributes: component, call, time [s] (None outside of stepping), status
    (the fmi2Status as int), log (the FMU's last error messages).
    """

    def __init__(
        self,
        component: str,
        call: str,
        time: float | None,
        status: int | None = None,
        log: Sequence[str] = (),
        detail: str = "",
    ) -> None:
        self.component = component
        self.call = call
        self.time = time
        self.status = status
        self.log = list(log)
        where = "" if time is None else f" at t={time!r} s"
        label = "" if status is None else f" returned {STATUS_NAMES.get(status, status)}"
        text = f"{component}: {call}{label}{where}"
        if detail:
            text += f": {detail}"
        if self.log:
            text += "\nFMU log:\n  " + "\n  ".join(self.log)
        super().__init__(text)


class Terminated(SimulationError):
    """A slave answered fmi2Discard to a step and asks to terminate (fmi2Terminated): the
    run ends there, cleanly, with its results up to ``time`` [s], the step's start;
    ``reached`` [s] is where the slave got to (its fmi2LastSuccessfulTime)."""

    reached: float | None = None


STATUS_NAMES = {
    0: "fmi2OK",
    1: "fmi2Warning",
    2: "fmi2Discard",
    3: "fmi2Error",
    4: "fmi2Fatal",
    5: "fmi2Pending",
}
