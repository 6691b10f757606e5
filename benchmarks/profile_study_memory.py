"""Where the thesis study's memory goes: one case of the study, in this one process.

``thesis.prepare`` (the case's uncontrolled co-simulation and secondary path, and the
linear model's shares) then ``thesis.run_case`` (identification, coupled verification,
iterative learning) and the case's report (``report.case_report``), as a case worker
of ``impactnoise study thesis`` runs them, at full size by default, under tracemalloc
(numpy registers its buffers with it: a numpy array is charged to the Python line that
made it). Printed:

- per stage (``Study.stage`` and the steps around it): the traced memory at its end,
  the traced peak within it, and the process's RSS, USS and PSS at its end;
- the largest allocations by line (``Snapshot.statistics("lineno")``) in the snapshot
  taken nearest the traced peak (a thread takes one whenever the traced memory passes
  its highest so far by ``--margin``), and the same by traceback for the top lines;
- the arrays the Study, the Case and the case's report hold at the end, by owner
  (deduplicated by the buffer they view), with those mapped from a file (the radiator's
  pressure records, mapped, invisible to tracemalloc) marked.

The full study holds the shares of 3 impacts and 4 control points per physics; one case
prepares only its own impact and control point (``--all-shared`` prepares all of them,
as the study's parent process does).

    python benchmarks/profile_study_memory.py [--impact 1] [--control 2] [--quick]
                                              [--physics correct] [--all-shared]
                                              [--frames 12] [--top 15]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import linecache
import mmap
import os
import sys
import tempfile
import threading
import time
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil
from results import add_save_option, saved

from orchestrator.study import cases, thesis

MB = 1e6
ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--impact", type=int, default=1, choices=sorted(cases.IMPACTS))
    parser.add_argument("--control", type=int, default=2, choices=sorted(cases.CONTROLS))
    parser.add_argument("--physics", default="correct", choices=sorted(cases.PHYSICS))
    parser.add_argument("--quick", action="store_true", help="the reduced-size study")
    parser.add_argument("--all-shared", action="store_true",
                        help="prepare every impact and control point (the study's parent)")
    parser.add_argument("--frames", type=int, default=12, help="traceback depth traced")
    parser.add_argument("--top", type=int, default=15, help="lines shown")
    parser.add_argument("--margin", type=float, default=50.0,
                        help="MB above the highest so far at which a new snapshot is taken")
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        profile(args)


# ---------------------------------------------------------------------------- measuring


class Watcher:
    """A thread that takes a tracemalloc snapshot whenever the traced memory passes the
    highest so far by ``margin`` bytes: the last one is the snapshot nearest the peak.
    Also keeps the stage log (``stage``), the stage at each snapshot and the process's
    RSS peak as sampled."""

    def __init__(self, margin: float, interval: float = 0.05) -> None:
        self.margin, self.interval = margin, interval
        self.highest = 0
        self.snapshot: tracemalloc.Snapshot | None = None
        self.snapshot_at = ("", 0, 0.0)  # stage, traced bytes, time
        self.stages: list[str] = []
        self.rows: list[tuple[str, int, int, int, int, int, float]] = []
        self.process = psutil.Process()
        self.rss_peak = (0, "")
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True, name="snapshots")
        self.start = time.perf_counter()

    @property
    def current(self) -> str:
        return " > ".join(self.stages) or "-"

    def run(self) -> None:
        while not self.stop.wait(self.interval):
            traced, _ = tracemalloc.get_traced_memory()
            rss = self.process.memory_info().rss
            if rss > self.rss_peak[0]:
                self.rss_peak = (rss, self.current)
            if traced > self.highest + self.margin:
                stage = self.current
                snapshot = tracemalloc.take_snapshot()
                self.highest = max(self.highest, traced)
                self.snapshot, self.snapshot_at = snapshot, (
                    stage, traced, time.perf_counter() - self.start)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Log the block: traced memory at its end and its traced peak, RSS/USS/PSS."""
        self.stages.append(name.split(" (")[0])
        label = self.current
        tracemalloc.reset_peak()  # the peak of the block (nested blocks reset it too)
        began = time.perf_counter()
        try:
            yield
        finally:
            traced, peak = tracemalloc.get_traced_memory()
            info = self.process.memory_full_info()
            self.rows.append((label, traced, peak, info.rss, info.uss, info.pss,
                              time.perf_counter() - began))
            self.stages.pop()


def patched_stage(watcher: Watcher):
    """``cases.Study.stage`` also logged by ``watcher``."""
    original = cases.Study.stage

    @contextlib.contextmanager
    def stage(study: cases.Study, name: str) -> Iterator[None]:
        with watcher.stage(name), original(study, name):
            yield

    return original, stage


# ---------------------------------------------------------------------------- arrays held


def held_arrays(root: object, name: str, depth: int = 12) -> list[tuple[str, int, bool, int]]:
    """The numpy buffers reachable from ``root`` (dataclass fields, dicts, lists, tuples,
    objects' attributes): (path of the first array seen on it, bytes, mapped, id of the
    buffer), one per buffer (views of the same base counted once)."""
    found: dict[int, tuple[str, int, bool, int]] = {}
    seen: set[int] = set()

    def base_of(array: np.ndarray) -> tuple[int, int, bool]:
        owner: object = array
        while isinstance(owner, np.ndarray) and owner.base is not None:
            owner = owner.base
        mapped = isinstance(owner, mmap.mmap) or isinstance(array, np.memmap)
        size = owner.nbytes if isinstance(owner, np.ndarray) else array.nbytes
        return id(owner), size, mapped

    def walk(obj: object, path: str, level: int) -> None:
        if id(obj) in seen or level > depth:
            return
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            if obj.dtype.hasobject:
                for k, item in enumerate(obj.ravel()[:10000]):
                    walk(item, f"{path}[{k}]", level + 1)
            key, size, mapped = base_of(obj)
            found.setdefault(key, (path, size, mapped, key))
            return
        if isinstance(obj, (str, bytes, int, float, complex, bool, type(None), Path,
                            type, mmap.mmap)) or callable(obj) and not hasattr(obj, "__dict__"):
            return
        if isinstance(obj, dict):
            for key, value in obj.items():
                walk(value, f"{path}[{key!r}]", level + 1)
        elif isinstance(obj, (list, tuple, set, frozenset)):
            for k, value in enumerate(obj):
                walk(value, f"{path}[{k}]", level + 1)
        elif dataclasses.is_dataclass(obj):
            for item in dataclasses.fields(obj):
                walk(getattr(obj, item.name, None), f"{path}.{item.name}", level + 1)
            extra = getattr(obj, "__dict__", {})
            for key, value in extra.items():  # cached properties
                if key not in {f.name for f in dataclasses.fields(obj)}:
                    walk(value, f"{path}.{key}", level + 1)
        elif hasattr(obj, "__dict__") and type(obj).__module__.split(".")[0] in (
                "orchestrator", "fmus"):
            for key, value in vars(obj).items():
                walk(value, f"{path}.{key}", level + 1)

    walk(root, name, 0)
    return list(found.values())


def grouped(arrays: list[tuple[str, int, bool, int]]) -> list[tuple[str, int, int, int]]:
    """Arrays by owner: the path with indices of lists (chunks, rows) folded:
    (owner, bytes, of them mapped, count)."""
    import re

    groups: dict[str, list[int]] = {}
    for path, size, mapped, _ in arrays:
        owner = re.sub(r"\[\d+\]", "[*]", path)
        entry = groups.setdefault(owner, [0, 0, 0])
        entry[0] += size
        entry[1] += size if mapped else 0
        entry[2] += 1
    return sorted(((k, *v) for k, v in groups.items()), key=lambda row: -row[1])


# ---------------------------------------------------------------------------- the profile


def profile(args: argparse.Namespace) -> None:
    size = cases.QUICK if args.quick else cases.FULL
    case = (args.impact, args.control)
    chosen = sorted(cases.TABLE_5_1) if args.all_shared else [case]
    print(f"one case of the thesis study in one process: {args.physics}, impact "
          f"{args.impact}, control {args.control}, {'reduced' if args.quick else 'full'} size"
          f"{', every impact and control point prepared' if args.all_shared else ''}")
    from fmus.build import ensure_fmus
    from orchestrator.cosim.ssp import model_description
    from orchestrator.study.report import case_report

    for fmu in ensure_fmus().values():
        model_description(fmu)
    watcher = Watcher(args.margin * MB)
    original, stage = patched_stage(watcher)
    cases.Study.stage = stage  # type: ignore[method-assign]
    rss_before = psutil.Process().memory_info().rss
    tracemalloc.start(args.frames)
    watcher.thread.start()
    try:
        with tempfile.TemporaryDirectory(prefix="profile_study_") as folder:
            with watcher.stage("prepare (shared runs and spectra)"):
                study = thesis.prepare(args.physics, size, chosen, print)
            with watcher.stage("run_case"):
                result = thesis.run_case(study, *case, Path(folder))
            with watcher.stage("case_report"):
                with cases.Study.stage(study, thesis.REPORT_STAGE):
                    written = case_report(study, result, Path(folder) / args.physics)
            final = tracemalloc.take_snapshot()
            traced_end, _ = tracemalloc.get_traced_memory()
            alive = radiators()
            import gc
            gc.collect()
            collected = (alive, radiators(), traced_end - tracemalloc.get_traced_memory()[0])
            held = {"study (shares)": study, "case": result, "case report": written}
            arrays = {name: held_arrays(obj, name) for name, obj in held.items()}
    finally:
        watcher.stop.set()
        watcher.thread.join()
        cases.Study.stage = original  # type: ignore[method-assign]
        tracemalloc.stop()

    print(f"\nRSS before tracing {rss_before / MB:.0f} MB; highest RSS sampled "
          f"{watcher.rss_peak[0] / MB:.0f} MB, in {watcher.rss_peak[1]}")
    print("\nper stage (in the order they ended): traced at the end, traced peak within, "
          "the process's RSS, USS, PSS at the end, MB; wall s")
    print(f"  {'stage':<66}{'traced':>8}{'peak':>8}{'RSS':>8}{'USS':>8}{'PSS':>8}{'s':>7}")
    for label, traced, peak, rss, uss, pss, seconds in watcher.rows:
        print(f"  {label[:66]:<66}{traced / MB:8.0f}{peak / MB:8.0f}{rss / MB:8.0f}"
              f"{uss / MB:8.0f}{pss / MB:8.0f}{seconds:7.1f}")

    snapshot = watcher.snapshot or final
    stage_at, traced_at, when = watcher.snapshot_at
    print(f"\nthe snapshot nearest the traced peak: {traced_at / MB:.0f} MB traced, "
          f"{when:.0f} s in, during {stage_at}")
    show(snapshot, args.top)
    print(f"\nat the end (the case and its report done, the study still held): "
          f"{traced_end / MB:.0f} MB traced")
    show(final, args.top)

    print(f"\nthe radiator FMUs' pressure records (PressureRecord) alive at the end: "
          f"{collected[0]}; after gc.collect(): {collected[1]}, "
          f"{collected[2] / MB:.0f} MB traced freed (pythonfmu's Fmi2Slave.register_variable "
          f"closures make each instance a reference cycle: freed only by the cyclic GC)")
    print("\narrays held at the end, by owner (MB; mapped: views of the radiator's record "
          "files, not traced)")
    for name, found in arrays.items():
        total = sum(size for _, size, _, _ in found)
        mapped = sum(size for _, size, is_mapped, _ in found if is_mapped)
        print(f"  {name}: {total / MB:.0f} MB in {len(found)} buffers ({mapped / MB:.0f} MB "
              f"mapped)")
        if name.startswith("study"):
            shares(found, args.impact, args.control)
        for owner, size, mapped_bytes, count in grouped(found)[:args.top]:
            if size < 1 * MB:
                break
            several = f"  ({count} buffers)" if count > 1 else ""
            print(f"    {owner[:80]:<80}{size / MB:8.1f}"
                  f"{'  mapped' if mapped_bytes else ''}{several}")


def shares(found: list[tuple[str, int, bool, int]], impact: int, control: int) -> None:
    """The Study's arrays per impact and per control point, and the study's whole (3
    impacts, 4 control points per physics: what the parent process holds and its forked
    case workers inherit)."""
    per = {"impact": 0, "control": 0}
    for path, size, _, _ in found:
        if (f"uncontrolled[{impact}]" in path or f"primary[{impact}]" in path
                or f"'primary spectra', {impact})" in path):
            per["impact"] += size
        elif f"secondary[{control}]" in path or f"'path spectra', {control})" in path:
            per["control"] += size
    listening = sum(size for path, size, _, _ in found if "'listening'" in path)
    whole = len(cases.IMPACTS) * per["impact"] + len(cases.CONTROLS) * per["control"]
    print(f"    per impact {per['impact'] / MB:.0f} MB (uncontrolled run and its pressures, "
          f"primary spectra), per control point {per['control'] / MB:.0f} MB (secondary "
          f"pressures, path spectra): the study's shares {len(cases.IMPACTS)} x + "
          f"{len(cases.CONTROLS)} x = {whole / MB:.0f} MB per physics (+ {listening / MB:.0f} "
          f"MB listening record per impact, made in each case worker)")


def radiators() -> str:
    """The radiator FMUs' pressure records alive (``PressureRecord``: one per
    AcousticRadiator FMU instance that recorded), how many and their bytes."""
    import gc

    records = [o for o in gc.get_objects() if type(o).__name__ == "PressureRecord"]
    size = sum(r.grid.nbytes + r.nodes.nbytes for r in records)
    return f"{len(records)} ({size / MB:.0f} MB)"


def show(snapshot: tracemalloc.Snapshot, top: int) -> None:
    """The snapshot's largest lines, and the tracebacks of the largest few."""
    snapshot = snapshot.filter_traces([tracemalloc.Filter(False, tracemalloc.__file__),
                                       tracemalloc.Filter(False, "<frozen importlib._bootstrap>")])
    stats = snapshot.statistics("lineno")
    total = sum(stat.size for stat in stats)
    print(f"  largest lines of {total / MB:.0f} MB traced:")
    for stat in stats[:top]:
        frame = stat.traceback[0]
        code = linecache.getline(frame.filename, frame.lineno).strip()
        print(f"    {stat.size / MB:8.1f} MB {stat.count:>7} blocks  "
              f"{where(frame.filename)}:{frame.lineno}  {code[:70]}")
    print("  by traceback (the largest 6; innermost first, the project's frames):")
    for stat in snapshot.statistics("traceback")[:6]:
        frames = [f"{where(f.filename)}:{f.lineno}" for f in reversed(stat.traceback)
                  if "site-packages" not in f.filename and "/lib/python" not in f.filename
                  and not f.filename.endswith("profile_study_memory.py")]
        print(f"    {stat.size / MB:8.1f} MB  {' < '.join(frames[:7])}")


def where(filename: str) -> str:
    if not os.path.isabs(filename):  # the FMUs' Python sources, extracted elsewhere
        return filename
    with contextlib.suppress(ValueError):
        return str(Path(filename).resolve().relative_to(ROOT))
    return filename.split("site-packages/")[-1] if "site-packages/" in filename \
        else os.path.basename(filename)


if __name__ == "__main__":
    sys.exit(main())
