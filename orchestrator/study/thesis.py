"""The thesis study: impact positions 1 to 3 times control positions 1 to 4 (Table 5.1).

Positions (m, thesis Table 3.2): 1 (0.4, 0.35), 2 (0.6, 0.6), 3 (0.3, 0.15); control
positions 1 to 3 are the impact positions. Control position 4 is not given in the
thesis; ours is (0.455, 0.585): a point where every one of the 24 radiating modes has
|phi| >= 0.21 (the largest such minimum on the plate: no radiating mode is out of its
reach), and placed as the thesis's discussion of its Table 5.1 requires: the closest
control position to impact position 2, nearer to impact position 1 than control
position 2 is, and farther from impact position 3 than control position 1 is.

Per physics (``correct``: DESIGN.md's; ``thesis-literal``: B with (1 - nu), no
retarded time), the study co-simulates each impact uncontrolled and each control
point's secondary path, identifies the force of every case on the linear model
(thesis LMS, conjugate gradient, exact optimum, latencies, effort penalty, peak
limit), plays the optimum in the full co-simulation (coupled verification) and
learns from the coupled runs (iterative learning). The record starts at the first
macro grid point after the contact's onset and lasts ``record`` seconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fmus.control.quadratic import QuadraticForm
from fmus.physics.materials import GRAVITY

from ..errors import StudyError
from ..scenario import Scenario, scenario_from_dict
from . import paths
from .identification import Identification, Options, identify, rms
from .verification import Learning, coupled, learn

IMPACTS = {1: (0.4, 0.35), 2: (0.6, 0.6), 3: (0.3, 0.15)}  # m
CONTROLS = {**IMPACTS, 4: (0.455, 0.585)}  # m
TABLE_5_1 = {  # dB, the thesis's reductions (impact, control)
    (1, 1): -31.1, (1, 2): -12.9, (1, 3): -7.3, (1, 4): -7.6,
    (2, 1): -6.4, (2, 2): -30.3, (2, 3): -7.2, (2, 4): -8.1,
    (3, 1): -12.0, (3, 2): -10.3, (3, 3): -27.9, (3, 4): -11.5,
}
PHYSICS = {"correct": False, "thesis-literal": True}  # name -> [plate] thesis_literal
DROP_HEIGHT = 0.05  # m, the thesis's


@dataclass(frozen=True)
class Size:
    """How big a study is: record length (s) after the impact, receivers, the sphere's
    height above the plate at t = 0 (m; it moves at the thesis's impact speed), the
    plate's loss factor (None: the thesis's 0.02) and the iteration counts.

    The cost is the energy of the whole event, so the sound must die away within the
    record: it does in the thesis's 1 s (the uncontrolled level falls by about 74 dB);
    a short record needs a damped plate."""

    record: float = 1.0
    receivers: int = 513
    start_height: float = DROP_HEIGHT
    loss_factor: float | None = None
    options: Options = Options()
    learning_iterations: int = 5


FULL = Size()
QUICK = Size(record=0.05, receivers=16, start_height=1e-3, loss_factor=0.5,
             learning_iterations=3)


LISTENING = 4  # samples per macro step of the records the acoustics are taken from


@dataclass
class Case:
    """One impact position and control position, and everything found for it."""

    impact: int
    control: int
    scenario: Scenario
    identification: Identification
    learning: Learning

    @property
    def collocated(self) -> bool:
        return self.impact == self.control

    def row(self) -> dict[str, float | int | str]:
        """The case's line of the table: reductions in dB, forces in N."""
        ident, final = self.identification, self.learning.final
        return {
            "impact": self.impact, "control": self.control,
            "thesis_table_5_1_db": TABLE_5_1[(self.impact, self.control)],
            "thesis_lms_db": ident.lms_db, "accelerated_db": ident.accelerated_db,
            "exact_optimum_db": ident.optimum_db,
            "coupled_db": self.learning.runs[0].reduction_db,
            "learning_db": final.reduction_db, "learning_runs": len(self.learning.runs),
            "latency_0.2ms_db": ident.latency.get(2e-4, math.nan),
            "latency_1ms_db": ident.latency.get(1e-3, math.nan),
            "effort_penalty_db": ident.effort["reduction_db"],
            "peak_limited_db": ident.peak["reduction_db"],
            "force_rms_n": rms(final.record), "force_peak_n": float(np.abs(final.record).max()),
            "eq246_lms_db": ident.eq246_db, "eq246_step_fraction": ident.eq246_fraction,
            "lms_alpha_n2_per_pa2": ident.thesis_alpha,
        }


@dataclass
class Study:
    """The cases of one physics, with what every case shares."""

    physics: str
    size: Size
    sample_period: float
    cases: list[Case] = field(default_factory=list)
    uncontrolled: dict[int, paths.CoSimulation] = field(default_factory=dict)
    primary: dict[int, paths.Pressures] = field(default_factory=dict)
    origin: dict[int, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)  # stage -> wall time, s
    listening: dict[int, np.ndarray] = field(default_factory=dict)  # impact -> uncontrolled

    def listening_records(self, case: Case) -> tuple[dict[str, np.ndarray], float]:
        """The uncontrolled and the controlled (final learned run) pressures (R, n k) in Pa
        every T / k (k = LISTENING, and the interval dt in s): the radiator FMU stepped
        within each macro step, fine enough to resolve the radiated band (to 2.5 kHz),
        which 0.2 ms samples alias."""
        with self.stage("listening records (radiation at T / 4)"):
            if case.impact not in self.listening:
                self.listening[case.impact] = paths.radiate(
                    case.scenario, self.uncontrolled[case.impact].history, LISTENING).samples()
            controlled = paths.radiate(case.scenario, case.learning.final.run.history,
                                       LISTENING).samples()
        return ({"uncontrolled": self.listening[case.impact], "controlled": controlled},
                self.sample_period / LISTENING)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Add the wall time of the block to stage ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start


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
                "figures": False},
        "contact": {"drop_height": size.start_height,
                    "initial_velocity": math.sqrt(speed_squared)},
        "plate": plate, "radiator": {"receiver_count": size.receivers}})


def onset_grid(run: paths.CoSimulation, sample_period: float) -> int:
    """The first macro grid point at or after the first contact."""
    contact = run.result.contact
    onset = contact.time[np.argmax(contact["contact.contact_force"] > 0.0)]
    return math.ceil(onset / sample_period - 1e-9)


def run_study(folder: Path, physics: str = "correct", size: Size = FULL,
              cases: list[tuple[int, int]] | None = None,
              say: Callable[[str], None] = print) -> Study:
    """Run the study of one physics; work files go to ``folder``."""
    if physics not in PHYSICS:
        raise ValueError(f"physics {physics!r} is not one of {sorted(PHYSICS)}")
    chosen = cases or sorted(TABLE_5_1)
    T = case_scenario(size, physics, 1, 1).run["macro_step"]
    study = Study(physics, size, T)
    for impact in sorted({i for i, _ in chosen}):
        scenario = case_scenario(size, physics, impact, impact)
        say(f"{physics}: impact {impact}, uncontrolled co-simulation")
        with study.stage("uncontrolled co-simulation"):
            run = study.uncontrolled[impact] = paths.cosimulate(scenario, pressures=True)
        with study.stage("primary paths (radiation through the FMU)"):
            study.primary[impact] = paths.radiate(scenario, run.history)
        study.origin[impact] = onset_grid(run, T)
    secondary = {}
    for control in sorted({c for _, c in chosen}):
        scenario = case_scenario(size, physics, 1, control)
        say(f"{physics}: control {control}, secondary path")
        with study.stage("secondary paths (plate and radiator FMUs)"):
            secondary[control] = paths.radiate(scenario, paths.secondary_history(scenario))
    length = round(size.record / T)
    for impact, control in chosen:
        say(f"{physics}: impact {impact}, control {control}: identification, verification, "
            f"learning")
        scenario = case_scenario(size, physics, impact, control)
        origin = study.origin[impact]
        folder_case = folder / physics / f"impact-{impact}-control-{control}"
        with study.stage("identification (linear model)"):
            form = QuadraticForm.from_channels(
                paths.channels(study.primary[impact], secondary[control], origin), length)
            primary = study.primary[impact]
            ident = identify(form, T, float(np.mean(primary.areas)) * T / primary.impedance,
                             size.options)
        uncontrolled = study.uncontrolled[impact].result.summary["radiated_energy_j"]
        with study.stage("coupled verification"):
            first = coupled(scenario, ident.optimum, origin, uncontrolled, folder_case / "run0")
        with study.stage("iterative learning"):
            learning = learn(scenario, secondary[control], ident.optimum, origin, uncontrolled,
                             folder_case, iterations=size.learning_iterations, first_run=first)
        study.cases.append(Case(impact, control, scenario, ident, learning))
    return study


def _physics_job(physics: str, folder: Path, size: Size) -> tuple[dict, dict[str, float]]:
    """One physics's study and its report, in a worker process: (report, timings)."""
    from .report import write_study_report

    def say(message: str) -> None:
        print(f"  {message}", flush=True)

    study = run_study(folder, physics, size, say=say)
    with study.stage("report (tables, figures, acoustics, listening records included)"):
        written = write_study_report(study, folder / physics)
    return written, study.timings


def thesis_study(folder: Path, size: Size = FULL, physics: tuple[str, ...] = tuple(PHYSICS),
                 jobs: int = 2) -> Path:
    """The whole study: each physics in its own process (``jobs`` at once), then report.md."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from .report import write_report

    unknown = [name for name in physics if name not in PHYSICS]
    if unknown:
        raise ValueError(f"physics {unknown} unknown; allowed: {sorted(PHYSICS)}")
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, min(jobs, len(physics))),
                             mp_context=get_context("spawn")) as pool:
        futures = {name: pool.submit(_physics_job, name, folder, size) for name in physics}
        results, failures = {}, {}
        for name, future in futures.items():
            try:
                results[name] = future.result()
            except Exception as error:  # noqa: BLE001 - the other physics still gets reported
                failures[name] = f"{type(error).__name__}: {error}"
    if not results:
        raise StudyError("; ".join(f"{name}: {why}" for name, why in failures.items()))
    timings: dict[str, float] = {}
    for _, stages in results.values():
        for stage, seconds in stages.items():
            timings[stage] = timings.get(stage, 0.0) + seconds
    timings["whole study (wall time)"] = time.perf_counter() - start
    (folder / "timings.txt").write_text("".join(f"  {stage:<45}{seconds:9.1f} s\n"
                                                for stage, seconds in timings.items()))
    label = "full size" if size == FULL else "reduced size"
    report = write_report(folder, {name: written for name, (written, _) in results.items()},
                          timings, label)
    if failures:  # what finished is on disk and in the report; the failure is not hidden
        raise StudyError(f"report {report} written without "
                           + "; ".join(f"{name} ({why})" for name, why in failures.items()))
    return report
