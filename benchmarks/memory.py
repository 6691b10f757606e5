"""Memory of a benchmark's process and its children, sampled while a block runs.

RSS (resident set) and PSS (proportional set size: shared pages split among the
processes that map them; ``psutil.Process.memory_full_info``) of this process and all
its children (recursive) every ``SAMPLE_INTERVAL`` s in a background thread; kept are
the samples at the peak of each sum, each process's peak and the machine's memory in
use (total - available).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import psutil

SAMPLE_INTERVAL = 0.2  # s, between memory samples
GB = 1e9


@dataclass
class Sample:
    time: float
    memory: dict[int, tuple[int, int]]  # pid -> (RSS, PSS) bytes
    system: int  # bytes in use on the machine (total - available)

    @property
    def rss(self) -> int:
        return sum(rss for rss, _ in self.memory.values())

    @property
    def pss(self) -> int:
        return sum(pss for _, pss in self.memory.values())


@dataclass
class Sampler:
    """RSS and PSS of this process and its children (recursive) every SAMPLE_INTERVAL s
    in a background thread while the block runs; keeps the samples at the peak of each
    sum, each process's peak and the machine's."""

    count: int = 0
    longest_gap: float = 0.0
    started: float = 0.0
    peak_rss: Sample | None = None
    peak_pss: Sample | None = None
    peak_system: Sample | None = None
    per_process: dict[int, dict[str, tuple[int, float]]] = field(default_factory=dict)
    concurrent: int = 0  # most children at once

    def __post_init__(self) -> None:
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, name="memory sampler", daemon=True)
        self.main = psutil.Process()
        self.known: dict[int, psutil.Process] = {}

    def __enter__(self) -> Sampler:
        self.started = time.monotonic()
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join()

    def run(self) -> None:
        last = time.monotonic()
        while True:
            self.take()
            now = time.monotonic()
            self.longest_gap = max(self.longest_gap, now - last)
            last = now
            if self.stop.wait(SAMPLE_INTERVAL):
                self.take()
                return

    def process(self, pid: int) -> psutil.Process:
        """The same psutil.Process per pid (its create time guards against reuse)."""
        if pid not in self.known:
            self.known[pid] = psutil.Process(pid)
        return self.known[pid]

    def take(self) -> None:
        at = time.monotonic()
        memory: dict[int, tuple[int, int]] = {}
        try:
            children = self.main.children(recursive=True)
        except psutil.Error:
            children = []
        self.concurrent = max(self.concurrent, len(children))
        for proc in [self.main, *children]:
            try:
                info = self.process(proc.pid).memory_full_info()
            except psutil.Error:  # gone between listing and reading
                continue
            memory[proc.pid] = (info.rss, info.pss)
        virtual = psutil.virtual_memory()
        sample = Sample(at, memory, virtual.total - virtual.available)
        self.count += 1
        if self.peak_rss is None or sample.rss > self.peak_rss.rss:
            self.peak_rss = sample
        if self.peak_pss is None or sample.pss > self.peak_pss.pss:
            self.peak_pss = sample
        if self.peak_system is None or sample.system > self.peak_system.system:
            self.peak_system = sample
        for pid, (rss, pss) in memory.items():
            peaks = self.per_process.setdefault(pid, {"rss": (0, at), "pss": (0, at)})
            if rss > peaks["rss"][0]:
                peaks["rss"] = (rss, at)
            if pss > peaks["pss"][0]:
                peaks["pss"] = (pss, at)
