"""Sweeps of scenario runs: a base scenario, and per case the values of some of its keys.

``[scenario] base`` names the scenario file (relative to the sweep file; default: every
default). ``[grid]`` gives lists of values for keys "table.key" (every combination is a
case); ``[[case]]`` tables give one case each. Every case is checked as a scenario
before anything runs. A case runs ``run_scenario`` on a worker into a temporary folder,
and returns that folder's files (they are written into the case's folder).
"""

from __future__ import annotations

import copy
import itertools
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from orchestrator.cosim import instances
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import ScenarioError, load_scenario, scenario_from_dict

from .config import Sweep, SweepError, check_count, check_keys
from .engine import CaseResult, Plan, share

if TYPE_CHECKING:
    from distributed import Client, Future

CHECK_REPORT = 5.0  # s between the lines saying how far the check of the cases is


def case_tables(base: dict, case: dict) -> dict:
    """The scenario's tables with the case's values ("table.key" -> value) set."""
    tables = copy.deepcopy(base)
    for name, value in case.items():
        table, key = name.split(".", 1)
        tables.setdefault(table, {})[key] = value
    return tables


def evaluate(base: dict, case: dict) -> CaseResult:
    """Run one case; its row is the run's summary's scalars (steps as steps_<kind>; a list
    of texts, such as the warnings, as one text joined by "; "; the list of impacts and
    anything else stays in the case folder's summary.json)."""
    scenario = scenario_from_dict(case_tables(base, case))
    with tempfile.TemporaryDirectory(prefix="sweep-case-") as folder:
        instances.keep_for_process()  # a worker runs many cases of the same FMUs
        result = run_scenario(scenario, folder)
        files = {path.name: path.read_bytes() for path in Path(folder).iterdir()
                 if path.is_file()}
    row: dict = {}
    for key, value in result.summary.items():
        if key in ("steps", "impact_list"):
            continue
        if value is None or isinstance(value, bool | int | float | str):
            row[key] = value
        elif isinstance(value, list) and all(isinstance(v, str) for v in value):
            row[key] = "; ".join(value)
    row.update({f"steps_{k}": v for k, v in result.summary.get("steps", {}).items()})
    return CaseResult(row, files)


def plan(sweep: Sweep, say: Callable[[str], None] = lambda _: None) -> Plan:
    """The scenario sweep of a sweep file (every case checked here, after saying how many
    there are; more than MAX_CASES are refused before)."""
    settings = sweep.tables.get("scenario", {})
    check_keys(sweep, "scenario", settings, {"base": ""})
    base: dict = {}
    if "base" in settings:
        if not isinstance(settings["base"], str):
            raise SweepError(f"{sweep.path}: [scenario] base = {settings['base']!r} must be "
                             f"a file name")
        base = load_scenario(sweep.path.parent / settings["base"]).given
    grid = sweep.tables.get("grid", {})
    check_keys(sweep, "grid", grid, grid)
    for name, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SweepError(f"{sweep.path}: [grid] {name} = {values!r} must be a non-empty "
                             f"list of values")
    listed = sweep.tables.get("case", [])
    if not isinstance(listed, list) or not all(isinstance(c, dict) for c in listed):
        raise SweepError(f"{sweep.path}: [[case]] must be an array of tables")
    combined = math.prod(len(values) for values in grid.values()) if grid else 0
    sizes = " x ".join(str(len(values)) for values in grid.values())
    check_count(sweep, combined + len(listed),
                f"[grid] ({sizes}) and {len(listed)} [[case]] table(s)" if grid
                else f"{len(listed)} [[case]] table(s)")
    if not combined + len(listed):
        raise SweepError(f"{sweep.path}: no case: give [grid] lists or [[case]] tables")
    say(f"scenario sweep {sweep.name}: {combined + len(listed)} cases planned"
        + (f" (grid {sizes})" if grid else "") + "; checking each as a scenario")
    combos = [dict(zip(grid, values, strict=True))
              for values in itertools.product(*grid.values())] if grid else []
    cases = {f"case-{n:04d}": dict(case)
             for n, case in enumerate([*combos, *listed], start=1)}
    name = base.get("run", {}).get("name", "impact")
    reported = time.monotonic()
    for number, (case_id, case) in enumerate(cases.items(), start=1):
        where = "[grid]" if number <= len(combos) else "[[case]]"
        for key in case:
            if "." not in key:
                raise SweepError(f"{sweep.path}: {where} {case_id}: key {key!r} must be "
                                 f"\"table.key\", e.g. \"plate.impact_x\"")
        given = dict(case)
        case.setdefault("run.name", f"{name}-{case_id}")
        try:
            scenario_from_dict(case_tables(base, case))
        except ScenarioError as error:
            raise SweepError(f"{sweep.path}: {where} {case_id} {given}: {error}") from None
        if time.monotonic() - reported > CHECK_REPORT:
            say(f"checked {number} of {len(cases)} cases")
            reported = time.monotonic()

    def prepare(client: Client, shared: Path) -> Future:
        return share(client, "scenario-base", base)

    return Plan("scenario", cases, evaluate, prepare, describe, {"base": base, "cases": cases},
                lambda folder, rows: [], {"base": base})


def describe(row: dict) -> str:
    energy = row.get("radiated_energy_db_re_1pj")
    force = row.get("peak_contact_force_n")
    return (f"peak force {'n/a' if force is None else format(force, '.1f')} N, radiated "
            f"{'n/a' if energy is None else format(energy, '.1f')} dB re 1 pJ")
