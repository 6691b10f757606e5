"""Cost of one Radiator step (24 acoustic modes, 513 receivers), in microseconds.

Run: python benchmarks/bench_radiator.py. Cases: a plate ringing freely (the
impact record after the contact), a plate forced at every step (an active force,
the worst case), and 1 us steps (through a contact).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmus.physics.materials import Plate  # noqa: E402
from fmus.physics.plate import PlateDynamics, plate_modes  # noqa: E402
from fmus.physics.radiation import Radiator  # noqa: E402
from fmus.physics.receivers import hemisphere  # noqa: E402


def time_steps(radiator: Radiator, plate: PlateDynamics, h: float, steps: int,
               force: np.ndarray) -> float:
    """Median wall time (us) of radiator.step, the plate stepped in between."""
    spent = np.empty(steps)
    for i in range(steps):
        start = time.perf_counter()
        radiator.step(h, plate.q, plate.v)
        spent[i] = time.perf_counter() - start
        plate.step(h, [force[i]])
    return float(np.median(spent) * 1e6)


def main() -> None:
    modes = plate_modes(Plate(), 2.0 * math.pi * 2500.0)
    start = time.perf_counter()
    radiator = Radiator(modes, hemisphere())
    print(f"setup: {time.perf_counter() - start:.2f} s; {modes.count} modes, "
          f"{radiator.receivers.count} receivers, max_step {radiator.max_step * 1e3:.1f} ms")
    plate = PlateDynamics(modes, [(0.4, 0.35)])
    plate.step(1e-6, [1000.0])
    rng = np.random.default_rng(1)
    cases = [("free, 0.2 ms steps", 2e-4, np.zeros(2000)),
             ("forced every step, 0.2 ms", 2e-4, rng.standard_normal(2000)),
             ("forced, 1 us steps", 1e-6, rng.standard_normal(2000))]
    for name, h, force in cases:
        print(f"{name:28s} {time_steps(radiator, plate, h, force.size, force):7.1f} us/step")


if __name__ == "__main__":
    main()
