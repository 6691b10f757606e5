"""Run a scenario: the impact system under the impact algorithm, recorded and summarised.

Two series are recorded. ``contact``: the contact and plate at every communication
point and fine sub-step (1 us through a contact, the macro step otherwise).
``acoustics``: radiated power, energy and the pressure at chosen receivers every
``output_interval``. With an output folder, each goes to CSV and Dymola MAT, and the
folder also gets summary.json (the headline figures, each impact, and the stop
condition that ended the run early, if one did), scenario.toml (every setting:
replays the run exactly), manifest.json (what produced it: ``manifest``)
and the figures. The scenario's events, input files and stop conditions act through
manipulators (``orchestrator.cosim.manipulators``, ``orchestrator.impact.stops``).
"""

from __future__ import annotations

import json
import math
import time as wallclock
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fmus.physics.impact import summarize_contacts
from fmus.physics.radiation import ENERGY_REFERENCE, level
from orchestrator.cosim.algorithms import SystemInstance
from orchestrator.cosim.observers import (
    CsvObserver,
    MatObserver,
    MemoryObserver,
    Observer,
    ProgressObserver,
)
from orchestrator.cosim.ssp import System

from .in_process import local_slave
from .manifest import run_manifest, write_manifest
from .multirate import ImpactAlgorithm, StepCounts
from .result import CONTACT_VARIABLES, SERIES_FILES, RunResult, acoustic_variables
from .scenario import Scenario
from .system import impact_system, scenario_manipulators


def run_scenario(scenario: Scenario, folder: str | Path | None = None,
                 progress: bool = False, algorithm: ImpactAlgorithm | None = None,
                 observers: Sequence[Observer] = (), in_process: bool = False) -> RunResult:
    """Run ``scenario``; with ``folder`` write its results there (created). Extra
    ``observers`` record what else a caller needs. ``in_process`` runs the same models
    and algorithm without FMI (``in_process``)."""
    run = scenario.run
    algorithm = algorithm or ImpactAlgorithm(run["macro_step"], run["fine_step"])
    description = impact_system(scenario)
    if folder is not None:
        _record_into(description, Path(folder))
    manipulators = scenario_manipulators(scenario, description)
    system = SystemInstance(description, local_slave) if in_process else description
    acoustic = acoustic_variables(scenario)
    if folder is not None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "scenario.toml").write_text(scenario.resolved())
        write_manifest(folder, run_manifest(scenario, description, algorithm, in_process,
                                            list(SERIES_FILES)))
        contact: MemoryObserver = MatObserver(folder / "contact.mat", CONTACT_VARIABLES)
        acoustics: MemoryObserver = MatObserver(folder / "acoustics.mat", acoustic,
                                                run["output_interval"])
        recorders: list[Observer] = [
            contact, acoustics, CsvObserver(folder / "contact.csv", CONTACT_VARIABLES),
            CsvObserver(folder / "acoustics.csv", acoustic, run["output_interval"])]
    else:
        contact = MemoryObserver(CONTACT_VARIABLES)
        acoustics = MemoryObserver(acoustic, run["output_interval"])
        recorders = [contact, acoustics]
    recorders += observers
    if progress:
        recorders.append(ProgressObserver(run["stop_time"]))
    start = wallclock.perf_counter()
    failure: BaseException | None = None
    try:
        algorithm.run(system, run["stop_time"], recorders, manipulators=manipulators)
    except BaseException as error:
        failure = error
        raise
    finally:  # a failed run still leaves the summary (and figures) of what it computed
        summary = summarize(scenario, contact, acoustics, algorithm.counts,
                            wallclock.perf_counter() - start)
        summary["complete"] = failure is None
        summary["stopped_by"] = algorithm.stopped if failure is None else _why(failure)
        if failure is None and not summary.get("impacts"):
            summary["warnings"] = [f"the sphere never touched the plate in the "
                                   f"{run['stop_time']!r} s run: [run] stop_time too short, "
                                   f"or the sphere starts below the plate or moving away"]
        result = RunResult(scenario, contact, acoustics, summary, folder)
        if folder is not None:
            (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            if run["figures"] and not isinstance(failure, KeyboardInterrupt):
                from .figures import plot_run  # matplotlib is slow to import: only when drawing

                plot_run(result, folder)
            result.files = sorted(folder.iterdir())
    return result


def _why(failure: BaseException) -> str:
    """What ended a run early, in one line."""
    if isinstance(failure, KeyboardInterrupt):
        return "interrupted"
    text = str(failure).strip()
    return f"error: {text.splitlines()[0] if text else type(failure).__name__}"


def _record_into(description: System, folder: Path) -> None:
    """A radiator's pressure record named by a plain file name goes into the run's folder."""
    for component in description.components:
        record = component.parameters.get("pressure_record_file")
        if isinstance(record, str) and record and Path(record).name == record:
            component.parameters["pressure_record_file"] = str(folder / record)


def summarize(scenario: Scenario, contact: MemoryObserver, acoustics: MemoryObserver,
              counts: StepCounts, wall_time: float) -> dict:
    """Headline figures of a run (SI units; what was not reached is null)."""
    summary: dict = {"scenario": scenario.name, "wall_time_s": wall_time,
                     "steps": asdict(counts)}
    if len(contact.time):
        force = contact["contact.contact_force"]
        onsets = np.count_nonzero((force[1:] > 0.0) & (force[:-1] <= 0.0)) + int(force[0] > 0)
        summary["impacts"] = int(onsets)
        summary["simulated_time_s"] = float(contact.time[-1])
        contacts = summarize_contacts(contact.time, force, contact["contact.indentation"],
                                      contact["contact.sphere_velocity"])
        if contacts:
            first = contacts[0]
            summary.update(contact_duration_s=first.duration, peak_contact_force_n=first.peak_force,
                           peak_indentation_m=first.peak_indentation,
                           impact_velocity_m_s=first.impact_velocity,
                           rebound_velocity_m_s=first.rebound_velocity)
        else:
            summary.update(contact_duration_s=None, peak_contact_force_n=None)
        summary["impact_list"] = [  # every contact that has ended
            {"time_s": c.start, "peak_force_n": c.peak_force, "duration_s": c.duration,
             "impulse_n_s": c.impulse, "impact_velocity_m_s": c.impact_velocity,
             "rebound_velocity_m_s": c.rebound_velocity} for c in contacts]
    if len(acoustics.time):
        energy = float(acoustics["radiator.energy"][-1])
        summary["radiated_energy_j"] = energy
        summary["radiated_energy_db_re_1pj"] = level(energy, ENERGY_REFERENCE)
        power = acoustics["radiator.power"]
        summary["peak_radiated_power_w"] = float(power.max())
        if "sphere_radiator.energy" in acoustics.names:  # the two sources' energies added
            sphere = float(acoustics["sphere_radiator.energy"][-1])
            summary["acceleration_noise_energy_j"] = sphere
            total = sphere + energy
            summary["acceleration_noise_share"] = sphere / total if total > 0.0 else None
        if "controller.iteration" in acoustics.names:
            summary["controller"] = controller_periods(acoustics)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in summary.items()}


def controller_periods(acoustics: MemoryObserver) -> dict:
    """What the LMS controller learned, period by period (a period ends at each update
    k = 1, 2, ...; the first starts with the run): the error energy it measured in the
    period the update was made from (J), the energy of the force it played (N^2 s, the
    integral of f^2 over the period's samples), the radiator's energy radiated in the
    period (J) and the reduction so far (the period's radiated energy in dB re the
    first period's)."""
    time, iteration = acoustics.time, acoustics["controller.iteration"]
    updates = np.flatnonzero(np.diff(iteration) > 0) + 1  # the first sample after each update
    bounds = np.concatenate([[0], updates])
    force = acoustics["controller.active_force"]
    dt = np.diff(time, prepend=time[0])
    force_energy = [float(np.sum(force[a:b] ** 2 * dt[a:b]))
                    for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    radiated = np.diff(np.concatenate([[0.0], acoustics["radiator.energy"][updates]]))
    with np.errstate(divide="ignore", invalid="ignore"):
        reduction = 10.0 * np.log10(radiated / radiated[0]) if radiated.size else radiated
    return {"updates": int(iteration[-1]),
            "update_time_s": time[updates].tolist(),  # the first output sample after each
            "period_energy_j": acoustics["controller.period_energy"][updates].tolist(),
            "force_energy_n2_s": force_energy,
            "radiated_energy_j": radiated.tolist(),
            "reduction_db_re_first_period": [v if math.isfinite(v) else None  # JSON: null
                                             for v in reduction.tolist()]}
