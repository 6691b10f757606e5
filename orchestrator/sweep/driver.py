"""A sweep from its file to its table: check it, start or reach the cluster, run the cases
not done yet, write the table and what its kind draws."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from orchestrator.impact.fmus import ensure_fmus

from . import placement, scenarios
from .config import Sweep, load_sweep
from .engine import Outcome, Plan, connect, run_cases, start

KINDS = {"placement": placement.plan, "scenario": scenarios.plan}


def sweep_plan(sweep: Sweep) -> Plan:
    """The checked plan of a loaded sweep file."""
    return KINDS[sweep.kind](sweep)


def run_sweep(path: str | Path, folder: Path | None = None, scheduler: str | None = None,
              workers: int | None = None, say: Callable[[str], None] = print) -> Outcome:
    """Run (or resume) the sweep of file ``path`` into ``folder`` (default
    runs/sweep-<name>) on the cluster at ``scheduler``, else on a LocalCluster of
    ``workers`` processes (the file's, else one per core)."""
    sweep = load_sweep(path)
    plan = sweep_plan(sweep)
    folder = Path(folder or Path("runs") / f"sweep-{sweep.name}")
    start(folder, plan)  # a folder holding another sweep is refused before any cluster starts
    ensure_fmus()  # built once here, not by every worker at once
    address = scheduler or sweep.scheduler or None
    count = workers or sweep.workers or os.cpu_count()
    with connect(address, count) as client:
        outcome = run_cases(client, folder, plan, sweep.form, say)
    for line in plan.finish(folder, outcome.rows):
        say(line)
    return outcome
