"""The thesis study: impact positions 1 to 3 times control positions 1 to 4 (Table 5.1).

Positions (m, thesis Table 3.2): 1 (0.4, 0.35), 2 (0.6, 0.6), 3 (0.3, 0.15); control
positions 1 to 3 are the impact positions. Control position 4 is not given in the
thesis; ours is (0.455, 0.585): a point where every one of the 24 radiating modes has
|phi| >= 0.21 (the largest such minimum on the plate: no radiating mode is out of its
reach), and placed as the thesis's discussion of its Table 5.1 requires: the closest
control position to impact position 2, nearer to impact position 1 than control
position 2 is, and farther from impact position 3 than control position 1 is.

Per physics (``correct``: docs/physics/corrections.md's; ``thesis-literal``: B with
(1 - nu), no retarded time), the study co-simulates each impact uncontrolled and each
control point's secondary path, identifies the force of every case on the linear model
(thesis LMS, conjugate gradient, exact optimum, latencies, effort penalty, peak limit),
plays the optimum in the full co-simulation (coupled verification) and learns from the
coupled runs (iterative learning). The record starts at the first
macro grid point after the contact's onset and lasts ``record`` seconds.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from fmus.build import ensure_fmus
from fmus.physics.materials import GRAVITY
from orchestrator.cosim import instances, interrupts
from orchestrator.cosim.errors import StudyError
from orchestrator.cosim.ssp import model_description
from orchestrator.impact.scenario import Scenario, scenario_from_dict

from . import paths
from .cases import (
    CONTROLS,
    DROP_HEIGHT,
    FULL,
    IMPACTS,
    PHYSICS,
    TABLE_5_1,
    Case,
    Size,
    Study,
)
from .identification import identify
from .verification import coupled, learn

IDENTIFICATION_STAGE = "identification (linear model)"
OUTPUT_INTERVAL = 0.01  # s: the study reads only the final energy; a sample reads every pressure

def case_scenario(size: Size, physics: str, impact: int, control: int) -> Scenario:
    """The scenario of one case: the sphere starts ``start_height`` above the impact point
    at the impact speed of a 5 cm drop; the run lasts the record plus the fall."""
    speed_squared = 2.0 * GRAVITY * (DROP_HEIGHT - size.start_height)
    fall = (math.sqrt(speed_squared + 2 * GRAVITY * size.start_height)
            - math.sqrt(speed_squared)) / GRAVITY
    T = scenario_from_dict({}).run["macro_step"]
    stop = round((fall + size.record) / T + 1) * T
    (ix, iy), (cx, cy) = IMPACTS[impact], CONTROLS[control]
    plate = {"impact_x": ix, "impact_y": iy, "control_x": cx, "control_y": cy,
             "thesis_literal": PHYSICS[physics]}
    if size.loss_factor is not None:
        plate["loss_factor"] = size.loss_factor
    return scenario_from_dict({
        "run": {"name": f"impact-{impact}-control-{control}", "stop_time": stop,
                "figures": False, "output_interval": OUTPUT_INTERVAL},
        "contact": {"drop_height": size.start_height,
                    "initial_velocity": math.sqrt(speed_squared)},
        "plate": plate, "radiator": {"receiver_count": size.receivers}})


def onset(run: paths.CoSimulation) -> float:
    """The time (s) of the first contact: the first sample with a contact force."""
    contact = run.result.contact
    return float(contact.time[np.argmax(contact["contact.contact_force"] > 0.0)])


def onset_grid(run: paths.CoSimulation, sample_period: float) -> int:
    """The first macro grid point at or after the first contact."""
    return math.ceil(onset(run) / sample_period - 1e-9)


def prepare(physics: str, size: Size, chosen: list[tuple[int, int]],
            say: Callable[[str], None] = print, pool: Executor | None = None,
            records: Path | None = None) -> Study:
    """What the cases of one physics share: each impact co-simulated uncontrolled (its
    primary paths) and each control point's secondary path; the runs go to ``pool`` when
    given. Their pressure records are kept in ``records`` when given (the study's runs'
    too), and the cases read them from there a chunk at a time; else held in memory."""
    if physics not in PHYSICS:
        raise ValueError(f"physics {physics!r} is not one of {sorted(PHYSICS)}")
    T = case_scenario(size, physics, 1, 1).run["macro_step"]
    study = Study(physics, size, T, records=records)
    submit = pool.submit if pool is not None else _now
    impacts = {i: submit(_uncontrolled, case_scenario(size, physics, i, i), records)
               for i in sorted({i for i, _ in chosen})}
    controls = {c: submit(_secondary, case_scenario(size, physics, 1, c), records)
                for c in sorted({c for _, c in chosen})}
    for impact, future in impacts.items():
        run, timings = awaited(future)
        say(f"{physics}: impact {impact}, uncontrolled co-simulation")
        study.uncontrolled[impact], study.primary[impact] = run, run.radiated
        study.origin[impact] = onset_grid(run, T)
        study.add(timings)
    for control, future in controls.items():
        study.secondary[control], timings = awaited(future)
        say(f"{physics}: control {control}, secondary path")
        study.add(timings)
    return study


def run_case(study: Study, impact: int, control: int, folder: Path) -> Case:
    """Identify, verify and learn the force of one case; work files go to ``folder``."""
    size, T = study.size, study.sample_period
    scenario = case_scenario(size, study.physics, impact, control)
    origin, primary = study.origin[impact], study.primary[impact]
    folder_case = folder / study.physics / f"impact-{impact}-control-{control}"
    with study.stage(IDENTIFICATION_STAGE):
        ident = identify(study.form(impact, control), T,
                         float(np.mean(primary.areas)) * T / primary.impedance, size.options)
    uncontrolled = study.uncontrolled[impact].result.summary["radiated_energy_j"]
    with study.stage("coupled verification"):
        first = coupled(scenario, ident.optimum, origin, uncontrolled, folder_case / "run0",
                        records=study.records)
    with study.stage("iterative learning"):
        learning = learn(scenario, study.secondary[control], ident.optimum, origin,
                         uncontrolled, folder_case, iterations=size.learning_iterations,
                         first_run=first, spectra=study.path_spectra(control),
                         records=study.records)
    return Case(impact, control, scenario, ident, learning,
                origin * T - onset(study.uncontrolled[impact]))


def run_study(folder: Path, physics: str = "correct", size: Size = FULL,
              cases: list[tuple[int, int]] | None = None,
              say: Callable[[str], None] = print) -> Study:
    """Run the study of one physics in this process; work files go to ``folder``."""
    chosen = cases or sorted(TABLE_5_1)
    study = prepare(physics, size, chosen, say)
    for impact, control in chosen:
        say(f"{physics}: impact {impact}, control {control}: identification, verification, "
            f"learning")
        study.cases.append(run_case(study, impact, control, folder))
    return study


def awaited(future: Future) -> Any:
    """The future's result, taking an interrupt while it waits (``cosim.interrupts``)."""
    while True:
        interrupts.check()
        try:
            return future.result(timeout=0.2)
        except TimeoutError:
            continue


@contextmanager
def stopping(pool: ProcessPoolExecutor) -> Iterator[ProcessPoolExecutor]:
    """``pool``, shut down when the block ends; on an error its queued work is cancelled,
    and on an interrupt its processes are ended at once, not waited for."""
    try:
        yield pool
    except KeyboardInterrupt:
        processes = list(getattr(pool, "_processes", {}).values())  # no public handle
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.kill()
        for process in processes:
            process.join(timeout=10)
        raise
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _now(function: Callable, *args):
    """A finished future of ``function(*args)``."""
    future: Future = Future()
    future.set_result(function(*args))
    return future


def _uncontrolled(scenario: Scenario, records: Path | None) -> tuple[paths.CoSimulation, dict]:
    """An impact's uncontrolled co-simulation with its pressures, and the stage timing."""
    timer = Study("", FULL, 0.0)
    with timer.stage("uncontrolled co-simulation (primary paths)"):
        run = paths.cosimulate(scenario, pressures=True, modal=False, records=records)
    return run, timer.timings


def _secondary(scenario: Scenario, records: Path | None) -> tuple[paths.Pressures, dict]:
    """A control point's secondary path (pressures of a unit hat force) and the timing."""
    timer = Study("", FULL, 0.0)
    with timer.stage("secondary paths (plate and radiator FMUs)"):
        secondary = paths.radiate(scenario, paths.secondary_history(scenario), records=records)
    return secondary, timer.timings


REPORT_STAGE = "report (tables, figures, acoustics, listening records included)"
_SHARED: dict[str, Study] = {}  # a case worker's studies, by physics (set as it starts)


def _worker() -> None:
    """Worker initialiser: FMU instances kept between the worker's runs."""
    instances.keep_for_process()


def _share(studies: dict[str, Study]) -> None:
    """Case worker initialiser: the prepared studies (inherited when forked), and FMU
    instances kept between the worker's runs."""
    _SHARED.update(studies)
    instances.keep_for_process()


def _case_job(physics: str, impact: int, control: int, folder: Path) -> tuple[dict, dict, dict]:
    """One case and its figures and acoustics, in a worker: (row, report, stage timings)."""
    from .report import case_report, case_row

    shared = _SHARED[physics]
    study = dataclasses.replace(shared, cases=[], timings={})
    print(f"  {physics}: impact {impact}, control {control}: identification, verification, "
          f"learning", flush=True)
    case = run_case(study, impact, control, folder)
    with study.stage(REPORT_STAGE):
        written = case_report(study, case, folder / physics)
    case.learning.final.run.radiated.discard()
    return case_row(study, case), written, study.timings


def thesis_study(folder: Path, size: Size = FULL, physics: tuple[str, ...] = tuple(PHYSICS),
                 jobs: int = 2,
                 sections: Sequence[tuple[str, Callable[[Path], str]]] = ()) -> Path:
    """The whole study, ``jobs`` processes at once: every physics's shared runs, then every
    case (identification, verification, learning, its figures and acoustics), then the
    tables and report.md. A case that fails is left out and named; the rest is reported.
    ``sections``: (stage name, what writes a report section into ``folder`` and returns
    its markdown), run after the cases, in the report after the tables."""
    from multiprocessing import get_all_start_methods, get_context

    from .html import write_html
    from .report import physics_report, write_report

    unknown = [name for name in physics if name not in PHYSICS]
    if unknown:
        raise ValueError(f"physics {unknown} unknown; allowed: {sorted(PHYSICS)}")
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    chosen = sorted(TABLE_5_1)
    context = get_context("fork" if "fork" in get_all_start_methods() else "spawn")

    def say(message: str) -> None:
        print(f"  {message}", flush=True)

    for fmu in ensure_fmus().values():  # parsed here once: forked workers inherit it
        model_description(fmu)
    failures: list[str] = []
    done: dict[str, list[tuple[dict, dict]]] = {name: [] for name in physics}
    studies: dict[str, Study] = {}
    for name in physics:  # one physics at a time: its shared data, then its cases
        (folder / name).mkdir(parents=True, exist_ok=True)
        # the runs' pressure records (0.2 GB each), on file beside the results until done
        with tempfile.TemporaryDirectory(prefix=".records-", dir=folder) as records:
            with stopping(ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                              initializer=_worker)) as pool:
                study = studies[name] = prepare(name, size, chosen, say, pool, Path(records))
            with stopping(ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                              initializer=_share, initargs=({name: study},))
                          ) as pool:
                # the collocated cases learn over several coupled runs: the longest go first
                futures = {key: pool.submit(_case_job, name, *key, folder)
                           for key in sorted(chosen, key=lambda key: key[0] != key[1])}
                for impact, control in chosen:
                    try:
                        row, written, case_timings = awaited(futures[(impact, control)])
                    except Exception as error:  # the other cases still get reported
                        failures.append(f"{name} case {impact}-{control} "
                                        f"({type(error).__name__}: {error})")
                        continue
                    done[name].append((row, written))
                    study.add(case_timings)
            study.release()  # the next physics's workers need none of it
    results = {}
    for name, study in studies.items():
        if done[name]:
            with study.stage(REPORT_STAGE):
                results[name] = physics_report(name, size, [row for row, _ in done[name]],
                                               [written for _, written in done[name]],
                                               folder / name)
    if not results:
        raise StudyError("; ".join(failures))
    timings: dict[str, float] = {}
    for study in studies.values():
        for stage, seconds in study.timings.items():
            timings[stage] = timings.get(stage, 0.0) + seconds
    extra = []
    for stage, write in sections:
        began = time.perf_counter()
        extra.append(write(folder))
        timings[stage] = time.perf_counter() - began
    timings["whole study (wall time)"] = time.perf_counter() - start
    (folder / "timings.txt").write_text("".join(f"  {stage:<45}{seconds:9.1f} s\n"
                                                for stage, seconds in timings.items()))
    label = "full size" if size == FULL else "reduced size"
    report = write_report(folder, results, timings, label, extra)
    if failures:  # what finished is on disk and in the report; the failure is not hidden
        raise StudyError(f"report {report} written without " + "; ".join(failures))
    write_html(report)
    return report
