"""The sweep engine: independent cases on a Dask cluster, each written to disk as it ends.

Folder layout (``folder``): ``cases/<id>/`` one folder per finished case (``case.json``,
its row of the table, and the case's own files), ``shared/`` what every case reads
(a kind's cache), ``failures.json`` the cases that raised in the last run, and the
table of every finished case (``results.parquet`` or ``results.csv``).

- Resumable: a case's folder is written under a temporary name and renamed when whole
  (``os.replace``, atomic on one file system); a case whose folder exists is done and
  never submitted again. An interrupted sweep keeps every case that finished.
- A case that raises is reported (its error, one line) and the others go on.
- A lost worker: its cases are pure tasks; the scheduler reruns them on the other
  workers (up to ``distributed.scheduler.allowed-failures`` deaths of one case).
- Results are written by this process (the client): workers need no shared file system.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from distributed import Client, Future, LocalCluster, Worker, WorkerPlugin, as_completed

CASES = "cases"
SHARED = "shared"
CASE_FILE = "case.json"
FAILURES = "failures.json"
FORMATS = ("parquet", "csv")


@dataclass(frozen=True)
class CaseResult:
    """One case's output: its row of the table (flat: names to numbers, strings or
    booleans, SI units in the names) and its folder's files (name -> content)."""

    row: dict
    files: dict[str, bytes] = field(default_factory=dict)


@dataclass(frozen=True)
class Plan:
    """What a sweep computes. ``cases``: case id -> parameters (JSON-able, in the table).
    ``evaluate(shared, parameters)`` runs one case on a worker (pure: same input, same
    result). ``prepare(client, shared_folder)`` returns what every case reads (a future,
    or None), called only when some case is still to run. ``describe(row)`` says a result
    in a few words; ``identity`` is what must match for a folder to be resumed;
    ``finish(folder, rows)`` draws what the finished cases show (returns lines to print)."""

    kind: str
    cases: dict[str, dict]
    evaluate: Callable[[Any, dict], CaseResult]
    prepare: Callable[[Client, Path], Future | None]
    describe: Callable[[dict], str]
    identity: dict
    finish: Callable[[Path, dict[str, dict]], list[str]]


@dataclass
class Outcome:
    """A sweep's cases after a run: finished (id -> row, in plan order), failed (id ->
    error) and those computed in this run (the rest were on disk already)."""

    rows: dict[str, dict]
    failed: dict[str, str]
    computed: list[str]
    table: Path | None = None


class PinThreads(WorkerPlugin):
    """Every worker runs numpy's BLAS and OpenMP pools on one thread: one case, one core."""

    def setup(self, worker: Worker) -> None:
        import numpy  # noqa: F401  (load the BLAS libraries first, so the limit covers them)
        import scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)


@contextmanager
def connect(scheduler: str | None = None, workers: int | None = None) -> Iterator[Client]:
    """A client of the cluster at ``scheduler`` (an address such as tcp://host:8786), or
    of a LocalCluster of ``workers`` processes (default: one per core), one thread each."""
    if scheduler:
        with Client(scheduler) as client:
            client.register_plugin(PinThreads())
            yield client
        return
    count = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        client.register_plugin(PinThreads())
        yield client


def start(folder: Path, plan: Plan) -> None:
    """Create the sweep folder, or check that it holds this sweep (to resume it)."""
    stored = folder / "sweep.json"
    identity = json.loads(json.dumps({"kind": plan.kind, **plan.identity}))
    if stored.exists():
        if json.loads(stored.read_text()) != identity:
            raise ValueError(f"{folder} holds another sweep ({stored} differs); resume it "
                             f"with the same sweep file, or give another output folder")
        return
    (folder / CASES).mkdir(parents=True, exist_ok=True)
    _atomic_write(stored, json.dumps(identity, indent=2) + "\n")


def finished(folder: Path) -> dict[str, dict]:
    """The rows of the cases on disk (id -> row)."""
    out = {}
    for case in sorted((folder / CASES).glob(f"*/{CASE_FILE}")):
        if not case.parent.name.startswith("."):  # a folder being written is not a case
            out[case.parent.name] = json.loads(case.read_text())
    return out


def run_cases(client: Client, folder: Path, plan: Plan, form: str = "parquet",
              say: Callable[[str], None] = print,
              on_done: Callable[[str], None] | None = None) -> Outcome:
    """Run the plan's cases not yet on disk; write each as it ends, then the table in
    ``form`` (also when interrupted). ``on_done(case id)`` is called after each case is
    written."""
    if form not in FORMATS:
        raise ValueError(f"table format {form!r} is not one of {FORMATS}")
    start(folder, plan)
    done = finished(folder)
    pending = [case for case in plan.cases if case not in done]
    total = len(plan.cases)
    say(f"{plan.kind} sweep: {total} cases, {total - len(pending)} done before, "
        f"{len(pending)} to run on {len(client.scheduler_info()['workers'])} workers")
    failed: dict[str, str] = {}
    computed: list[str] = []
    began = time.perf_counter()
    try:
        if pending:
            (folder / SHARED).mkdir(exist_ok=True)
            shared = plan.prepare(client, folder / SHARED)
            futures = {client.submit(plan.evaluate, shared, plan.cases[case], pure=True): case
                       for case in pending}
            for future in as_completed(futures):
                case = futures.pop(future)
                count = len(done) + len(failed) + 1
                try:
                    result = future.result()
                except Exception as error:  # the case's own error, or Dask's (cancelled)
                    failed[case] = f"{type(error).__name__}: {error}"
                    say(f"[{count}/{total}] {case}: FAILED: {failed[case]}")
                else:
                    done[case] = _write_case(folder, case, plan.cases[case], result)
                    computed.append(case)
                    say(f"[{count}/{total}] {case}: {plan.describe(done[case])} "
                        f"({time.perf_counter() - began:.1f} s)")
                    if on_done:
                        on_done(case)
                future.release()
    finally:  # what finished is kept in the table, interrupted or not
        rows = {case: done[case] for case in plan.cases if case in done}
        _record_failures(folder, failed)
        outcome = Outcome(rows, failed, computed,
                          write_table(folder, rows, form) if rows else None)
    return outcome


def write_table(folder: Path, rows: Mapping[str, dict], form: str = "parquet") -> Path:
    """The rows as one table, ``results.parquet`` (pyarrow) or ``results.csv``: a column
    ``case`` then the union of the rows' columns in first-seen order (missing: null)."""
    import pyarrow as pa  # type: ignore[import-untyped]  # pyarrow ships no type hints

    names: dict[str, None] = {"case": None}
    for row in rows.values():
        names.update(dict.fromkeys(row))
    columns = {name: [case if name == "case" else row.get(name) for case, row in rows.items()]
               for name in names}
    table = pa.table(columns)
    path = folder / f"results.{form}"
    temporary = path.with_name(f".{path.name}.tmp")
    if form == "parquet":
        import pyarrow.parquet as pq  # type: ignore[import-untyped]

        pq.write_table(table, temporary)
    else:
        import pyarrow.csv as pc  # type: ignore[import-untyped]

        pc.write_csv(table, temporary)
    os.replace(temporary, path)
    return path


def _write_case(folder: Path, case: str, parameters: dict, result: CaseResult) -> dict:
    """Write a finished case's folder atomically; return its row (parameters, then results)."""
    row = {**parameters, **result.row}
    row = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
           for k, v in row.items()}
    target = folder / CASES / case
    temporary = folder / CASES / f".{case}.tmp"
    shutil.rmtree(temporary, ignore_errors=True)  # a case interrupted while being written
    temporary.mkdir(parents=True)
    for name, content in result.files.items():
        (temporary / name).write_bytes(content)
    (temporary / CASE_FILE).write_text(json.dumps(row, indent=2) + "\n")
    os.replace(temporary, target)
    return row


def _record_failures(folder: Path, failed: dict[str, str]) -> None:
    path = folder / FAILURES
    if failed:
        _atomic_write(path, json.dumps(failed, indent=2) + "\n")
    elif path.exists():
        path.unlink()


def _atomic_write(path: Path, text: str) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def npy_bytes(array: Any) -> bytes:
    """An array as the bytes of a .npy file."""
    import numpy as np

    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array))
    return buffer.getvalue()
