"""Replay a result folder: run its manifest's scenario again and compare the results.

The run is repeated as the manifest records it (the resolved scenario, the
algorithm's settings, FMI or in process) into another folder, and every series file
the manifest lists (contact and acoustics, CSV and MAT) is compared with the stored
one, signal by signal. Before that, ``manifest.changes`` says what differs from the
run that wrote the folder: the project's code, an FMU's source, the environment.

Tolerance: a replayed sample x matches the stored x0 when |x - x0| <= tolerance *
max|x0| over the signal (the time column included). With the same code, FMUs and
environment the default is 0: the replay must be identical, bit for bit. Otherwise it
is DEFAULT_TOLERANCE (1e-6 of each signal's largest magnitude), a bound for the round-off of
another machine's libraries (not measured on one); ``tolerance`` overrides both.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy.util import read_csv

from orchestrator.cosim.observers import read_dymola_mat

from .manifest import MANIFEST, ManifestError, changes, read_manifest
from .multirate import ImpactAlgorithm
from .run import run_scenario
from .scenario import scenario_from_dict
from .system import impact_system

DEFAULT_TOLERANCE = 1e-6

Series = dict[str, tuple[np.ndarray, np.ndarray]]  # name -> (time in s, values)


@dataclass(frozen=True)
class Difference:
    """Where a replayed signal first leaves the stored one, and by how much."""

    file: str
    signal: str
    time: float  # s, first sample beyond the tolerance (the stored time)
    stored: float
    replayed: float
    largest: float  # the largest |replayed - stored| over the signal
    largest_time: float  # s, where it is

    def __str__(self) -> str:
        return (f"{self.file}: {self.signal} first differs at t = {self.time!r} s: "
                f"stored {self.stored!r}, replayed {self.replayed!r} "
                f"(by {self.replayed - self.stored:.6g}); largest difference "
                f"{self.largest:.6g} at t = {self.largest_time!r} s")


@dataclass
class ReplayReport:
    """What a replay found: what changed since the run, the tolerance, the differences."""

    folder: Path
    code_changes: list[str]
    environment_changes: list[str]
    tolerance: float
    compared: dict[str, int] = field(default_factory=dict)  # file -> signals compared
    differences: list[Difference] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # what could not be compared

    @property
    def matches(self) -> bool:
        return not self.differences and not self.problems

    def preamble(self) -> list[str]:
        """What changed since the run and the tolerance: said before comparing."""
        out = [f"replaying {self.folder}"]
        if self.code_changes or self.environment_changes:
            out.append("changed since the run:")
            out += [f"  {line}" for line in self.code_changes + self.environment_changes]
        else:
            out.append("same code, FMUs and environment as the run")
        out.append(f"tolerance {self.tolerance:g} of each signal's largest magnitude"
                   + (" (bit for bit)" if self.tolerance == 0.0 else ""))
        return out

    def findings(self) -> list[str]:
        """Each file compared, each difference and problem, and the verdict."""
        out = []
        for name, count in self.compared.items():
            differing = sum(d.file == name for d in self.differences)
            out.append(f"{name}: {count} signals, "
                       + (f"{differing} differ" if differing else "all match"))
        out += [str(d) for d in self.differences] + self.problems
        out.append("replay matches" if self.matches else
                   f"replay differs: {len(self.differences)} signal(s)"
                   + (f", {len(self.problems)} problem(s)" if self.problems else ""))
        return out


def replay(folder: str | Path, output: str | Path | None = None,
           tolerance: float | None = None, progress: bool = False,
           announce: Callable[[list[str]], None] | None = None) -> ReplayReport:
    """Replay the run that wrote ``folder`` into ``output`` (default: a temporary folder,
    removed) and compare. ``announce`` is given the report's preamble before the run."""
    folder = Path(folder)
    if tolerance is not None and not (tolerance >= 0.0 and np.isfinite(tolerance)):
        raise ValueError(f"tolerance = {tolerance!r} must be a finite number >= 0")
    manifest = read_manifest(folder)
    scenario = scenario_from_dict(manifest["scenario"]["resolved"], folder / MANIFEST)
    scenario.run["figures"] = False
    fmus = {c.name: c.source for c in impact_system(scenario).components}
    code, env = changes(manifest, fmus)
    if tolerance is None:
        tolerance = DEFAULT_TOLERANCE if code or env else 0.0
    report = ReplayReport(folder, code, env, tolerance)
    if announce:
        announce(report.preamble())
    with tempfile.TemporaryDirectory(prefix="impactnoise_replay_") as temporary:
        target = Path(output) if output is not None else Path(temporary)
        run_scenario(scenario, target, progress=progress, algorithm=_algorithm(manifest, folder),
                     in_process=manifest["execution"] == "in-process")
        for name in manifest["results"]:
            stored = folder / name
            if not stored.is_file():
                report.problems.append(f"{name}: not in {folder}")
                continue
            try:
                old, new = read_series(stored), read_series(target / name)
            except (OSError, ValueError, KeyError) as error:
                report.problems.append(f"{name}: cannot be read: {error}")
                continue
            report.compared[name] = len(old)
            report.differences += compare(name, old, new, tolerance)
            report.problems += [f"{name}: {signal} is stored but was not replayed"
                                for signal in old if signal not in new]
    return report


def _algorithm(manifest: dict, folder: Path) -> ImpactAlgorithm:
    settings = dict(manifest["algorithm"])
    kind = settings.pop("class")
    if kind != ImpactAlgorithm.__name__:
        raise ManifestError(f"{folder / 'manifest.json'}: algorithm class {kind!r}; a replay "
                            f"runs {ImpactAlgorithm.__name__} only")
    return ImpactAlgorithm(**settings)


def read_series(path: Path) -> Series:
    """Every signal of a result file (FMPy CSV or Dymola MAT): name -> (time, values)."""
    if path.suffix == ".mat":
        return read_dymola_mat(path)
    table = read_csv(path)
    time = table["time"]
    return {"time": (time, time), **{name: (time, table[name])
                                     for name in table.dtype.names if name != "time"}}


def compare(file: str, stored: Series, replayed: Series, tolerance: float) -> list[Difference]:
    """The signals of ``replayed`` that leave ``stored`` by more than ``tolerance`` of
    each signal's largest magnitude, each at its first such sample. Records of unequal
    length are compared over the shorter one and differ, if nowhere before, at the first
    sample the shorter lacks (NaN stands for the missing value)."""
    found = []
    for name, (time, old) in stored.items():
        if name not in replayed:
            continue
        new_time, new = replayed[name]
        n = min(old.size, new.size)
        allowed = tolerance * float(np.max(np.abs(old))) if old.size else 0.0
        gap = np.abs(new[:n] - old[:n])
        same = (old[:n] == new[:n]) | (gap <= allowed) | (np.isnan(old[:n]) & np.isnan(new[:n]))
        if same.all() and old.size == new.size:
            continue
        gap = np.where(same, 0.0, gap)
        worst = int(np.argmax(gap)) if n else 0
        largest, largest_time = (float(gap[worst]), float(time[worst])) if n else (np.nan, np.nan)
        if not same.all():
            first = int(np.argmin(same))
            found.append(Difference(file, name, float(time[first]), float(old[first]),
                                    float(new[first]), largest, largest_time))
        else:
            at = time[n] if old.size > n else new_time[n]
            found.append(Difference(
                file, f"{name} ({old.size} samples stored, {new.size} replayed)", float(at),
                float(old[n]) if old.size > n else np.nan,
                float(new[n]) if new.size > n else np.nan, largest, largest_time))
    return found
