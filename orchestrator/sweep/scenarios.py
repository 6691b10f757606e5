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
import re
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from orchestrator.cosim import instances
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import ScenarioError, load_scenario, scenario_from_dict

from .config import Sweep, SweepError, check_count, check_keys
from .engine import CaseResult, Plan, share

if TYPE_CHECKING:
    from distributed import Client, Future

CHECK_REPORT = 5.0  # s between the lines saying how far the check of the cases is
NAME_LENGTH = 96  # characters of a case folder's name at most
BOOKKEEPING = ("wall_time_s", "simulated_time_s", "run.name")  # not results of the physics
RESULTS_FIGURE = "results.png"


def case_name(number: int, case: dict) -> str:
    """A case folder's name: its number, then its values (``0003-contact.drop_height=0.05``),
    characters a file system may refuse replaced by "_", cut to NAME_LENGTH."""
    values = "-".join(f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}"
                      for key, value in case.items())
    safe = re.sub(r"[^A-Za-z0-9._=+-]", "_", values)
    prefix = f"{number:04d}"
    return prefix + (f"-{safe}"[:NAME_LENGTH - len(prefix)] if safe else "")


def results_figure(folder: Path, rows: dict[str, dict], swept: list[str]) -> list[str]:
    """``results.png`` in ``folder``: each numeric result column (its name, which carries
    its unit; not the swept keys, the wall time or the step counts) against the swept
    keys: a line over one, a map over two (the first across, the second up), when every
    varied key has numbers; points by case otherwise. Returns what to print."""
    from matplotlib.figure import Figure

    columns = dict.fromkeys(key for row in rows.values() for key in row)
    shown = [key for key in columns if key not in swept and key not in BOOKKEEPING
             and not key.startswith("steps_") and any(_number(row.get(key))
                                                       for row in rows.values())]
    if not rows or not shown:
        return []
    varied = [k for k in swept if len({repr(row.get(k)) for row in rows.values()}) > 1]
    numeric = [k for k in varied if all(_number(row.get(k)) for row in rows.values())]
    if len(numeric) != len(varied) or len(numeric) > 2:  # a line or map would mix cases
        numeric = []
    across_panels = 2 if len(shown) > 1 else 1
    down = math.ceil(len(shown) / across_panels)
    figure = Figure(figsize=(6.0 * across_panels, 2.8 * down + 0.8), layout="constrained")
    axes = figure.subplots(down, across_panels, squeeze=False).ravel()
    for ax in axes[len(shown):]:
        ax.set_axis_off()
    for ax, key in zip(axes, shown, strict=False):
        label = key
        value = {case: row[key] if _number(row.get(key)) else math.nan
                 for case, row in rows.items()}
        if len(numeric) == 2:
            across, up = (sorted({row[k] for row in rows.values()}) for k in numeric)
            grid = np.full((len(up), len(across)), math.nan)
            for case, row in rows.items():
                grid[up.index(row[numeric[1]]), across.index(row[numeric[0]])] = value[case]
            mesh = ax.pcolormesh(np.arange(len(across) + 1), np.arange(len(up) + 1), grid,
                                 cmap="viridis")
            ax.set_xticks(np.arange(len(across)) + 0.5, [f"{v:g}" for v in across])
            ax.set_yticks(np.arange(len(up)) + 0.5, [f"{v:g}" for v in up])
            ax.set(xlabel=numeric[0], ylabel=numeric[1])
            figure.colorbar(mesh, ax=ax, label=label)
        elif len(numeric) == 1:
            order = sorted(rows, key=lambda case: rows[case][numeric[0]])
            ax.plot([rows[c][numeric[0]] for c in order], [value[c] for c in order], "o-")
            ax.set(xlabel=numeric[0], ylabel=label)
        else:
            ax.plot(range(len(rows)), list(value.values()), "o")
            if len(rows) <= 40:  # the case numbers (a folder's name starts with its own)
                ax.set_xticks(range(len(rows)), [case.split("-")[0] for case in rows],
                              rotation=90, fontsize=7)
            ax.set(xlabel="case", ylabel=label)
        ax.grid(linewidth=0.4)
    drawn = ({2: "maps", 1: "lines"}.get(len(numeric), "points")
             + (f" against {' and '.join(numeric)}" if 0 < len(numeric) <= 2 else " by case"))
    figure.suptitle(f"{len(rows)} runs: {drawn}")
    path = folder / RESULTS_FIGURE
    figure.savefig(path, dpi=120)
    return [f"figure           {path} ({drawn})"]


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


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
    cases = {case_name(n, case): dict(case)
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

    swept = list(dict.fromkeys(key for case in [*combos, *listed] for key in case))
    return Plan("scenario", cases, evaluate, prepare, describe, {"base": base, "cases": cases},
                lambda folder, rows: results_figure(folder, rows, swept), {"base": base})


def describe(row: dict) -> str:
    energy = row.get("radiated_energy_db_re_1pj")
    force = row.get("peak_contact_force_n")
    return (f"peak force {'n/a' if force is None else format(force, '.1f')} N, radiated "
            f"{'n/a' if energy is None else format(energy, '.1f')} dB re 1 pJ")
