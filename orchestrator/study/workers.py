"""How many processes a study runs at once, from the machine's cores and free memory.

A physics's shared runs come first, then its cases: the memory a study needs is the
larger of the main process's and its run workers' peaks in the first stage and the main
process's and its case workers' in the second, as ``benchmarks/bench_study.py``
measures them (proportional set size: the pages forked workers share with the main
process are counted once), rounded up.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import psutil

GB = 1e9


@dataclass(frozen=True)
class Memory:
    """Peak memory (B) of the main process and of each worker, in each stage."""

    main_runs: float
    run_worker: float
    main_cases: float
    case_worker: float

    def expected(self, workers: int) -> float:
        return max(self.main_runs + workers * self.run_worker,
                   self.main_cases + workers * self.case_worker)


MEMORY = {"full": Memory(0.3 * GB, 0.4 * GB, 0.3 * GB, 0.9 * GB),
          "quick": Memory(0.3 * GB, 0.2 * GB, 0.3 * GB, 0.2 * GB)}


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
    memory = MEMORY[size]
    cores = cores or os.cpu_count() or 1
    available = psutil.virtual_memory().available if available is None else available
    if asked is None:
        if memory.expected(1) > available:
            raise ValueError(f"the {size} study needs about {memory.expected(1) / GB:.1f} GB "
                             f"of memory for its main process and one worker; "
                             f"{available / GB:.1f} GB is available")
        asked = max(n for n in range(1, cores + 1) if memory.expected(n) <= available)
    return Workers(asked, memory.expected(asked), available)
