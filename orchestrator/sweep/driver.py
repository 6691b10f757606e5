"""A sweep from its file to its table: check it, start or reach the cluster, run the cases
not done yet, write the table and what its kind draws.

The first line said is how many cases the sweep plans, before anything expensive (checking
every case, building the FMUs, starting a cluster); a sweep of more than
``config.MAX_CASES`` cases is refused then. The sweep folder is locked for the whole
sweep: a second sweep into it is refused with the first one's pid.
"""

from __future__ import annotations

import importlib
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

from orchestrator.cosim import interrupts
from orchestrator.cosim.outputs import locked
from orchestrator.impact.fmus import ensure_fmus

from .config import Sweep, load_sweep
from .engine import Outcome, Plan, connect, run_cases, start

KINDS = {"placement": "placement", "scenario": "scenarios"}  # kind -> its module here


def sweep_plan(sweep: Sweep, say: Callable[[str], None] = lambda _: None) -> Plan:
    """The checked plan of a loaded sweep file (``say`` hears how many cases it has, first).
    A kind's module is imported here, when its kind is asked for."""
    module = importlib.import_module(f"{__package__}.{KINDS[sweep.kind]}")
    plan: Plan = module.plan(sweep, say)
    return plan


def run_sweep(path: str | Path, folder: Path | None = None, scheduler: str | None = None,
              workers: int | None = None, say: Callable[[str], None] = print) -> Outcome:
    """Run (or resume) the sweep of file ``path`` into ``folder`` (default
    runs/sweep-<name>) on the cluster at ``scheduler`` (else Dask's configured
    ``scheduler-address``, if any), else on a LocalCluster of ``workers`` processes (the
    file's, else one per core)."""
    sweep = load_sweep(path)
    plan = sweep_plan(sweep, say)
    folder = Path(folder or Path("runs") / f"sweep-{sweep.name}")
    with interruptible(), locked(folder):  # one sweep at a time in a folder
        start(folder, plan)  # a folder holding another sweep is refused before any cluster
        ensure_fmus()  # built once here, not by every worker at once
        count = workers or sweep.workers or os.cpu_count()
        with connect(scheduler, count, sweep.worker_memory) as client:
            outcome = run_cases(client, folder, plan, sweep.form, say)
        for line in plan.finish(folder, outcome.rows):
            say(line)
    return outcome


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@contextmanager
def interruptible() -> Iterator[None]:
    """Ctrl-C and SIGTERM stop a sweep at once (KeyboardInterrupt), also inside the CLI's
    ``interrupts.deferred()``: this process runs no FMU (its workers do), and a case
    can take long to end. One that came before is taken here."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        interrupts.check()
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
