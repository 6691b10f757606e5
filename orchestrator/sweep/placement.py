"""The actuator placement map: what the exact optimum achieves with the control force at
any point of the plate, for each of the thesis's impact positions (reductions in dB re
the uncontrolled radiated energy of the record; negative: quieter).

The modal ``Basis`` (orchestrator/study/modal_basis.py) is computed once on the cluster,
and a point costs a K x K contraction and a Toeplitz solve; at a control position it is
the thesis study's exact optimum. With ``actuators`` above 1 the sweep also searches the
best sets of 2 and 3 points (orchestrator/study/actuators.py). The derivation:
docs/physics/control.md, "The actuator placement map" and "Several forces".
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from distributed import Client, Future

from fmus.control.optimum import exact_optimum
from orchestrator.study import actuators, cases, paths, thesis, verification
from orchestrator.study.identification import reduction_db, rms
from orchestrator.study.modal_basis import (
    REFERENCE,
    Basis,
    Correlations,
    ModePath,
    Primary,
    correlations,
    impact_primary,
    modal_responses,
    mode_path,
)
from orchestrator.study.sets import parse_points

from .config import Sweep, SweepError, check_count, check_keys
from .engine import CaseResult, Plan, npy_bytes, share, submit

RECEIVER_CHUNK = 17  # receivers per correlation task at most, in equal chunks (513: 31)
SIZES = {"full": cases.FULL, "quick": cases.QUICK}
SETTINGS = {"physics": "correct", "size": "full", "grid": [20, 20], "impacts": [1, 2, 3],
            "controls": True, "points": [], "actuators": 1, "efforts": [0.0, 0.1]}
BASIS_FILE = "basis.npz"


def basis(client: Client, size: cases.Size, physics: str, impacts: list[int]) -> Future:
    """The basis of the placement map on ``client``'s cluster: one plate run, a radiator
    run per mode and an impact co-simulation per impact at once, then the correlations
    receiver chunk by chunk, summed pairwise. Every task's key is a digest of its
    function and inputs (``submit``): sweeps sharing a scheduler share only equal tasks."""
    reference = thesis.case_scenario(size, physics, 1, REFERENCE)
    # the impact co-simulations, the longest tasks, first: no worker waits on one at the end
    primaries = [submit(client, impact_primary, thesis.case_scenario(size, physics, i, i),
                        priority=1) for i in impacts]
    responses = submit(client, modal_responses, reference, priority=1)
    modes = [submit(client, mode_path, reference, responses, k)
             for k in range(paths.acoustic_modes(reference).count)]
    origins = [submit(client, _origin, p) for p in primaries]
    radiated = [submit(client, _radiated, p) for p in primaries]
    receivers = int(reference.parameters["radiator"]["receiver_count"])
    length = round(size.record / reference.run["macro_step"])
    parts = []
    for chunk in np.array_split(np.arange(receivers), math.ceil(receivers / RECEIVER_CHUNK)):
        rows = slice(int(chunk[0]), int(chunk[-1]) + 1)
        parts.append(submit(
            client, correlations, [submit(client, _receivers, m, rows) for m in modes],
            [submit(client, _receivers, p, rows) for p in primaries], length))
    while len(parts) > 1:
        parts = [submit(client, _add, *parts[i:i + 2]) if i + 1 < len(parts) else parts[i]
                 for i in range(0, len(parts), 2)]
    return submit(client, Basis, paths.acoustic_modes(reference), tuple(impacts),
                  submit(client, tuple, origins), reference.run["macro_step"], parts[0],
                  submit(client, tuple, radiated))


def evaluate(basis: Basis, case: dict) -> CaseResult:
    """The exact optimum with the control force at the case's point (x_m, y_m): its record
    (N) starts at ``record_start_s``, every ``sample_period``; or, for a search case, the
    best sets of points (``search_case``)."""
    if case["site"] == "search":
        return search_case(basis, case)
    form = basis.form(case["impact"], case["x_m"], case["y_m"])
    record = exact_optimum(form, 0)
    energy = form.energy(record)
    start = basis.origins[basis.impacts.index(case["impact"])] * basis.sample_period
    return CaseResult({"reduction_db": reduction_db(energy, float(form.e0[0])),
                       "controlled_energy_j": energy, "uncontrolled_energy_j": float(form.e0[0]),
                       "force_rms_n": rms(record), "force_peak_n": float(np.abs(record).max()),
                       "record_start_s": start}, {"record.npy": npy_bytes(record)})


def search_case(basis: Basis, case: dict) -> CaseResult:
    """The best set of 1 to ``actuators`` points of the map's sites (``actuators.search``)
    and of the thesis's control positions (every subset) for the case's impact, each force
    penalised by ``effort`` of its own R_aa(0). Row: per set size m, ``best_m_db`` and
    ``controls_m_db`` (dB re uncontrolled), the points, the forces' rms and peak (N), the
    screened reduction and the winner's rank among the finalists, and, for the largest of
    the ``efforts`` (one pair per impact), the best pair's reduction in the full
    co-simulation (``cosimulated_2_db``) and learned there (``learned_2_db``,
    ``learned_2_runs`` coupled runs); files: ``records-m.npy``
    (m, N) of the best set and ``search.json``."""
    impact, effort, count = case["impact"], case["effort"], case["actuators"]
    plate = (basis.modes.length_x, basis.modes.length_y)
    grid = np.array(search_sites(case["grid"], plate, case["controls"], case["points"]))
    controls = np.array(list(cases.CONTROLS.values()))
    e0 = float(basis.correlations.e0[basis.impacts.index(impact)])
    row: dict = {"uncontrolled_energy_j": e0,
                 "record_start_s": basis.origins[basis.impacts.index(impact)]
                 * basis.sample_period}
    files, details = {}, {}
    for m, (best, control) in enumerate(zip(actuators.search(basis, impact, grid, count, effort),
                                            actuators.best_subsets(basis, impact, controls,
                                                                   count, effort),
                                            strict=True), start=1):
        points = grid[list(best.sites)]
        names = [f"C{list(cases.CONTROLS)[k]}" for k in control.sites]
        row.update({f"best_{m}_db": best.reduction_db(e0),
                    f"best_{m}_points": " ".join(f"({x:.3f}, {y:.3f})" for x, y in points),
                    f"best_{m}_force_rms_n": rms(best.records),
                    f"best_{m}_force_peak_n": float(np.abs(best.records).max()),
                    f"best_{m}_screen_db": reduction_db(best.screened, e0),
                    f"best_{m}_rank": best.rank,
                    f"controls_{m}_db": control.reduction_db(e0),
                    f"controls_{m}_sites": " ".join(names)})
        details[m] = {"points_m": points.tolist(), "energy_j": best.energy,
                      "controls": names, "controls_energy_j": control.energy}
        files[f"records-{m}.npy"] = npy_bytes(best.records)
        if m == 2 and case["effort"] == max(case["efforts"]):
            (row["cosimulated_2_db"], row["learned_2_db"],
             row["learned_2_runs"]) = cosimulated(basis, case, best.records, points)
    files["search.json"] = (json.dumps(details, indent=2) + "\n").encode()
    return CaseResult(row, files)


def plan(sweep: Sweep, say: Callable[[str], None] = lambda _: None) -> Plan:
    """The placement sweep of a sweep file's [placement] table (checked here); says how
    many cases it has (more than MAX_CASES are refused)."""
    given = sweep.tables.get("placement", {})
    check_keys(sweep, "placement", given, SETTINGS)
    settings = {**SETTINGS, **given}
    where = f"{sweep.path}: [placement]"
    physics = settings["physics"]
    if physics not in cases.PHYSICS:
        raise SweepError(f"{where} physics = {physics!r}; allowed: {sorted(cases.PHYSICS)}")
    if settings["size"] not in SIZES:
        raise SweepError(f"{where} size = {settings['size']!r}; allowed: {sorted(SIZES)}")
    grid = settings["grid"]
    if not (isinstance(grid, list) and len(grid) == 2 and all(
            isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= 200 for n in grid)):
        raise SweepError(f"{where} grid = {grid!r} must be [nx, ny], whole numbers in 0..200 "
                         f"(0: no grid)")
    impacts = settings["impacts"]
    if not (isinstance(impacts, list) and impacts and set(impacts) <= set(cases.IMPACTS)
            and len(set(impacts)) == len(impacts)):
        raise SweepError(f"{where} impacts = {impacts!r} must be distinct impact positions "
                         f"among {sorted(cases.IMPACTS)}")
    if not isinstance(settings["controls"], bool):
        raise SweepError(f"{where} controls = {settings['controls']!r} must be true or false")
    size = SIZES[settings["size"]]
    plate = thesis.case_scenario(size, physics, 1, 1).parameters["plate"]
    lx, ly = float(plate["length_x"]), float(plate["length_y"])
    points = settings["points"]
    if not isinstance(points, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(
                isinstance(c, int | float) and not isinstance(c, bool) for c in p)
            and 0 < p[0] < lx and 0 < p[1] < ly for p in points):
        raise SweepError(f"{where} points = {points!r} must be a list of [x, y] in m inside "
                         f"the plate (0, {lx:g}) x (0, {ly:g})")
    sets = settings["actuators"]
    if sets not in (1, 2, 3) or isinstance(sets, bool):
        raise SweepError(f"{where} actuators = {sets!r} must be 1 (the map alone), 2 or 3 "
                         f"(also the best sets of up to that many points)")
    efforts = settings["efforts"]
    if not (isinstance(efforts, list) and efforts and all(
            isinstance(e, int | float) and not isinstance(e, bool) and 0 <= e <= 10
            for e in efforts) and len(set(efforts)) == len(efforts)):
        raise SweepError(f"{where} efforts = {efforts!r} must be distinct numbers in [0, 10]: "
                         f"each force's effort weight as a fraction of its own T_aa(0)")
    if sets > 1 and grid[0] * grid[1] < sets:
        raise SweepError(f"{where} actuators = {sets} needs a grid of at least {sets} points, "
                         f"got {grid}")
    count = grid[0] * grid[1] + len(cases.CONTROLS) * settings["controls"] + len(points)
    check_count(sweep, count * len(impacts), f"[placement] grid {grid}, {len(impacts)} "
                f"impact position(s) and {count - grid[0] * grid[1]} more point(s)")
    if count:
        say(f"placement sweep {sweep.name}: {count * len(impacts)} cases planned ({count} "
            f"points x {len(impacts)} impact positions)")
    sites = placement_sites(grid, (lx, ly), settings["controls"], points)
    if not sites:
        raise SweepError(f"{where}: no point to evaluate (grid [0, 0], no controls, no points)")
    searches = {f"search-impact-{i}-effort-{e:g}": {"impact": i, "site": "search", "effort": e,
                                                    "physics": physics,
                                                    "size": settings["size"],
                                                    "efforts": efforts,
                                                    "actuators": sets, "grid": grid,
                                                    "controls": settings["controls"],
                                                    "points": points}
                for i in sorted(impacts) for e in efforts} if sets > 1 else {}
    planned = {**searches,  # the longest tasks first
               **{f"impact-{i}-{name}": {"impact": i, **site}
                  for i in sorted(impacts) for name, site in sites.items()}}

    def prepare(client: Client, shared: Path) -> Future:
        path = shared / BASIS_FILE
        if path.exists():
            return share(client, "placement-basis", Basis.load(path))
        future = basis(client, size, physics, sorted(impacts))
        computed = future.result()
        computed.save(path)
        return share(client, "placement-basis", computed)

    return Plan("placement", planned, evaluate, prepare, describe,
                {"settings": settings, "cases": planned},
                lambda folder, rows: placement_maps(folder, rows, (lx, ly), grid),
                {"settings": settings})


def placement_sites(grid: list[int], plate: tuple[float, float], controls: bool,
                    points: list[list[float]]) -> dict[str, dict]:
    """Named control points: the grid's cell centres, the thesis's control positions and
    the given points (x_m, y_m in m; grid_x, grid_y the cell, null off the grid)."""
    (nx, ny), (lx, ly) = grid, plate
    sites = {f"grid-{i:03d}-{j:03d}": {"site": "grid", "x_m": (i + 0.5) * lx / nx,
                                       "y_m": (j + 0.5) * ly / ny, "grid_x": i, "grid_y": j}
             for i in range(nx) for j in range(ny)}
    if controls:
        sites.update({f"control-{c}": {"site": f"control {c}", "x_m": x, "y_m": y,
                                       "grid_x": None, "grid_y": None}
                      for c, (x, y) in cases.CONTROLS.items()})
    sites.update({f"point-{n}": {"site": f"point {n}", "x_m": float(x), "y_m": float(y),
                                 "grid_x": None, "grid_y": None}
                  for n, (x, y) in enumerate(points, start=1)})
    return sites


def cosimulated(basis: Basis, case: dict, records: np.ndarray, points: np.ndarray
                ) -> tuple[float, float, int]:
    """``records`` (m, N) played at ``points`` (m, 2) m by the controller FMU in the case's
    impact co-simulation, then learned (``verification.learn``: the contact answers a
    force near the impact): the first and the last run's reduction, dB re the radiator's
    uncontrolled energy, and the number of runs."""
    scenario = thesis.case_scenario(SIZES[case["size"]], case["physics"], case["impact"],
                                    case["impact"])
    i = basis.impacts.index(case["impact"])
    where = [(float(x), float(y)) for x, y in points]
    with tempfile.TemporaryDirectory(prefix="impactnoise-set-") as folder:
        at = verification.controlled_scenario(scenario, records, basis.origins[i],
                                              Path(folder) / "paths.npy", where)
        secondary = [paths.radiate(at, paths.secondary_history(at, point=k),
                                   records=Path(folder)) for k in range(1, len(where) + 1)]
        learning = verification.learn(scenario, secondary, records, basis.origins[i],
                                      basis.uncontrolled[i], Path(folder) / "runs",
                                      effort=case["effort"], points=where,
                                      records=Path(folder))
        runs = learning.runs
        return runs[0].reduction_db, runs[-1].reduction_db, len(runs)


def search_sites(grid: list[int], plate: tuple[float, float], controls: bool,
                 points: list[list[float]]) -> list[tuple[float, float]]:
    """The points a set is chosen from (m): the control positions and given points, and
    the cell centres of the grid whose cell holds none of them (two forces a few mm apart
    are not two actuators, and make the problem singular to working precision)."""
    sites = placement_sites(grid, plate, controls, points)
    extra = [(s["x_m"], s["y_m"]) for s in sites.values() if s["site"] != "grid"]
    taken = {(min(int(x / plate[0] * grid[0]), grid[0] - 1),
              min(int(y / plate[1] * grid[1]), grid[1] - 1)) for x, y in extra}
    cells = [(s["x_m"], s["y_m"]) for s in sites.values()
             if s["site"] == "grid" and (s["grid_x"], s["grid_y"]) not in taken]
    return list(dict.fromkeys(extra + cells))


def describe(row: dict) -> str:
    if row["site"] == "search":
        sizes = range(1, row["actuators"] + 1)
        return (f"best of 1 to {row['actuators']} points, effort {row['effort']:g}: "
                + ", ".join(f"{row[f'best_{m}_db']:.2f}" for m in sizes) + " dB")
    return f"({row['x_m']:.3f}, {row['y_m']:.3f}) m: {row['reduction_db']:.2f} dB"


def placement_maps(folder: Path, rows: dict[str, dict], plate: tuple[float, float],
                   grid: list[int]) -> list[str]:
    """A heat map per impact position whose grid is complete (placement-impact-<i>.png),
    with the best pair and triple of points marked where they were searched, and the best
    point of each (best.json) and best sets (sets.json); returns what to print."""
    from matplotlib.figure import Figure

    lines, best = [], {}
    nx, ny = grid
    points = {case: row for case, row in rows.items() if row["site"] != "search"}
    searched = [row for row in rows.values() if row["site"] == "search"]
    for impact in sorted({row["impact"] for row in points.values()}):
        mine = [row for row in points.values() if row["impact"] == impact]
        cells = [row for row in mine if row["site"] == "grid"]
        top = min(mine, key=lambda row: row["reduction_db"])
        best[impact] = top
        lines.append(f"impact {impact}: best point {top['site']} ({top['x_m']:.3f}, "
                     f"{top['y_m']:.3f}) m, {top['reduction_db']:.2f} dB re uncontrolled")
        if not cells or len(cells) < nx * ny:
            continue
        values = np.full((ny, nx), math.nan)
        for row in cells:
            values[row["grid_y"], row["grid_x"]] = row["reduction_db"]
        figure = Figure(figsize=(7.0, 5.5), layout="constrained")
        axes = figure.add_subplot()
        mesh = axes.pcolormesh(np.linspace(0, plate[0], nx + 1), np.linspace(0, plate[1], ny + 1),
                               values, cmap="viridis")
        figure.colorbar(mesh, ax=axes, label="exact optimum's reduction, dB re uncontrolled "
                                             "radiated energy")
        for row in mine:
            if row["site"].startswith("control"):
                axes.plot(row["x_m"], row["y_m"], "o", mfc="none", mec="white", mew=1.5)
                axes.annotate(f"C{row['site'].split()[1]} {row['reduction_db']:.1f} dB",
                              (row["x_m"], row["y_m"]), xytext=(5, 5),
                              textcoords="offset points", color="white", fontsize=8)
        axes.plot(top["x_m"], top["y_m"], "*", color="orange", markersize=14,
                  label=f"best: {top['reduction_db']:.1f} dB")
        for row in searched:
            if row["impact"] == impact and row["effort"] == 0:
                for m, marker in ((2, "s"), (3, "^")):
                    if f"best_{m}_points" in row:
                        xy = np.array(parse_points(row[f"best_{m}_points"]))
                        axes.plot(xy[:, 0], xy[:, 1], marker, mfc="none", mec="red", mew=1.5,
                                  markersize=9, label=f"best {m} points: "
                                                      f"{row[f'best_{m}_db']:.1f} dB")
        axes.plot(*cases.IMPACTS[impact], "x", color="red", markersize=10, mew=2,
                  label=f"impact position {impact}")
        axes.set(xlabel="x (m)", ylabel="y (m)", aspect="equal",
                 title=f"Control force placement, impact position {impact} "
                       f"{cases.IMPACTS[impact]} m")
        axes.legend(loc="upper right", fontsize=8)
        path = folder / f"placement-impact-{impact}.png"
        figure.savefig(path, dpi=120)
        lines.append(f"impact {impact}: map {path}")
    for row in sorted(searched, key=lambda row: (row["impact"], row["effort"])):
        sizes = range(1, row["actuators"] + 1)
        lines.append(f"impact {row['impact']}, effort {row['effort']:g}: best of 1, 2, 3 "
                     f"points " + ", ".join(f"{row[f'best_{m}_db']:.2f}" for m in sizes)
                     + " dB; at the control positions "
                     + ", ".join(f"{row[f'controls_{m}_db']:.2f}" for m in sizes) + " dB")
    (folder / "best.json").write_text(json.dumps(best, indent=2) + "\n")
    if searched:
        (folder / "sets.json").write_text(json.dumps(sorted(
            searched, key=lambda row: (row["impact"], row["effort"])), indent=2) + "\n")
    return lines


def _origin(primary: Primary) -> int:
    return primary.origin


def _radiated(primary: Primary) -> float:
    return primary.radiated


def _receivers(value: ModePath | Primary, rows: slice) -> ModePath | Primary:
    """The part of ``value`` at the receivers ``rows``."""
    return value.receivers(rows)


def _add(a: Correlations, b: Correlations) -> Correlations:
    return a + b
