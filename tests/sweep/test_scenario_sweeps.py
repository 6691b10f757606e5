"""Scenario sweeps as users meet them: sweeps sharing one scheduler keep their own results,
a base is optional, resume recomputes a case whose folder is not what its case.json
records, one sweep at a time writes a folder, a large grid answers at once. The runs are
short (20 ms, the sphere 1 mm above the plate, 4 receivers)."""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest
from distributed import LocalCluster

from orchestrator.cli import main
from orchestrator.cosim.outputs import lock_path
from orchestrator.sweep.driver import run_sweep

from .conftest import ROOT

BASE = """\
[run]
name = "drop"
stop_time = {stop}
figures = false
[contact]
drop_height = 0.001
[radiator]
receiver_count = 4
[plate]
impact_y = {y}
"""
SWEEP = """\
[sweep]
kind = "scenario"
{sweep}
[scenario]
base = "base.toml"
[grid]
"plate.impact_x" = [0.2, 0.4, 0.6]
"""
SECOND = "0002-plate.impact_x=0.4"  # the second case's folder: its number and its value
VARYING = {"wall_time_s"}  # the one value of a row that differs from run to run


def write_sweep(where: Path, y: float = 0.35, stop: float = 0.02, sweep: str = "") -> Path:
    where.mkdir(parents=True, exist_ok=True)
    (where / "base.toml").write_text(BASE.format(y=y, stop=stop))
    path = where / "sweep.toml"
    path.write_text(SWEEP.format(sweep=sweep))
    return path


def table(folder: Path) -> dict[str, dict]:
    """The results table, case -> row, without the values that vary from run to run."""
    return {row.pop("case"): {k: v for k, v in row.items() if k not in VARYING}
            for row in pq.read_table(folder / "results.parquet").to_pylist()}


def command(*args: str | Path) -> subprocess.Popen:
    """``impactnoise ARGS`` of this checkout in a new process (stdout and stderr piped)."""
    return subprocess.Popen([sys.executable, "-c", "import sys; from orchestrator.cli import "
                             "main; sys.exit(main())", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finished(process: subprocess.Popen) -> subprocess.CompletedProcess:
    out, err = process.communicate(timeout=300)
    return subprocess.CompletedProcess(process.args, process.returncode, out, err)


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of two workers that every sweep of this module shares."""
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        yield cluster


@pytest.fixture(scope="module")
def clean(cluster, tmp_path_factory) -> tuple[Path, Path, dict[str, dict]]:
    """(sweep file, its folder, its table) of a sweep run once, start to end."""
    where = tmp_path_factory.mktemp("clean")
    sweep = write_sweep(where)
    outcome = run_sweep(sweep, where / "out", cluster.scheduler_address, say=lambda _: None)
    assert len(outcome.computed) == 3 and not outcome.failed
    return sweep, where / "out", table(where / "out")


def test_two_sweeps_on_one_scheduler_keep_their_own_results(cluster, tmp_path):
    """Two sweeps whose bases differ in [plate] impact_y alone, each run alone, then both
    at once on the same scheduler (two `impactnoise sweep --scheduler` processes): each
    gets its own results, value for value, and Dask says nothing."""
    address = cluster.scheduler_address
    sweeps = {y: write_sweep(tmp_path / f"y{y}", y) for y in (0.2, 0.5)}
    alone = {}
    for y, sweep in sweeps.items():
        done = finished(command("sweep", sweep, "-o", sweep.parent / "alone", "--scheduler",
                                address))
        assert done.returncode == 0 and done.stderr == "", done.stderr
        alone[y] = table(sweep.parent / "alone")
    assert alone[0.2] != alone[0.5]  # the bases give different results
    runs = {y: command("sweep", sweep, "-o", sweep.parent / "together", "--scheduler", address)
            for y, sweep in sweeps.items()}
    for y, process in runs.items():
        done = finished(process)
        assert done.returncode == 0 and done.stderr == "", done.stderr
        assert "3 cases, 0 done before, 3 to run on 2 workers" in done.stdout
        assert table(sweeps[y].parent / "together") == alone[y], y


def test_a_sweep_without_a_base_runs_every_default(cluster, tmp_path):
    sweep = tmp_path / "defaults.toml"
    sweep.write_text('[sweep]\nkind = "scenario"\n[[case]]\n"run.stop_time" = 0.02\n'
                     '"run.figures" = false\n"contact.drop_height" = 0.001\n'
                     '"radiator.receiver_count" = 4\n')
    outcome = run_sweep(sweep, tmp_path / "out", cluster.scheduler_address, say=lambda _: None)
    name = ("0001-run.stop_time=0.02-run.figures=False-contact.drop_height=0.001-"
            "radiator.receiver_count=4")[:96]
    assert not outcome.failed and list(outcome.rows) == [name]
    row = outcome.rows[name]
    assert row["run.name"] == f"impact-{name}" and row["peak_contact_force_n"] > 0


def truncate(folder: Path) -> None:
    path = folder / "contact.csv"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def flip(folder: Path) -> None:
    path = folder / "acoustics.mat"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def edit(folder: Path) -> None:
    path = folder / "case.json"
    text = path.read_text()
    assert '"peak_contact_force_n": ' in text
    path.write_text(text.replace('"peak_contact_force_n": ', '"peak_contact_force_n": 1', 1))


def garbage(folder: Path) -> None:
    (folder / "case.json").write_bytes(b"\x00\xffnot json{")


def unrecorded(folder: Path) -> None:
    (folder / "case.json").unlink()


def half_written(folder: Path) -> None:
    """A sweep stopped while it wrote the case: its temporary folder, and no case folder."""
    folder.rename(folder.with_name(f".{folder.name}.tmp"))


@pytest.mark.parametrize("fault", [truncate, flip, edit, garbage, unrecorded, half_written])
def test_resume_recomputes_a_case_that_is_not_what_it_recorded(clean, cluster, tmp_path,
                                                                fault):
    sweep, out, expected = clean
    folder = tmp_path / "out"
    shutil.copytree(out, folder)
    (folder / "results.parquet").unlink()
    kept = {p.name: p.stat().st_mtime_ns for p in (folder / "cases").glob("*/case.json")
            if p.parent.name != SECOND}
    fault(folder / "cases" / SECOND)
    lines: list[str] = []
    outcome = run_sweep(sweep, folder, cluster.scheduler_address, say=lines.append)
    assert outcome.computed == [SECOND] and not outcome.failed
    warnings = [line for line in lines if line.startswith("warning:")]
    assert len(warnings) == 1 and f"case {SECOND}:" in warnings[0], lines
    assert table(folder) == expected
    assert {p.name: p.stat().st_mtime_ns for p in (folder / "cases").glob("*/case.json")
            if p.parent.name != SECOND} == kept  # the sound cases were not rewritten
    assert sorted(p.name for p in (folder / "cases").iterdir()) == [
        "0001-plate.impact_x=0.2", SECOND, "0003-plate.impact_x=0.6"]
    again: list[str] = []
    assert run_sweep(sweep, folder, cluster.scheduler_address, say=again.append).computed == []
    assert not any(line.startswith("warning:") for line in again)


def test_a_second_sweep_into_a_folder_is_refused_in_one_line(cluster, tmp_path):
    sweep = write_sweep(tmp_path, stop=2.0)  # a few seconds a case: the second comes meanwhile
    folder = tmp_path / "out"
    first = command("sweep", sweep, "-o", folder, "--scheduler", cluster.scheduler_address)
    holder = lock_path(folder).with_suffix(".pid")
    start = time.monotonic()
    while not holder.exists():
        assert first.poll() is None, first.communicate()
        assert time.monotonic() - start < 60
        time.sleep(0.02)
    second = finished(command("sweep", sweep, "-o", folder, "--scheduler",
                              cluster.scheduler_address))
    assert first.poll() is None  # the first sweep still runs: it held the lock all along
    assert second.returncode == 2
    assert second.stderr == (f"impactnoise: error: {folder} is being written by another "
                             f"process (pid {first.pid}); wait for it to finish or choose "
                             f"another folder\n")
    done = finished(first)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert len(table(folder)) == 3
    assert not list(folder.rglob("*.tmp")) and not holder.exists()


def test_a_grid_too_large_is_refused_at_once(tmp_path, capsys):
    sweep = tmp_path / "large.toml"
    sweep.write_text('[sweep]\nkind = "scenario"\n[grid]\n'
                     f'"plate.impact_x" = {[round(0.1 + i * 1e-4, 4) for i in range(1000)]}\n'
                     f'"plate.impact_y" = {[round(0.1 + i * 1e-4, 4) for i in range(1000)]}\n')
    began = time.perf_counter()
    assert main(["sweep", str(sweep), "-o", str(tmp_path / "out")]) == 2
    assert time.perf_counter() - began < 1.0
    assert capsys.readouterr().err == (
        f"impactnoise: error: {sweep}: [grid] (1000 x 1000) and 0 [[case]] table(s) make "
        f"1,000,000 cases, more than a sweep runs (at most 200,000); split it into several "
        f"sweeps\n")
    assert not (tmp_path / "out").exists()


def test_a_large_grid_says_how_many_cases_at_once(tmp_path):
    """300 x 300 cases: the first line comes within a second, before every case is
    checked (a minute), the FMUs built or a cluster started."""
    sweep = tmp_path / "large.toml"
    sweep.write_text('[sweep]\nkind = "scenario"\n[grid]\n'
                     f'"plate.impact_x" = {[round(0.1 + i * 1e-3, 3) for i in range(300)]}\n'
                     f'"plate.impact_y" = {[round(0.1 + i * 1e-3, 3) for i in range(300)]}\n')

    class Heard(Exception):
        pass

    lines: list[tuple[float, str]] = []

    def say(line: str) -> None:
        lines.append((time.perf_counter() - began, line))
        raise Heard

    began = time.perf_counter()
    with pytest.raises(Heard):
        run_sweep(sweep, tmp_path / "out", say=say)
    assert lines[0][0] < 1.0, lines
    assert lines[0][1] == ("scenario sweep large: 90000 cases planned (grid 300 x 300); "
                           "checking each as a scenario")
    assert not (tmp_path / "out").exists()


def test_an_interrupted_sweep_resumes_keeping_every_finished_case(cluster, tmp_path):
    """SIGINT, then SIGKILL, of `impactnoise sweep` once a case is written: the finished
    cases are kept byte for byte by the resume, and the table is a clean run's."""
    sweep = write_sweep(tmp_path, stop=0.1)
    folder = tmp_path / "out"
    clean = tmp_path / "clean"
    done = finished(command("sweep", sweep, "-o", clean, "--workers", "1"))
    assert done.returncode == 0, done.stderr
    for sig in (signal.SIGINT, signal.SIGKILL):
        process = command("sweep", sweep, "-o", folder, "--workers", "1")
        wait_for_cases(folder, len(list(folder.glob("cases/[!.]*"))) + 1, process)
        process.send_signal(sig)
        out, err = process.communicate(timeout=120)
        if sig == signal.SIGINT:
            assert process.returncode == 130, err
            assert err.strip().splitlines() == [
                "impactnoise: interrupted; every finished case is kept: run the same command "
                "to resume"]
        else:
            assert process.returncode == -signal.SIGKILL
    cases = sorted((folder / "cases").glob("[!.]*"))
    assert len(cases) == 2  # one per signal
    before = {p.relative_to(folder): p.read_bytes() for case in cases for p in case.iterdir()}
    done = finished(command("sweep", sweep, "-o", folder, "--workers", "1"))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert {path: (folder / path).read_bytes() for path in before} == before
    assert table(folder) == table(clean)


def wait_for_cases(folder: Path, count: int, process: subprocess.Popen) -> None:
    """Until ``folder`` holds ``count`` finished cases (the sweep ``process`` running)."""
    start = time.monotonic()
    while len(list(folder.glob("cases/[!.]*"))) < count:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() - start < 120, "no case came"
        time.sleep(0.01)


def test_a_worker_killed_costs_a_rerun_and_no_message(tmp_path):
    """kill -9 of a worker of the sweep's LocalCluster: the nanny starts another, its case
    runs again, the sweep ends whole and Dask says nothing of it."""
    sweep = write_sweep(tmp_path, stop=0.5)
    folder = tmp_path / "out"
    process = command("sweep", sweep, "-o", folder, "--workers", "2")
    wait_for_cases(folder, 1, process)
    workers = [child for child in psutil.Process(process.pid).children(recursive=True)
               if "spawn_main" in " ".join(child.cmdline())]
    assert len(workers) == 2
    workers[0].kill()
    done = finished(process)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert len(table(folder)) == 3


def test_a_scheduler_killed_stops_the_sweep_in_one_line_and_it_resumes(cluster, tmp_path):
    """kill -9 of the scheduler a sweep runs on (`dask scheduler`, `dask worker`): the
    sweep ends with one line, keeping its finished cases; run again on a new scheduler,
    it keeps them byte for byte and its table is that of a sweep run whole."""
    def scheduler_and_worker() -> tuple[str, subprocess.Popen, subprocess.Popen]:
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        dask = str(Path(sys.executable).with_name("dask"))
        scheduler = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port",
                                      str(port), "--no-dashboard"], stderr=subprocess.DEVNULL)
        worker = subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--nthreads",
                                   "1", "--nworkers", "1", "--no-dashboard"], cwd=ROOT,
                                  stderr=subprocess.DEVNULL)
        return f"tcp://127.0.0.1:{port}", scheduler, worker

    sweep = write_sweep(tmp_path, stop=0.5)
    whole = run_sweep(sweep, tmp_path / "whole", cluster.scheduler_address, say=lambda _: None)
    assert len(whole.rows) == 3
    folder = tmp_path / "out"
    processes = []
    try:
        address, scheduler, worker = scheduler_and_worker()
        processes += [scheduler, worker]
        process = command("sweep", sweep, "-o", folder, "--scheduler", address)
        wait_for_cases(folder, 1, process)
        scheduler.kill()
        done = finished(process)
        assert done.returncode == 2
        assert done.stderr.count("\n") == 1 and done.stderr.startswith(
            f"impactnoise: error: lost the connection to the Dask scheduler at {address}: "), \
            done.stderr
        assert "cases are finished and kept; run the same command to resume" in done.stderr
        cases = sorted((folder / "cases").glob("[!.]*"))
        assert 1 <= len(cases) < 3
        before = {p.relative_to(folder): p.read_bytes() for case in cases
                  for p in case.iterdir()}
        address, scheduler, worker = scheduler_and_worker()
        processes += [scheduler, worker]
        done = finished(command("sweep", sweep, "-o", folder, "--scheduler", address))
        assert done.returncode == 0 and done.stderr == "", done.stderr
        assert f"3 cases, {len(cases)} done before, {3 - len(cases)} to run" in done.stdout
        assert {path: (folder / path).read_bytes() for path in before} == before
        assert table(folder) == table(tmp_path / "whole")
    finally:
        for child in reversed(processes):
            child.kill()
            child.wait(timeout=60)


def test_dask_warnings_and_logs_are_kept_from_the_user(caplog):
    """Inside ``quiet()`` (what ``connect`` runs in), distributed's UserWarnings and its
    loggers below ERROR say nothing; after it, they are as they were."""
    import logging
    import warnings

    from orchestrator.sweep.engine import quiet

    def speak() -> list[warnings.WarningMessage]:
        with warnings.catch_warnings(record=True) as heard:
            warnings.simplefilter("always")
            with quiet():
                warnings.warn("Port 8787 is already in use.", UserWarning, stacklevel=1)
                warnings.warn_explicit("a scheduler's warning", UserWarning, "scheduler.py",
                                       1, module="distributed.scheduler")
                logging.getLogger("distributed.nanny").warning("Restarting worker")
                logging.getLogger("distributed").info("Scheduler at tcp://...")
            warnings.warn("outside", UserWarning, stacklevel=1)
        return heard

    with caplog.at_level(logging.INFO):
        level = logging.getLogger("distributed.nanny").level
        heard = speak()
        assert [str(w.message) for w in heard] == ["outside"]
        assert not [r for r in caplog.records if r.name.startswith("distributed")]
        assert logging.getLogger("distributed.nanny").level == level
