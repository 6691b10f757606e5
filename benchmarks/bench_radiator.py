"""Cost of one Radiator step (24 acoustic modes, 513 receivers), in microseconds.

Run: python benchmarks/bench_radiator.py. Cases: a plate ringing freely (the
impact record after the contact), a plate forced at every step (an active force,
the worst case), and 1 us steps (through a contact). Each step is followed by a read
of the power and energy, or of those and all 513 pressures (outputs are computed when
read). BLAS runs on one thread, as in the FMUs. Wall and CPU time are medians of single
steps, and CPU time also their mean: forced intervals are evaluated in blocks, so one
step in a block's length carries the block's cost, which only the mean shows.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from results import add_save_option, saved  # noqa: E402

from fmus.physics.materials import Plate  # noqa: E402
from fmus.physics.plate import PlateDynamics, plate_modes  # noqa: E402
from fmus.physics.radiation import Radiator  # noqa: E402
from fmus.physics.receivers import hemisphere  # noqa: E402


def time_steps(radiator: Radiator, plate: PlateDynamics, h: float, steps: int,
               force: np.ndarray, pressures: bool) -> tuple[float, float, float]:
    """Median wall and CPU time and mean CPU time (us) of radiator.step and the read of
    its power and energy (and pressures), the plate stepped in between."""
    wall, cpu = np.empty(steps), np.empty(steps)
    for i in range(steps):
        start, start_cpu = time.perf_counter(), time.process_time()
        radiator.step(h, plate.q, plate.v)
        _ = radiator.power, radiator.energy, radiator.pressure[0] if pressures else None
        wall[i], cpu[i] = time.perf_counter() - start, time.process_time() - start_cpu
        plate.step(h, [force[i]])
    return float(np.median(wall) * 1e6), float(np.median(cpu) * 1e6), float(np.mean(cpu) * 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark()


def benchmark() -> None:
    """Every case's steps, timed and printed."""
    threadpool_limits(limits=1, user_api="blas")
    modes = plate_modes(Plate(), 2.0 * math.pi * 2500.0)
    start = time.perf_counter()
    radiator = Radiator(modes, hemisphere())
    print(f"setup: {time.perf_counter() - start:.2f} s; {modes.count} modes, "
          f"{radiator.receivers.count} receivers, max_step {radiator.max_step * 1e3:.1f} ms")
    plate = PlateDynamics(modes, [(0.4, 0.35)])
    plate.step(1e-6, [1000.0])
    for _ in range(200):  # past the forced intervals of the first push: free ringing
        radiator.step(2e-4, plate.q, plate.v)
        plate.step(2e-4, [0.0])
    rng = np.random.default_rng(1)
    cases = [("free, 0.2 ms steps", 2e-4, np.zeros(2000)),
             ("forced every step, 0.2 ms", 2e-4, rng.standard_normal(2000)),
             ("forced, 1 us steps", 1e-6, rng.standard_normal(2000))]
    print(f"{'case':28s} {'read':>22s} {'wall us':>8s} {'cpu us':>8s} {'mean cpu':>8s}")
    for name, h, force in cases:
        for pressures in (False, True):
            wall, cpu, mean = time_steps(radiator, plate, h, force.size, force, pressures)
            read = "power, energy" + (", 513 p" if pressures else "")
            print(f"{name:28s} {read:>22s} {wall:8.1f} {cpu:8.1f} {mean:8.1f}")


if __name__ == "__main__":
    main()
