"""FMU instances kept between runs, for a process that makes many runs.

Loading an FMU extracts it, loads its library and instantiates it; a worker that runs
dozens of systems of the same FMUs pays that each time. Inside ``keep()`` a system takes
its slaves from here: an instance of the same FMU file and name left by an earlier run
is reset (fmi2Reset) and given its new values instead, and is given back when the run
ends (terminated: the FMU writes its records then). A reset instance runs exactly as a
fresh one (``tests/orchestrator/test_instances.py``).
"""

from __future__ import annotations

import atexit
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing import util
from pathlib import Path

from .errors import CosimError
from .fmi3 import open_slave
from .slave import Slave

Key = tuple[str, int, int, str]  # FMU file, its mtime (ns) and size, instance name


class Instances:
    """Idle FMU instances by FMU file and instance name; counts of loads and reuses."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # a Dask worker may run cases in several threads
        self._idle: dict[Key, list[Slave]] = {}
        self._keys: dict[int, Key] = {}  # the key of each instance out, as it was taken
        self.loaded = 0
        self.reused = 0

    @staticmethod
    def _key(source: str | Path, name: str) -> Key:
        path = Path(source).resolve()
        status = path.stat()
        return str(path), status.st_mtime_ns, status.st_size, name

    def take(self, source: str | Path, name: str) -> Slave:
        """An instance of the FMU at ``source`` named ``name``: an idle one reset, or new."""
        key = self._key(source, name)
        while True:
            with self._lock:
                idle = self._idle.get(key)
                if not idle:
                    break
                slave = idle.pop()
            try:
                slave.reset()
            except CosimError:
                slave.close()
                continue
            self.reused += 1
            self._keys[id(slave)] = key
            return slave
        self.loaded += 1
        slave = open_slave(source, name)
        self._keys[id(slave)] = key
        return slave

    def give(self, slave: Slave, failed: bool = False) -> None:
        """End ``slave``'s run and keep it idle; after a failed run it is freed instead."""
        key = self._keys.pop(id(slave), None)
        if failed or key is None or not slave.usable:
            slave.close()
            return
        try:
            slave.finish()
        except CosimError:
            slave.close()
            raise
        with self._lock:
            self._idle.setdefault(key, []).append(slave)

    def close(self) -> None:
        """Free every idle instance."""
        with self._lock:
            idle = [slave for slaves in self._idle.values() for slave in slaves]
            self._idle.clear()
        for slave in idle:
            slave.close()


_kept: list[Instances] = []


def kept() -> Instances | None:
    """The instances this process keeps, if ``keep`` is in force."""
    return _kept[-1] if _kept else None


@contextmanager
def keep() -> Iterator[Instances]:
    """Keep FMU instances between the runs made inside; freed when the block ends."""
    instances = Instances()
    _kept.append(instances)
    try:
        yield instances
    finally:
        _kept.remove(instances)
        instances.close()


def keep_for_process() -> Instances:
    """Keep FMU instances for the rest of this process (a worker's: never the process
    that forks workers, whose instances they would inherit); freed at exit."""
    if _kept:
        return _kept[0]
    instances = Instances()
    _kept.append(instances)
    atexit.register(instances.close)
    util.Finalize(None, instances.close, exitpriority=10)  # a forked worker skips atexit
    return instances
