"""Sweep files (SWEEP.toml): which cases a sweep runs and where (scenarios/README.md).

A [sweep] table (name, kind, format, workers, description) and the tables of its kind:
[placement] for the actuator placement map; [scenario], [grid] and [[case]] for a sweep
of scenario runs. Every error names the file, the table, the key and what is allowed;
unknown tables and keys are refused; malformed TOML gets the parser's line and column.
A sweep runs at most MAX_CASES cases. The scheduler's address is never read from a
sweep file (a Dask client unpickles what its scheduler sends): it comes from the command
line (``--scheduler``) or Dask's own configuration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from orchestrator.impact.scenario import read_toml

KIND_TABLES = {"placement": ("placement",), "scenario": ("scenario", "grid", "case")}
WORKER_MEMORY = 1.0  # GB a LocalCluster worker holds before spilling, by default
SWEEP_KEYS = {"name": "", "kind": "", "description": "", "format": "parquet", "workers": 0,
              "worker_memory": WORKER_MEMORY}
MAX_WORKER_MEMORY = 1024.0  # GB
TABLE_FORMATS = ("parquet", "csv")
MAX_CASES = 200_000  # cases of one sweep at most (a grid's combinations and the rest)


class SweepError(ValueError):
    """A sweep file that cannot run; the message names the file, table and key."""


@dataclass(frozen=True)
class Sweep:
    """A checked [sweep] table and the kind's tables as given (checked by the kind)."""

    path: Path
    name: str
    kind: str
    form: str  # table format: parquet or csv
    workers: int  # LocalCluster worker processes; 0 for one per core
    tables: dict = field(default_factory=dict)
    worker_memory: float = WORKER_MEMORY  # GB; 0: no limit


def check_keys(sweep: Sweep, table: str, given: object, allowed: dict) -> None:
    """Refuse a table that is not a table, or has keys outside ``allowed``."""
    if not isinstance(given, dict):
        raise SweepError(f"{sweep.path}: [{table}] must be a table")
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise SweepError(f"{sweep.path}: [{table}] unknown key(s) {unknown}; allowed: "
                         f"{sorted(allowed)}")


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file and check its [sweep] table; raises SweepError naming the fault."""
    path = Path(path)
    data = read_toml(path, "sweep", SweepError)
    settings = data.get("sweep")
    if not isinstance(settings, dict):
        raise SweepError(f"{path}: no [sweep] table (it names the kind: "
                         f"{' or '.join(KIND_TABLES)})")
    kind = settings.get("kind")
    if kind not in KIND_TABLES:
        raise SweepError(f"{path}: [sweep] kind = {kind!r}; allowed: {sorted(KIND_TABLES)}")
    unknown = sorted(set(data) - {"sweep", *KIND_TABLES[kind]})
    if unknown:
        raise SweepError(f"{path}: unknown table(s) {unknown} for kind {kind!r}; allowed: "
                         f"{['sweep', *KIND_TABLES[kind]]}")
    sweep = Sweep(path, path.stem, kind, "parquet", 0)
    if "scheduler" in settings:
        raise SweepError(f"{path}: [sweep] scheduler is not read from a sweep file (a Dask "
                         f"client unpickles what its scheduler sends): remove it and pass "
                         f"--scheduler ADDRESS instead")
    check_keys(sweep, "sweep", settings, SWEEP_KEYS)
    values = {**SWEEP_KEYS, "name": path.stem, **settings}
    for key in ("name", "description", "format"):
        if not isinstance(values[key], str):
            raise SweepError(f"{path}: [sweep] {key} = {values[key]!r} must be a string")
    if not values["name"] or "/" in values["name"]:
        raise SweepError(f"{path}: [sweep] name = {values['name']!r} must be a non-empty "
                         f"folder name")
    if values["format"] not in TABLE_FORMATS:
        raise SweepError(f"{path}: [sweep] format = {values['format']!r}; allowed: "
                         f"{list(TABLE_FORMATS)}")
    workers = values["workers"]
    if isinstance(workers, bool) or not isinstance(workers, int) or not 0 <= workers <= 1024:
        raise SweepError(f"{path}: [sweep] workers = {workers!r} must be a whole number in "
                         f"0..1024 (0: one per core)")
    memory = values["worker_memory"]
    if (isinstance(memory, bool) or not isinstance(memory, int | float)
            or not 0 <= memory <= MAX_WORKER_MEMORY):
        raise SweepError(f"{path}: [sweep] worker_memory = {memory!r} must be a number of GB "
                         f"in 0..{MAX_WORKER_MEMORY:g} (0: no limit)")
    return Sweep(path, values["name"], kind, values["format"], workers,
                 {k: v for k, v in data.items() if k != "sweep"}, float(memory))


def check_count(sweep: Sweep, count: int, what: str) -> None:
    """Refuse a sweep of more than MAX_CASES cases (``what`` says how they are counted)."""
    if count > MAX_CASES:
        raise SweepError(f"{sweep.path}: {what} make {count:,} cases, more than a sweep runs "
                         f"(at most {MAX_CASES:,}); split it into several sweeps")
