"""Centre impact against the number of plate modes kept: peak force, contact time, cost.

Run: python benchmarks/bench_contact_convergence.py. The monolithic reference solver
(fmus.physics.impact, 1 us steps, 1 ms record) keeps the lowest N plate modes; the
baseline is the full set up to pi / dt (5,748 modes), run in the same process. Wall and
CPU time: each the best of three runs.
docs/physics/checks.md quotes 24 modes ~ 1824 N, 343 ~ 1715 N, 5,748 ~ 1710 N.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from results import add_save_option, saved  # noqa: E402

from fmus.physics.impact import (  # noqa: E402
    ContactSummary,
    ImpactSetup,
    simulate_contact,
    summarize_contact,
)
from fmus.physics.plate import PlateModes  # noqa: E402

MODE_COUNTS = (6, 24, 50, 100, 343, 1000, 2000, 5748)
QUOTED_PEAK = {24: 1824.0, 343: 1715.0, 5748: 1710.0}  # N, docs/physics/checks.md
RECORD = 1e-3  # s
REPEATS = 3  # wall and CPU time: each the best of this many runs


def run(setup: ImpactSetup, modes: PlateModes) -> tuple[ContactSummary, float, float]:
    """Contact figures and the best wall and CPU times (s) of one 1 ms run with these
    modes."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(REPEATS):
        start, start_cpu = time.perf_counter(), time.process_time()
        history = simulate_contact(setup, RECORD, modes=modes)
        best = min(best, time.perf_counter() - start)
        best_cpu = min(best_cpu, time.process_time() - start_cpu)
    summary = summarize_contact(history.time, history.force, history.indentation,
                                history.sphere_velocity)
    return summary, best, best_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark()


def benchmark() -> None:
    """Every mode count's run, printed against the full set's."""
    setup = ImpactSetup()
    every_mode = setup.modes()
    assert every_mode.count == MODE_COUNTS[-1], every_mode.count
    results = {count: run(setup, every_mode.subset(count)) for count in MODE_COUNTS}
    base, base_time, _ = results[MODE_COUNTS[-1]]
    print(f"centre impact {setup.impact_point} m, dt {setup.step * 1e6:g} us, "
          f"baseline: all {every_mode.count} modes (up to pi/dt)")
    print(f"{'modes':>6} {'f_max kHz':>9} {'F_max N':>9} {'dF':>8} {'quoted N':>8} "
          f"{'t_c us':>8} {'dt_c':>8} {'wall ms':>8} {'x base':>7} {'cpu ms':>8}")
    for count, (summary, wall, cpu) in results.items():
        f_max = every_mode.frequency[count - 1] / 1e3
        design = f"{QUOTED_PEAK[count]:8.0f}" if count in QUOTED_PEAK else f"{'':8}"
        print(f"{count:6d} {f_max:9.2f} {summary.peak_force:9.1f} "
              f"{summary.peak_force / base.peak_force - 1:+8.2%} {design} "
              f"{summary.duration * 1e6:8.1f} {summary.duration / base.duration - 1:+8.2%} "
              f"{wall * 1e3:8.1f} {wall / base_time:7.2f} {cpu * 1e3:8.1f}")


if __name__ == "__main__":
    main()
