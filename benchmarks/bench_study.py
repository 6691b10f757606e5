"""The thesis study (``impactnoise study thesis``) against one uncontrolled 1 s impact run.

Baseline, in the same run: ``impactnoise run scenarios/impact_position_1.toml`` (the
uncontrolled 1 s co-simulation, no figures), wall and CPU time, three times before the
study and three times after: the median of the six. Then the whole study
(twelve cases, every column: thesis LMS, accelerated, exact optimum, coupled
verification, iterative learning, constrained variants, report) with the wall time
of each stage summed over the processes, and the whole as a ratio to the baseline.
Goal: the whole study within 40 baseline runs on 2 cores.

    python benchmarks/bench_study.py [--physics correct|thesis-literal|both] [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from baseline import baseline_runs, cpu_seconds, median_run
from results import add_save_option, saved

from orchestrator.study import cases, thesis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--physics", choices=("correct", "thesis-literal", "both"),
                        default="correct")
    parser.add_argument("--quick", action="store_true", help="the reduced-size study")
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark(args)


def benchmark(args: argparse.Namespace) -> None:
    """The baseline runs before, the study, the baseline runs after, printed."""
    before = baseline_runs(when=" before the study")
    physics = tuple(cases.PHYSICS) if args.physics == "both" else (args.physics,)
    size = cases.QUICK if args.quick else cases.FULL
    with tempfile.TemporaryDirectory(prefix="bench_study_") as folder:
        wall, cpu = time.perf_counter(), cpu_seconds()
        report = thesis.thesis_study(Path(folder), size, physics, jobs=2)
        study_wall, study_cpu = time.perf_counter() - wall, cpu_seconds() - cpu
        timings = (Path(report).parent / "timings.txt").read_text() \
            if (Path(report).parent / "timings.txt").exists() else ""
    runs = before + baseline_runs(when=" after the study")
    base_wall, _ = median_run(runs)
    print(f"baseline: the median of those {len(runs)} runs, wall {base_wall:.2f} s")
    print(f"study thesis ({', '.join(physics)}, {'reduced' if args.quick else 'full'} size, "
          f"2 processes)")
    print(timings, end="")
    print(f"  whole study: wall {study_wall:8.1f} s   cpu {study_cpu:8.1f} s   "
          f"= {study_wall / base_wall:6.1f} baseline runs (goal: at most 40)")


if __name__ == "__main__":
    main()
