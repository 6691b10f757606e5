"""Replay a result folder: run its manifest's scenario again and compare the results.

The run is repeated as the manifest records it (the resolved scenario, the
algorithm's settings, FMI or in process) into another folder, and every series file
the manifest lists (contact and acoustics, CSV and MAT) is compared with the stored
one, signal by signal. Before that, ``manifest.changes`` says what differs from the
run that wrote the folder: the project's code, an FMU's source or build, the environment.

Besides the series, a replay checks the rest of what the run wrote:

* ``scenario.toml`` byte for byte against the one the replay writes (with ``figures`` as
  recorded: a replay draws none); the first differing line is named, and a difference
  fails the replay, whatever changed since the run (a hand edit and code that now
  writes the scenario otherwise cannot be told apart; the line says whether the stored
  file still holds the scenario the manifest records).
* ``summary.json`` against the replayed one, key by key (nested keys as ``steps.fine``,
  ``impact_list[0].peak_force_n``), except the wall-clock times (``wall_time_s``):
  numbers within the tolerance of the series (of each stored value; exact when it is
  0), anything else equal. Each differing key is named and fails the replay, and so
  does a key only one of them has (a key deleted by hand and one newer code adds
  look alike).
* the manifest's FMU records (model, GUID, source digest: ``manifest.fmu_record``)
  against the FMUs the replay runs (``manifest.fmu_differences``). pythonfmu gives every
  build a new GUID, so a GUID difference is a change since the run (a rebuild and an
  edited GUID look alike): said before comparing, so the default tolerance is the
  non-zero one, and named among the findings. So is a different source digest. A
  different model identifier with the same source digest no build explains: it fails.

A replay never writes into the folder it checks: an ``output`` that is that folder, is
inside it or contains it is refused (``OutputError``) before anything runs. An
``output`` is written whole or not at all (``outputs.writing``): one that already holds
a result is refused unless ``overwrite``.

Tolerance: a replayed sample x matches the stored x0 when |x - x0| <= tolerance *
max|x0| over the signal (the time column included). With the same code, FMUs and
environment the default is 0: the replay must be identical, bit for bit. Otherwise it
is DEFAULT_TOLERANCE (1e-6 of each signal's largest magnitude), a bound for the round-off of
another machine's libraries (not measured on one); ``tolerance`` overrides both.
"""

from __future__ import annotations

import json
import locale
import math
import os
import tempfile
import tomllib
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy.util import read_csv

from orchestrator.cosim.observers import read_dymola_mat
from orchestrator.cosim.outputs import OutputError, writing

from .manifest import MANIFEST, ManifestError, changes, fmu_differences, read_manifest
from .multirate import ImpactAlgorithm
from .run import run_scenario
from .scenario import scenario_from_dict
from .system import impact_system

DEFAULT_TOLERANCE = 1e-6
SCENARIO = "scenario.toml"
SUMMARY = "summary.json"
WALL_TIME = "wall_time"  # summary keys holding it (wall_time_s) are not compared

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
    checked: list[str] = field(default_factory=list)  # scenario, summary, FMUs: one line each
    mismatches: list[tuple[str, str]] = field(default_factory=list)  # (file, line): fail
    noted: list[str] = field(default_factory=list)  # differences that are changes since the run
    problems: list[str] = field(default_factory=list)  # what could not be compared

    @property
    def matches(self) -> bool:
        return not self.differences and not self.mismatches and not self.problems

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
        out += self.checked
        out += [str(d) for d in self.differences] + [line for _, line in self.mismatches]
        out += [f"changed since the run: {line}" for line in self.noted] + self.problems
        if self.matches:
            out.append("replay matches")
            return out
        parts = [f"{len(self.differences)} signal(s)"]
        files = dict.fromkeys(file for file, _ in self.mismatches)
        parts += [f"{sum(f == file for f, _ in self.mismatches)} in {file}" for file in files]
        if self.problems:
            parts.append(f"{len(self.problems)} problem(s)")
        out.append("replay differs: " + ", ".join(parts))
        return out


def replay(folder: str | Path, output: str | Path | None = None,
           tolerance: float | None = None, progress: bool = False,
           announce: Callable[[list[str]], None] | None = None,
           overwrite: bool = False) -> ReplayReport:
    """Replay the run that wrote ``folder`` into ``output`` (default: a temporary folder,
    removed) and compare. ``announce`` is given the report's preamble before the run.
    ``output`` is never ``folder``, in it or around it (OutputError, before anything
    runs); one that holds a result is replaced only if ``overwrite``."""
    folder = Path(folder)
    destination = Path(output) if output is not None else None
    if destination is not None:
        refuse_inside(folder, destination)
    if tolerance is not None and not (tolerance >= 0.0 and np.isfinite(tolerance)):
        raise ValueError(f"tolerance = {tolerance!r} must be a finite number >= 0")
    manifest = read_manifest(folder)
    scenario = scenario_from_dict(manifest["scenario"]["resolved"], folder / MANIFEST)
    as_run = scenario.resolved()  # the scenario.toml the run wrote, figures as recorded
    scenario.run["figures"] = False
    without_figures = scenario.resolved()
    fmus = {c.name: c.source for c in impact_system(scenario).components}
    fmu_found = fmu_differences(manifest, fmus)
    code, env = changes(manifest, fmus, fmu_found)
    algorithm = _algorithm(manifest, folder)
    if tolerance is None:
        tolerance = DEFAULT_TOLERANCE if code or env else 0.0
    report = ReplayReport(folder, code, env, tolerance)

    def run(target: Path) -> None:
        if announce:
            announce(report.preamble())
        run_scenario(scenario, target, progress=progress, algorithm=algorithm,
                     in_process=manifest["execution"] == "in-process")

    with ExitStack() as stack:
        if destination is None:
            target = Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix="impactnoise_replay_")))
            run(target)
        else:  # whole or not at all; an existing result is refused before the preamble
            with writing(destination, overwrite) as partial:
                run(partial)
            target = destination
        _compare_series(report, manifest, folder, target)
        _compare_scenario(report, manifest, folder, target, as_run, without_figures)
        _compare_summary(report, folder, target)
    report.checked.append(f"FMUs: {len(fmus)} run, " + (
        f"{len(fmu_found)} difference(s) from the manifest's records" if fmu_found
        else "all as the manifest records them"))
    for difference in fmu_found:
        if difference.explained:
            report.noted.append(f"{MANIFEST}: {difference}")
        else:
            report.mismatches.append((MANIFEST, f"{MANIFEST}: {difference}"))
    return report


def refuse_inside(folder: Path, output: Path) -> None:
    """OutputError if ``output`` is ``folder``, inside it or contains it: a replay never
    writes where it checks."""
    checked, target = folder.resolve(), output.resolve()
    same = checked == target
    if not same and checked.exists() and target.exists():
        try:
            same = os.path.samefile(checked, target)
        except OSError:
            pass
    if same:
        relation = "that is the folder"
    elif checked in target.parents:
        relation = f"it is inside {folder}"
    elif target in checked.parents:
        relation = f"it contains {folder}"
    else:
        return
    raise OutputError(f"cannot write the replay of {folder} into {output}: {relation}, and a "
                      f"replay never writes into the folder it checks; choose an output "
                      f"folder outside it")


def _compare_series(report: ReplayReport, manifest: dict, folder: Path, target: Path) -> None:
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
        report.differences += compare(name, old, new, report.tolerance)
        report.problems += [f"{name}: {signal} is stored but was not replayed"
                            for signal in old if signal not in new]


def _compare_scenario(report: ReplayReport, manifest: dict, folder: Path, target: Path,
                      as_run: str, without_figures: str) -> None:
    """The stored scenario.toml against the replay's, whose ``figures`` (off in a replay)
    is put back as recorded."""
    try:
        stored = (folder / SCENARIO).read_bytes()
    except OSError as error:
        report.problems.append(f"{SCENARIO}: cannot be read from {folder}: "
                               f"{error.strerror or error}")
        return
    encoding = locale.getpreferredencoding(False)  # run_scenario's write_text
    try:
        replayed = (target / SCENARIO).read_bytes().replace(
            without_figures.encode(encoding), as_run.encode(encoding), 1)
    except OSError as error:
        report.problems.append(f"{SCENARIO}: the replay's cannot be read: "
                               f"{error.strerror or error}")
        return
    line = compare_text(SCENARIO, stored, replayed)
    if line is None:
        report.checked.append(f"{SCENARIO}: identical to the replay's")
        return
    report.checked.append(f"{SCENARIO}: differs from the replay's")
    try:
        as_recorded = tomllib.loads(stored.decode()) == manifest["scenario"]["resolved"]
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        as_recorded = False
    report.mismatches.append((SCENARIO, line + (
        "; the stored file still holds the scenario the manifest records" if as_recorded
        else "; the stored file no longer holds the scenario the manifest records")))


def compare_text(name: str, stored: bytes, replayed: bytes) -> str | None:
    """None if the two are equal byte for byte, else a line naming the first line of
    ``name`` that differs (numbered from 1)."""
    if stored == replayed:
        return None
    old, new = stored.splitlines(keepends=True), replayed.splitlines(keepends=True)
    number = next((i for i, (a, b) in enumerate(zip(old, new, strict=False)) if a != b),
                  min(len(old), len(new)))

    def show(lines: list[bytes]) -> str:
        return (repr(lines[number].decode(errors="replace").rstrip("\r\n"))
                if number < len(lines) else "(end of file)")

    return (f"{name}: line {number + 1} differs: stored {show(old)}, replayed {show(new)}"
            + (" (line endings)" if show(old) == show(new) else ""))


_MISSING = object()


@dataclass(frozen=True)
class KeyDifference:
    """A key of summary.json whose replayed value is not the stored one (or is absent)."""

    key: str  # nested keys joined: steps.fine, impact_list[0].peak_force_n
    stored: object
    replayed: object

    def __str__(self) -> str:
        where = f"{SUMMARY}: {self.key}"
        if self.stored is _MISSING:
            return f"{where} is not stored; replayed {self.replayed!r}"
        if self.replayed is _MISSING:
            return f"{where} = {self.stored!r} is stored but was not replayed"
        line = f"{where}: stored {self.stored!r}, replayed {self.replayed!r}"
        if _number(self.stored) and _number(self.replayed):
            by = float(self.replayed) - float(self.stored)  # type: ignore[arg-type]
            if math.isfinite(by):
                line += f" (by {by:.6g})"
        return line


def _compare_summary(report: ReplayReport, folder: Path, target: Path) -> None:
    values = []
    for where in (folder, target):
        try:
            values.append(json.loads((where / SUMMARY).read_text()))
        except (OSError, ValueError) as error:
            whose = "stored" if where == folder else "replayed"
            report.problems.append(f"{SUMMARY}: the {whose} one cannot be read: "
                                   f"{getattr(error, 'strerror', None) or error}")
            return
    found, count = compare_summary(values[0], values[1], report.tolerance)
    report.checked.append(f"{SUMMARY}: {count} values, " + (
        f"{len(found)} differ" if found else "all match") + " (wall-clock times not compared)")
    report.mismatches += [(SUMMARY, str(difference)) for difference in found]


def compare_summary(stored: object, replayed: object, tolerance: float,
                    key: str = "") -> tuple[list[KeyDifference], int]:
    """The keys where ``replayed`` differs from ``stored`` (nested tables and lists
    key by key; numbers within ``tolerance`` of the stored value; wall-clock times
    skipped), and how many stored values were compared."""
    if isinstance(stored, dict) and isinstance(replayed, dict):
        entries = [(f"{key}.{k}" if key else str(k), stored.get(k, _MISSING),
                    replayed.get(k, _MISSING))
                   for k in [*stored, *(k for k in replayed if k not in stored)]
                   if WALL_TIME not in str(k)]
    elif isinstance(stored, list) and isinstance(replayed, list):
        entries = [(f"{key}[{i}]", stored[i] if i < len(stored) else _MISSING,
                    replayed[i] if i < len(replayed) else _MISSING)
                   for i in range(max(len(stored), len(replayed)))]
    else:
        return ([] if _same(stored, replayed, tolerance)
                else [KeyDifference(key, stored, replayed)]), 1
    found: list[KeyDifference] = []
    count = 0
    for name, old, new in entries:
        if old is _MISSING or new is _MISSING:
            found.append(KeyDifference(name, old, new))
            count += old is not _MISSING
            continue
        more, counted = compare_summary(old, new, tolerance, name)
        found += more
        count += counted
    return found, count


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _same(stored: object, replayed: object, tolerance: float) -> bool:
    if _number(stored) and _number(replayed):
        old, new = float(stored), float(replayed)  # type: ignore[arg-type]
        if stored == replayed or (math.isnan(old) and math.isnan(new)):
            return True
        return math.isfinite(old) and math.isfinite(new) and abs(new - old) <= tolerance * abs(old)
    return type(stored) is type(replayed) and stored == replayed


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
