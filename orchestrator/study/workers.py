"""How many processes a study runs at once, from the machine's cores and free memory.

The memory a study needs is the main process's plus each worker's, at their peaks, as
``benchmarks/bench_study.py`` measures them (proportional set size: the pages forked
workers share with the main process are counted once), rounded up.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import psutil

GB = 1e9
MEMORY = {"full": (4.6 * GB, 3.1 * GB), "quick": (0.3 * GB, 0.2 * GB)}  # main, per worker


@dataclass(frozen=True)
class Workers:
    """The workers chosen, the memory they are expected to need and what is available (B)."""

    count: int
    expected: float
    available: float

    def line(self) -> str:
        return (f"{self.count} worker{'s' * (self.count != 1)}, about "
                f"{self.expected / GB:.1f} GB of memory expected "
                f"({self.available / GB:.1f} GB available)")


def choose(size: str, asked: int | None = None, cores: int | None = None,
           available: float | None = None) -> Workers:
    """``asked`` workers, else as many as the cores and the available memory allow;
    ValueError in one line when the memory cannot hold the main process and one worker."""
    main, worker = MEMORY[size]
    cores = cores or os.cpu_count() or 1
    available = psutil.virtual_memory().available if available is None else available
    if asked is None:
        fits = math.floor((available - main) / worker)
        if fits < 1:
            raise ValueError(f"the {size} study needs about {(main + worker) / GB:.1f} GB of "
                             f"memory for its main process and one worker; "
                             f"{available / GB:.1f} GB is available")
        asked = min(cores, fits)
    return Workers(asked, main + asked * worker, available)
