"""The thesis study (``impactnoise study thesis``) against one uncontrolled 1 s impact run.

Baseline, in the same run: ``impactnoise run scenarios/impact_position_1.toml`` (the
uncontrolled 1 s co-simulation, no figures), wall and CPU time, three times before the
study and three times after: the median of the six. Then the whole study
(twelve cases, every column: thesis LMS, accelerated, exact optimum, coupled
verification, iterative learning, constrained variants; the several-forces sweep as
``impactnoise study`` runs it; report) with the wall time
of each stage summed over the processes, and the whole as a ratio to the baseline.
Goal: the whole study within 25 baseline runs on 2 cores.

Memory, while the study runs: every ~0.2 s a thread of this process samples the
resident set (RSS) and the proportional set size (PSS: shared pages split among the
processes that map them) of this process and all its children, summed; printed are the
peak of each sum, each process's peak, and what every process was doing at the peak
(the study's stage, its case, and the last progress line printed). Goal (of the
memory issue): at most 2 GB summed over the processes with two workers. Then how
often each FMU was loaded and how often an instance was reset for another run.

    python benchmarks/bench_study.py [--physics correct|thesis-literal|both] [--quick]
                                     [--jobs N] [--keep DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from baseline import baseline_runs, cpu_seconds, median_run
from memory import GB, SAMPLE_INTERVAL, Sample, Sampler
from results import add_save_option, saved

from orchestrator.cli import study_sections
from orchestrator.cosim.slave import Slave
from orchestrator.study import cases, thesis


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--physics", choices=("correct", "thesis-literal", "both"),
                        default="correct")
    parser.add_argument("--quick", action="store_true", help="the reduced-size study")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default: 2)")
    parser.add_argument("--keep", type=Path, metavar="DIR",
                        help="copy the study's report folder to DIR (new) after the run")
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark(args)


def benchmark(args: argparse.Namespace) -> None:
    """The baseline runs before, the study, the baseline runs after, printed."""
    before = baseline_runs(when=" before the study")
    physics = tuple(cases.PHYSICS) if args.physics == "both" else (args.physics,)
    size = cases.QUICK if args.quick else cases.FULL
    with tempfile.TemporaryDirectory(prefix="bench_study_") as folder:
        with Events(Path(folder) / "events.log") as events, \
                Sampler() as sampler:
            wall, cpu = time.perf_counter(), cpu_seconds()
            report = thesis.thesis_study(Path(folder) / "study", size, physics,
                                         jobs=args.jobs, sections=study_sections(
                                             physics, "quick" if args.quick else "full",
                                             args.jobs))
            study_wall, study_cpu = time.perf_counter() - wall, cpu_seconds() - cpu
        logged = events.read()
        memory = memory_summary(sampler, logged)
        loads = fmu_counts(logged)
        timings = (Path(report).parent / "timings.txt").read_text() \
            if (Path(report).parent / "timings.txt").exists() else ""
        if args.keep:
            shutil.copytree(Path(report).parent, args.keep)
    runs = before + baseline_runs(when=" after the study")
    base_wall, _ = median_run(runs)
    print(f"baseline: the median of those {len(runs)} runs, wall {base_wall:.2f} s")
    print(f"study thesis ({', '.join(physics)}, {'reduced' if args.quick else 'full'} size, "
          f"{args.jobs} worker processes)")
    print(timings, end="")
    print(f"  whole study: wall {study_wall:8.1f} s   cpu {study_cpu:8.1f} s   "
          f"= {study_wall / base_wall:6.1f} baseline runs (goal: at most 25)")
    print(memory)
    print(loads)


# ---------------------------------------------------------------------------- events


@dataclass(frozen=True)
class Event:
    """What a process of the study did at ``time`` (time.monotonic, s: one clock for
    every process on Linux): ``kind`` "enter"/"exit" a stage, "case" start/"done",
    "line" printed."""

    time: float
    pid: int
    kind: str
    text: str


class Events:
    """A log of the study's stages, cases and printed lines from every process, written
    by hooks set while the block runs: ``cases.Study.stage`` and ``thesis.run_case``
    wrapped (class and module attributes: the forked workers inherit the wrappers) and
    stdout stamped line by line (the workers' copies of it too). Each event is one
    ``os.write`` to a file opened with O_APPEND, inherited by the forked workers."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = -1

    def log(self, kind: str, text: str) -> None:
        line = f"{time.monotonic():.3f}\t{os.getpid()}\t{kind}\t{text}".replace("\n", " ")
        with contextlib.suppress(OSError):
            os.write(self.fd, (line + "\n").encode())

    def __enter__(self) -> Events:
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self.stage, self.run_case = cases.Study.stage, thesis.run_case
        log, stage, run_case = self.log, self.stage, self.run_case

        @contextlib.contextmanager
        def logged_stage(study: cases.Study, name: str) -> Iterator[None]:
            log("enter", name)
            try:
                with stage(study, name):
                    yield
            finally:
                log("exit", name)

        @functools.wraps(run_case)
        def logged_case(study: cases.Study, impact: int, control: int, *rest, **named):
            log("case", f"{study.physics} {impact}-{control}")
            try:
                return run_case(study, impact, control, *rest, **named)
            finally:
                log("done", f"{study.physics} {impact}-{control}")

        self.load, self.reset = Slave.__init__, Slave.reset
        load, reset = self.load, self.reset

        @functools.wraps(load)
        def logged_load(slave: Slave, fmu_path, *rest, **named) -> None:
            log("fmu load", Path(fmu_path).stem)
            load(slave, fmu_path, *rest, **named)

        @functools.wraps(reset)
        def logged_reset(slave: Slave) -> None:
            log("fmu reset", Path(slave.fmu_path).stem)
            reset(slave)

        cases.Study.stage = logged_stage  # type: ignore[method-assign]
        thesis.run_case = logged_case
        Slave.__init__ = logged_load  # type: ignore[method-assign]
        Slave.reset = logged_reset  # type: ignore[method-assign]
        self.stdout = contextlib.redirect_stdout(Stamped(sys.stdout, log))
        self.stdout.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.stdout.__exit__(*exc)
        cases.Study.stage = self.stage  # type: ignore[method-assign]
        thesis.run_case = self.run_case
        Slave.__init__ = self.load  # type: ignore[method-assign]
        Slave.reset = self.reset  # type: ignore[method-assign]
        os.close(self.fd)

    def read(self) -> list[Event]:
        events = []
        for line in self.path.read_text().splitlines():
            at, pid, kind, text = line.split("\t", 3)
            events.append(Event(float(at), int(pid), kind, text))
        return sorted(events, key=lambda e: e.time)


class Stamped(io.TextIOBase):
    """A text stream passing everything to ``stream`` and logging each complete line."""

    def __init__(self, stream, log) -> None:
        self.stream, self.log, self.pending = stream, log, ""

    def write(self, text: str) -> int:
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if line.strip():
                self.log("line", line.strip())
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return self.stream.isatty()

    def fileno(self) -> int:
        return self.stream.fileno()

    @property
    def encoding(self) -> str:
        return getattr(self.stream, "encoding", "utf-8")


def doing(events: list[Event], pid: int, at: float) -> str:
    """What process ``pid`` was doing at ``at``: its case and its open stages."""
    open_stages: list[str] = []
    case = ""
    for event in events:
        if event.time > at:
            break
        if event.pid != pid:
            continue
        if event.kind == "enter":
            open_stages.append(event.text)
        elif event.kind == "exit" and event.text in open_stages:
            open_stages.remove(event.text)
        elif event.kind == "case":  # kept after run_case: the case's report follows it
            case = f"case {event.text}"
    stages = " > ".join(s.split(" (")[0] for s in open_stages) or "no stage"
    return f"{case}: {stages}" if case else stages


def fmu_counts(events: list[Event]) -> str:
    """How often each FMU was loaded (extracted, its library loaded, instantiated) and
    reset for another run (fmi2Reset), and by how many processes."""
    counts: dict[str, dict[str, int]] = {}
    loaders: set[int] = set()
    for event in events:
        if event.kind in ("fmu load", "fmu reset"):
            kind = event.kind.split()[1]
            counts.setdefault(event.text, {"load": 0, "reset": 0})[kind] += 1
            if kind == "load":
                loaders.add(event.pid)
    loads = sum(c["load"] for c in counts.values())
    resets = sum(c["reset"] for c in counts.values())
    lines = [f"FMU instances: {loads} loads (extract, load, fmi2Instantiate) in "
             f"{len(loaders)} processes, {resets} resets (fmi2Reset) for another run, "
             f"{loads + resets} runs of an instance in all"]
    for name, c in sorted(counts.items()):
        lines.append(f"  {name:<18} loaded {c['load']:4d}   reset {c['reset']:4d}")
    return "\n".join(lines)


def last_line(events: list[Event], at: float) -> str:
    """The last progress line printed (by any process) before ``at``, and when."""
    lines = [e for e in events if e.kind == "line" and e.time <= at]
    return f"{lines[-1].text!r} ({at - lines[-1].time:.1f} s before)" if lines else "none"


def role(events: list[Event], pid: int, main: int) -> str:
    """main, case worker (ran a case) or path worker (ran the shared co-simulations)."""
    if pid == main:
        return "main"
    kinds = {e.kind for e in events if e.pid == pid}
    return "case worker" if "case" in kinds else "path worker" if "enter" in kinds else "child"


# ---------------------------------------------------------------------------- memory


def memory_summary(sampler: Sampler, events: list[Event]) -> str:
    """The memory lines printed after the timings."""
    if sampler.peak_rss is None or sampler.peak_pss is None or sampler.peak_system is None:
        return "memory: no samples"
    main = sampler.main.pid
    roles = {pid: role(events, pid, main) for pid in sampler.per_process}
    workers = [pid for pid, name in roles.items() if name != "main"]
    lines = [f"memory (RSS and PSS of this process and its children, {sampler.count} "
             f"samples every {SAMPLE_INTERVAL} s, longest gap {sampler.longest_gap:.1f} s):"]

    def at_peak(name: str, sample: Sample, value: int) -> None:
        lines.append(f"  peak {name} sum {value / GB:6.2f} GB at "
                     f"{sample.time - sampler.started:.1f} s into the study, "
                     f"{len(sample.memory)} processes; last line "
                     f"{last_line(events, sample.time)}")
        for pid, (rss, pss) in sorted(sample.memory.items(), key=lambda kv: -kv[1][1]):
            lines.append(f"    {roles.get(pid, 'child'):<12} {pid:>7}  RSS {rss / GB:6.2f} GB"
                         f"  PSS {pss / GB:6.2f} GB   {doing(events, pid, sample.time)}")

    at_peak("RSS", sampler.peak_rss, sampler.peak_rss.rss)
    at_peak("PSS", sampler.peak_pss, sampler.peak_pss.pss)
    rss_pid = max(sampler.per_process, key=lambda pid: sampler.per_process[pid]["rss"][0])
    pss_pid = max(sampler.per_process, key=lambda pid: sampler.per_process[pid]["pss"][0])
    for name, pid in (("RSS", rss_pid), ("PSS", pss_pid)):
        value, at = sampler.per_process[pid][name.lower()]
        lines.append(f"  largest single process {name} {value / GB:6.2f} GB: {roles[pid]} "
                     f"{pid} at {at - sampler.started:.1f} s, {doing(events, pid, at)}")
    lines.append("  per process peak:")
    for pid in sorted(sampler.per_process, key=lambda pid: (roles[pid] != "main", pid)):
        (rss, rss_at), (pss, pss_at) = (sampler.per_process[pid]["rss"],
                                        sampler.per_process[pid]["pss"])
        lines.append(f"    {roles[pid]:<12} {pid:>7}  RSS {rss / GB:6.2f} GB "
                     f"({doing(events, pid, rss_at)})  PSS {pss / GB:6.2f} GB "
                     f"({doing(events, pid, pss_at)})")
    lines.append(f"  worker processes: {sampler.concurrent} at most at once, {len(workers)} "
                 f"over the study ({sum(roles[p] == 'path worker' for p in workers)} path "
                 f"workers, {sum(roles[p] == 'case worker' for p in workers)} case workers)")
    system = sampler.peak_system
    lines.append(f"  machine memory in use (total - available) at most {system.system / GB:.2f}"
                 f" GB, at {system.time - sampler.started:.1f} s (the PSS sum then "
                 f"{system.pss / GB:.2f} GB)")
    lines.append("  goal: at most 2 GB summed over the processes (PSS) with two workers")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
