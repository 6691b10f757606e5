"""The sweep engine: independent cases on a Dask cluster, each written to disk as it ends.

Folder layout (``folder``): ``cases/<id>/`` one folder per finished case (``case.json``:
its row of the table and the SHA-256 digests of that row and of every file of the case;
and the case's own files), ``shared/`` what every case reads (a kind's cache),
``failures.json`` the cases that raised in the last run, and the table of every finished
case (``results.parquet`` or ``results.csv``).

- Resumable: a case's folder is written under a temporary name and renamed when whole
  (``os.replace``, atomic on one file system); a case whose folder holds what its
  ``case.json`` records (same files, same digests, the plan's parameters) is done and
  never submitted again. Any other case folder (a changed or missing file, a missing or
  unreadable ``case.json``, a folder left half written) is removed with a one-line
  warning naming the case, and the case computed again. An interrupted sweep keeps every
  case that finished.
- Shared clusters: every task's key is a digest of what it computes (the function and the
  full content of its inputs: the kind, the shared inputs, the case's parameters), so
  sweeps sharing a scheduler share only what is the same.
- A case that raises is reported (its error, one line) and the others go on.
- A lost worker: its cases are pure tasks; the scheduler reruns them on the other
  workers (up to ``distributed.scheduler.allowed-failures`` deaths of one case).
- Results are written by this process (the client): workers need no shared file system.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import shutil
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from orchestrator.cosim.outputs import output_error

from .config import SweepError

if TYPE_CHECKING:  # Dask is imported where it is used: a sweep's first line comes first
    from distributed import Client, Future

CASES = "cases"
SHARED = "shared"
CASE_FILE = "case.json"
FAILURES = "failures.json"
FORMATS = ("parquet", "csv")
RECORD = 1  # the layout of case.json: {"record", "row", "row_sha256", "files"}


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
    ``finish(folder, rows)`` draws what the finished cases show (returns lines to print);
    ``inputs`` is what every case's result depends on besides its parameters (its content
    is in every task's key: the base scenario, the kind's settings)."""

    kind: str
    cases: dict[str, dict]
    evaluate: Callable[[Any, dict], CaseResult]
    prepare: Callable[[Client, Path], Future | None]
    describe: Callable[[dict], str]
    identity: dict
    finish: Callable[[Path, dict[str, dict]], list[str]]
    inputs: Any = None


@dataclass
class Outcome:
    """A sweep's cases after a run: finished (id -> row, in plan order), failed (id ->
    error) and those computed in this run (the rest were on disk already)."""

    rows: dict[str, dict]
    failed: dict[str, str]
    computed: list[str]
    table: Path | None = None


def content_key(name: str, *inputs: Any) -> str:
    """A Dask key for ``name`` computed from ``inputs``: a digest of their content (futures
    by their keys), the same on every client; refused where it cannot be (a random
    key would hide nothing wrong, but share nothing either)."""
    import dask
    from dask.base import tokenize

    with dask.config.set({"tokenize.ensure-deterministic": True}):
        return f"{name}-{tokenize(*inputs)}"


def submit(client: Client, function: Callable, *args: Any, **options: Any) -> Future:
    """``client.submit`` under a key of the function and the content of its arguments."""
    key = content_key(getattr(function, "__name__", "task"), function, *args)
    return client.submit(function, *args, key=key, **options)


def share(client: Client, name: str, value: Any) -> Future:
    """``value`` on every worker, under a key of its content (one future, whatever its
    type: a dict given to ``scatter`` would be taken as keys and values)."""
    key = content_key(name, value)
    return client.scatter({key: value}, broadcast=True)[key]


TARGET, SPILL = 0.5, 0.6  # of a worker's memory limit: held results spilled down to TARGET
QUIET_LOGGERS = ("distributed", "tornado", "bokeh")
_quiet_lock = threading.Lock()
_quiet: dict[str, Any] = {"depth": 0, "levels": {}, "filters": []}


@contextmanager
def quiet() -> Iterator[None]:
    """Dask's messages a user cannot act on (startup and shutdown, ports in use, a worker
    restarted, a slow event loop) kept from the terminal: the ``distributed`` loggers at
    ERROR and its UserWarnings ignored while the block runs (in any number of threads:
    the last block to end puts them back)."""
    with _quiet_lock:
        if not _quiet["depth"]:
            names = {name for name in logging.root.manager.loggerDict
                     if name.split(".")[0] in QUIET_LOGGERS} | set(QUIET_LOGGERS)
            _quiet["levels"] = {name: logging.getLogger(name).level for name in names}
            warnings.filterwarnings("ignore", category=UserWarning,
                                    module=r"(distributed|dask)(\.|$)")
            warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
            _quiet["filters"] = warnings.filters[:2]
            for name in names:
                logging.getLogger(name).setLevel(logging.ERROR)
        _quiet["depth"] += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet["depth"] -= 1
            if not _quiet["depth"]:
                for name, level in _quiet["levels"].items():
                    logging.getLogger(name).setLevel(level)
                filters: list = warnings.filters  # type: ignore[assignment]  # a list
                for added in _quiet["filters"]:
                    with suppress(ValueError):
                        filters.remove(added)
                getattr(warnings, "_filters_mutated", lambda: None)()  # drop cached verdicts


@contextmanager
def hushed() -> Iterator[None]:
    """Dask's loggers silent (a client or cluster closing after its scheduler was lost logs
    the reconnection it gives up, with a traceback)."""
    names = [name for name in logging.root.manager.loggerDict
             if name.split(".")[0] in QUIET_LOGGERS]
    levels = {name: logging.getLogger(name).level for name in names}
    for name in names:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for name, level in levels.items():
            logging.getLogger(name).setLevel(level)


@contextmanager
def connect(scheduler: str | None = None, workers: int | None = None,
            memory: float = 0.0) -> Iterator[Client]:
    """A client of the cluster at ``scheduler`` (an address such as tcp://host:8786; else
    Dask's configuration ``scheduler-address``, if set), or of a LocalCluster of
    ``workers`` processes (default: one per core), one thread each. A LocalCluster worker
    whose process passes SPILL of ``memory`` GB (0: no limit) moves the results it holds
    to its local disk (Dask's spilling), down to TARGET; it is never paused or killed."""
    import dask
    from distributed import Client, LocalCluster

    from .threads import PinThreads

    address = scheduler or dask.config.get("scheduler-address", None)
    with quiet():
        cluster = None
        if address:
            try:
                client = Client(address)
            except (OSError, TimeoutError, ValueError) as error:
                reason = str(error).splitlines()[0] if str(error) else type(error).__name__
                raise SweepError(f"cannot reach the Dask scheduler at {address}: "
                                 f"{reason}") from None
        else:
            count = workers or os.cpu_count() or 1
            limits = {"distributed.worker.memory.target": TARGET,
                      "distributed.worker.memory.spill": SPILL,
                      "distributed.worker.memory.pause": False,
                      "distributed.worker.memory.terminate": False}
            with dask.config.set(limits):  # the nanny hands this configuration to its worker
                cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                                       dashboard_address=":0",  # its HTTP server on any port
                                       scheduler_kwargs={"dashboard": False},
                                       silence_logs=logging.ERROR,
                                       memory_limit=int(memory * 1e9) if memory else 0)
            client = Client(cluster)
            client.wait_for_workers(count)  # data scattered now reaches every worker
        try:
            client.register_plugin(PinThreads())
            yield client
        finally:
            with hushed():
                client.close()
                if cluster is not None:
                    cluster.close()


class SchedulerLost(SweepError):
    """The client lost its scheduler mid-sweep; the finished cases are kept."""


def start(folder: Path, plan: Plan) -> None:
    """Create the sweep folder, or check that it holds this sweep (to resume it)."""
    stored = folder / "sweep.json"
    identity = json.loads(json.dumps({"kind": plan.kind, **plan.identity}))
    if stored.exists():
        try:
            held = json.loads(stored.read_text())
        except (OSError, ValueError):
            held = None
        if held != identity:
            raise ValueError(f"{folder} holds another sweep ({stored} differs); resume it "
                             f"with the same sweep file, or give another output folder")
        return
    try:
        (folder / CASES).mkdir(parents=True, exist_ok=True)
        _atomic_write(stored, json.dumps(identity, indent=2) + "\n")
    except OSError as error:
        raise output_error(error) from None


def finished(folder: Path, plan: Plan | None = None,
             say: Callable[[str], None] = print) -> dict[str, dict]:
    """The rows of the cases on disk whose folders hold what their ``case.json`` records
    (id -> row; with ``plan``, only its cases, with its parameters). Any other case folder
    is removed, and a folder left half written, each with a warning naming the case."""
    cases = folder / CASES
    out = {}
    entries = sorted(cases.iterdir()) if cases.is_dir() else []
    for path in entries:
        name = path.name
        if name.startswith("."):
            if name.endswith(".tmp"):  # a case stopped while its folder was being written
                say(f"warning: case {name[1:-4]}: removing the folder a stopped sweep left "
                    f"half written ({path})")
                _remove(path)
            continue
        if plan is not None and name not in plan.cases:
            continue  # not this sweep's: left alone
        problem, row = _verify(path, None if plan is None else plan.cases[name])
        if problem:
            say(f"warning: case {name}: {problem}; computing it again")
            _remove(path)
        else:
            out[name] = row
    return out


def _verify(path: Path, parameters: dict | None) -> tuple[str, dict]:
    """("", row) if the case folder ``path`` holds what its case.json records, else
    (what is wrong, {})."""
    record = path / CASE_FILE
    if not path.is_dir():
        return f"{path} is not a folder", {}
    if not record.exists():
        return f"{path} has no {CASE_FILE} (a case folder not written whole)", {}
    try:
        data = json.loads(record.read_bytes())
    except (OSError, ValueError) as error:
        return f"{record} is unreadable ({type(error).__name__})", {}
    if not (isinstance(data, dict) and data.get("record") == RECORD
            and isinstance(data.get("row"), dict) and isinstance(data.get("files"), dict)
            and isinstance(data.get("row_sha256"), str)):
        return f"{record} is not a case record of this version", {}
    row = data["row"]
    if _digest(_row_text(row).encode()) != data["row_sha256"]:
        return f"{record}: its row differs from its recorded digest", {}
    if parameters is not None and {k: row.get(k, ...) for k in parameters} != _clean(
            parameters):
        return f"{record}: its parameters are not the sweep file's", {}
    present = {p.name for p in path.iterdir()} - {CASE_FILE}
    recorded = set(data["files"])
    if present != recorded:
        missing, extra = sorted(recorded - present), sorted(present - recorded)
        return (f"{path}: " + "; ".join(
            ([f"missing {missing}"] if missing else []) +
            ([f"not recorded {extra}"] if extra else []))), {}
    for name, digest in sorted(data["files"].items()):
        try:
            if not (path / name).is_file() or _file_digest(path / name) != digest:
                return f"{path / name} differs from its recorded digest", {}
        except OSError as error:
            return f"{path / name} is unreadable ({error.strerror})", {}
    return "", row


def run_cases(client: Client, folder: Path, plan: Plan, form: str = "parquet",
              say: Callable[[str], None] = print,
              on_done: Callable[[str], None] | None = None) -> Outcome:
    """Run the plan's cases not yet on disk; write each as it ends, then the table in
    ``form`` (also when interrupted). ``on_done(case id)`` is called after each case is
    written."""
    from distributed import as_completed

    if form not in FORMATS:
        raise ValueError(f"table format {form!r} is not one of {FORMATS}")
    start(folder, plan)
    done = finished(folder, plan, say)
    pending = [case for case in plan.cases if case not in done]
    total = len(plan.cases)
    say(f"{plan.kind} sweep: {total} cases, {total - len(pending)} done before, "
        f"{len(pending)} to run on {len(client.scheduler_info()['workers'])} workers")
    failed: dict[str, str] = {}
    computed: list[str] = []
    began = time.perf_counter()
    address = client.scheduler.address if client.scheduler else "?"
    try:
        if pending:
            (folder / SHARED).mkdir(exist_ok=True)
            shared = plan.prepare(client, folder / SHARED)
            inputs = content_key(plan.kind, plan.inputs)
            futures = {client.submit(plan.evaluate, shared, plan.cases[case], key=content_key(
                f"{plan.kind}-{case}", inputs, plan.evaluate, shared, plan.cases[case])): case
                for case in pending}
            for future in as_completed(futures):
                case = futures.pop(future)
                count = len(done) + len(failed) + 1
                try:
                    result = future.result()
                except Exception as error:  # the case's own error, or Dask's (cancelled)
                    if _lost(error):
                        raise
                    failed[case] = _one_line(error)
                    say(f"[{count}/{total}] {case}: FAILED: {failed[case]}")
                else:
                    done[case] = _write_case(folder, case, plan.cases[case], result)
                    computed.append(case)
                    say(f"[{count}/{total}] {case}: {plan.describe(done[case])} "
                        f"({time.perf_counter() - began:.1f} s)")
                    if on_done:
                        on_done(case)
                future.release()
    except Exception as error:
        if not _lost(error):
            raise
        raise SchedulerLost(f"lost the connection to the Dask scheduler at {address}: "
                            f"{len(done)} of {total} cases are finished and kept; run the "
                            f"same command to resume") from None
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
    try:
        if form == "parquet":
            import pyarrow.parquet as pq  # type: ignore[import-untyped]

            pq.write_table(table, temporary)
        else:
            import pyarrow.csv as pc  # type: ignore[import-untyped]

            pc.write_csv(table, temporary)
        os.replace(temporary, path)
    except OSError as error:
        raise output_error(error, path) from None
    return path


def _lost(error: BaseException) -> bool:
    """Whether ``error`` says the client lost its scheduler."""
    from distributed.client import FutureCancelledError

    return isinstance(error, FutureCancelledError) and error.reason == (
        "scheduler-connection-lost")


def _one_line(error: BaseException) -> str:
    text = " ".join(line.strip() for line in str(error).splitlines() if line.strip())
    return f"{type(error).__name__}: {text}"


def _clean(row: dict) -> dict:
    """A row as JSON holds it: non-finite numbers are null."""
    return json.loads(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v)
                                      else v) for k, v in row.items()}))


def _row_text(row: dict) -> str:
    return json.dumps(row, separators=(",", ":"))


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _write_case(folder: Path, case: str, parameters: dict, result: CaseResult) -> dict:
    """Write a finished case's folder atomically; return its row (parameters, then results)."""
    row = _clean({**parameters, **result.row})
    if CASE_FILE in result.files or any("/" in name or name.startswith(".")
                                        for name in result.files):
        raise ValueError(f"case {case}: its files {sorted(result.files)} must be plain names, "
                         f"not {CASE_FILE}")
    record = {"record": RECORD, "row": row, "row_sha256": _digest(_row_text(row).encode()),
              "files": {name: _digest(content) for name, content in result.files.items()}}
    target = folder / CASES / case
    temporary = folder / CASES / f".{case}.tmp"
    try:
        _remove(temporary)  # a case interrupted while being written
        temporary.mkdir(parents=True)
        for name, content in result.files.items():
            (temporary / name).write_bytes(content)
        (temporary / CASE_FILE).write_text(json.dumps(record, indent=2) + "\n")
        _remove(target)  # a folder that failed its check and came back since
        os.replace(temporary, target)
    except OSError as error:
        raise output_error(error) from None
    return row


def _remove(path: Path) -> None:
    """Remove a file or folder, if there."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
    except OSError as error:
        raise output_error(error) from None


def _record_failures(folder: Path, failed: dict[str, str]) -> None:
    path = folder / FAILURES
    try:
        if failed:
            _atomic_write(path, json.dumps(failed, indent=2) + "\n")
        elif path.exists():
            path.unlink()
    except OSError as error:
        raise output_error(error, path) from None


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
