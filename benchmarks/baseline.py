"""The benchmarks' common baseline: one uncontrolled 1 s impact run, timed in the same run.

``impactnoise run scenarios/impact_position_1.toml`` without figures, once to build and
warm the FMUs, then timed three times: the median wall and the median CPU time are the
baseline, so one run slowed by the machine does not set every ratio. A benchmark that
runs for minutes times it before and after (the machine's speed drifts over minutes
here) and takes the median of all six runs."""

from __future__ import annotations

import resource
import statistics
import time
from pathlib import Path

from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "impact_position_1.toml"


def cpu_seconds() -> float:
    """CPU time of this process and its finished children, s."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def baseline_run(repeats: int = 3, when: str = "") -> tuple[float, float]:
    """Wall and CPU time (s) of the median of ``repeats`` uncontrolled 1 s runs, printed
    (``when``: said after "baseline")."""
    return median_run(baseline_runs(repeats, when))


def baseline_runs(repeats: int = 3, when: str = "") -> list[tuple[float, float]]:
    """Wall and CPU time (s) of each of ``repeats`` uncontrolled 1 s runs, printed with
    their median."""
    scenario = load_scenario(SCENARIO)
    scenario.run["figures"] = False
    run_scenario(scenario)  # FMUs built and warm: the baseline times the run alone
    runs = []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), cpu_seconds()
        run_scenario(scenario)
        runs.append((time.perf_counter() - wall, cpu_seconds() - cpu))
    wall, cpu = median_run(runs)
    print(f"baseline{when}: uncontrolled 1 s run   wall {wall:7.2f} s   cpu {cpu:7.2f} s   "
          f"(median of {repeats}: {', '.join(f'{w:.2f}' for w, _ in runs)} s)")
    return runs


def median_run(runs: list[tuple[float, float]]) -> tuple[float, float]:
    """The median wall and the median CPU time of ``runs`` (wall, cpu), s."""
    return statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)
