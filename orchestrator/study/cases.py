"""The thesis study's cases: positions, the thesis's Table 5.1, sizes, and what a case and
a study hold (docs/physics/control.md: control position 4)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Hashable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmus.control.quadratic import PathSpectra, QuadraticForm
from fmus.physics.materials import GRAVITY
from orchestrator.impact.scenario import Scenario

from . import paths
from .identification import Identification, Options, rms
from .verification import Learning

IMPACTS = {1: (0.4, 0.35), 2: (0.6, 0.6), 3: (0.3, 0.15)}  # m
CONTROLS = {**IMPACTS, 4: (0.455, 0.585)}  # m
TABLE_5_1 = {  # dB, the thesis's reductions (impact, control)
    (1, 1): -31.1, (1, 2): -12.9, (1, 3): -7.3, (1, 4): -7.6,
    (2, 1): -6.4, (2, 2): -30.3, (2, 3): -7.2, (2, 4): -8.1,
    (3, 1): -12.0, (3, 2): -10.3, (3, 3): -27.9, (3, 4): -11.5,
}
PHYSICS = {"correct": False, "thesis-literal": True}  # name -> [plate] thesis_literal
DROP_HEIGHT = 0.05  # m, the thesis's


def drop_state_height(lead: float, macro_step: float = 2e-4) -> float:
    """The height (m) of the sphere dropped from rest at DROP_HEIGHT at the last macro
    grid point k ``macro_step`` at least ``lead`` s before it touches the plate. Started
    there at that speed, a run is the drop's shifted by exactly k macro steps: the touch
    falls at the same place in the 0.2 ms and 1 us grids, which the collocated cases'
    reductions depend on (by 2 dB for the exact optimum and 6 dB after learning)."""
    touch = math.sqrt(2.0 * DROP_HEIGHT / GRAVITY)
    start = math.floor((touch - lead) / macro_step) * macro_step
    return DROP_HEIGHT - 0.5 * GRAVITY * start**2


@dataclass(frozen=True)
class Size:
    """How big a study is: record length (s) after the impact, receivers, the sphere's
    height above the plate at t = 0 (m; it moves at the thesis's impact speed, so the
    ballistic free fall from the drop height is not stepped through), the plate's loss
    factor (None: the thesis's 0.02) and the iteration counts.

    The cost is the energy of the whole event, so the sound must die away within the
    record: it does in the thesis's 1 s (the uncontrolled level falls by about 74 dB);
    a short record needs a damped plate."""

    record: float = 1.0
    receivers: int = 513
    start_height: float = DROP_HEIGHT
    loss_factor: float | None = None
    options: Options = Options()
    learning_iterations: int = 5


# the 5 cm drop from 1 ms before the touch: 0.1 s less simulated, the same impact to round-off
FULL = Size(start_height=drop_state_height(1e-3))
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
    onset_lag: float = 0.0  # s, from the contact's onset to record sample 0 (< T)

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
            "learning_promised_db": self.learning.promised_db,
            "latency_0.2ms_db": ident.latency.get(2e-4, math.nan),
            "latency_1ms_db": ident.latency.get(1e-3, math.nan),
            "effort_penalty_db": ident.effort["reduction_db"],
            "peak_limited_db": ident.peak["reduction_db"],
            "force_rms_n": rms(final.record), "force_peak_n": float(np.abs(final.record).max()),
            "eq246_lms_db": ident.eq246_db, "eq246_step_fraction": ident.eq246_fraction,
            "lms_alpha_n2_per_pa2": ident.thesis_alpha,
            "onset_lag_us": 1e6 * self.onset_lag,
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
    secondary: dict[int, paths.Pressures] = field(default_factory=dict)  # control point ->
    timings: dict[str, float] = field(default_factory=dict)  # stage -> wall time, s
    records: Path | None = None  # where the runs' pressure records are kept, if on file
    reused: dict[tuple, object] = field(default_factory=dict, repr=False, compare=False)

    def once(self, key: tuple, compute: Callable[[], Any]) -> Any:
        """``compute()`` made once per ``key`` (kept in ``reused``: shared by copies of this
        study made with dataclasses.replace), e.g. what the cases of one impact share."""
        if key not in self.reused:
            self.reused[key] = compute()
        return self.reused[key]

    def latest(self, kind: str, key: Hashable, compute: Callable[[], Any]) -> Any:
        """``once((kind, key), compute)``, keeping only the latest key of each ``kind``:
        for what is large and shared by some cases only (a worker's next case may be
        another impact's, or another control point's)."""
        for held in [k for k in self.reused if k[0] == kind and k != (kind, key)]:
            del self.reused[held]
        return self.once((kind, key), compute)

    def path_spectra(self, control: int) -> PathSpectra:
        """The control point's secondary paths for records of the study's length, on
        primaries as long as the run (every impact's, from its origin >= 0): their
        receivers' T made once per process, their spectra made again, a chunk of
        channels at a time, for every form (none of the size of the channels is held)."""
        secondary = self.secondary[control]
        return self.latest("path spectra", control, lambda: PathSpectra(
            paths.channels(None, secondary), round(self.size.record / self.sample_period),
            horizon=secondary.nodes.shape[1], held=False))

    def form(self, impact: int, control: int) -> QuadraticForm:
        """The linear model of case (impact, control): the impact's primary channels from
        its origin on the control point's paths, read a chunk of channels at a time."""
        return self.path_spectra(control).form(paths.NodeRecords(self.primary[impact],
                                                                 self.origin[impact]))

    def listening(self, run: paths.CoSimulation) -> np.ndarray:
        """A run's pressures (R, n k) in Pa every T / k (k = LISTENING), resampled from the
        radiator FMU's grid and quadrature-node pressures: fine enough to resolve the
        radiated band (to 2.5 kHz), which 0.2 ms samples alias."""
        return run.radiated.resampled(LISTENING)

    def release(self) -> None:
        """Drop the runs, paths and everything made from them; the timings stay."""
        for held in (self.uncontrolled, self.primary, self.secondary, self.reused):
            held.clear()

    def add(self, timings: dict[str, float]) -> None:
        """Add stage timings (s) measured elsewhere (another process)."""
        for name, seconds in timings.items():
            self.timings[name] = self.timings.get(name, 0.0) + seconds

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Add the wall time of the block to stage ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start


