"""The benchmarks' common baseline: one uncontrolled 1 s impact run, timed in the same run.

``impactnoise run scenarios/impact_position_1.toml`` without figures, once to build and
warm the FMUs, then timed three times: the median run (wall and CPU) is the baseline, so
one run slowed by the machine does not set every ratio."""

from __future__ import annotations

import resource
import time
from pathlib import Path

from orchestrator.run import run_scenario
from orchestrator.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "impact_position_1.toml"


def cpu_seconds() -> float:
    """CPU time of this process and its finished children, s."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def baseline_run(repeats: int = 3) -> tuple[float, float]:
    """Wall and CPU time (s) of the median of ``repeats`` uncontrolled 1 s runs, printed."""
    scenario = load_scenario(SCENARIO)
    scenario.run["figures"] = False
    run_scenario(scenario)  # FMUs built and warm: the baseline times the run alone
    runs = []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), cpu_seconds()
        run_scenario(scenario)
        runs.append((time.perf_counter() - wall, cpu_seconds() - cpu))
    wall, cpu = sorted(runs)[len(runs) // 2]
    print(f"baseline: uncontrolled 1 s run   wall {wall:7.2f} s   cpu {cpu:7.2f} s   (median of "
          f"{repeats}: {', '.join(f'{w:.2f}' for w, _ in runs)} s)")
    return wall, cpu
