"""The sweep engine on a Dask LocalCluster (2 worker processes): a lost worker loses no
case, a resumed sweep recomputes nothing done, a failing case is reported and the
others finish. Each copies the shared basis of the session's 5 x 5 placement sweep."""

from __future__ import annotations

import dataclasses
import functools
import json
import shutil

import pyarrow.parquet as pq
import pytest
from threadpoolctl import threadpool_info

from orchestrator.sweep.config import load_sweep
from orchestrator.sweep.driver import sweep_plan
from orchestrator.sweep.engine import connect, run_cases

from . import faults


@pytest.fixture(scope="module")
def client():
    with connect(None, 2) as client:
        yield client


@pytest.fixture
def fresh(placement_sweep, tmp_path):
    """(plan, new folder holding the finished sweep's basis, its rows by case)."""
    sweep, out, _ = placement_sweep
    folder = tmp_path / "sweep"
    folder.mkdir()
    shutil.copy(out / "sweep.json", folder)
    shutil.copytree(out / "shared", folder / "shared")
    rows = {row.pop("case"): row for row in pq.read_table(out / "results.parquet").to_pylist()}
    return sweep_plan(load_sweep(sweep)), folder, rows


def test_workers_run_blas_on_one_thread(client):
    pools = client.run(threadpool_info)
    assert len(pools) == 2
    for info in pools.values():
        assert [pool["num_threads"] for pool in info if pool["user_api"] == "blas"] == [1] * len(
            [pool for pool in info if pool["user_api"] == "blas"])


def _held(size: int, seed: int):
    import numpy as np

    return np.random.default_rng(seed).standard_normal(size)


def _digest(*arrays) -> str:
    import hashlib

    return hashlib.sha256(b"".join(a.tobytes() for a in arrays)).hexdigest()


def test_a_worker_past_its_memory_limit_spills_what_it_holds_and_answers_the_same():

    size = 12_500_000  # 100 MB each, 300 MB held: past 60 % of a 0.3 GB limit
    with connect(None, 1, memory=0.3) as small:
        held = [small.submit(_held, size, seed) for seed in range(3)]
        digest = small.submit(_digest, *held).result()
        spilled = small.run(lambda dask_worker: len(dask_worker.data.slow))
        limits = small.run(lambda dask_worker: (
            dask_worker.memory_manager.memory_limit,
            dask_worker.memory_manager.memory_target_fraction,
            dask_worker.memory_manager.memory_spill_fraction,
            dask_worker.memory_manager.memory_pause_fraction))
    assert list(limits.values()) == [(300_000_000, 0.5, 0.6, False)]  # never paused
    assert list(spilled.values())[0] >= 1  # on the worker's disk
    assert digest == _digest(*(_held(size, seed) for seed in range(3)))  # read back whole


def test_worker_killed_mid_sweep_loses_no_case(client, fresh, tmp_path):
    plan, folder, expected = fresh
    victim = "impact-2-grid-002-002"
    marker = tmp_path / "killed"
    before = set(client.run(lambda: __import__("os").getpid()).values())
    killer = functools.partial(faults.killing, marker, plan.cases[victim], plan.evaluate)
    outcome = run_cases(client, folder, dataclasses.replace(plan, evaluate=killer),
                        say=lambda _: None)
    assert int(marker.read_text()) in before  # a worker died running the victim
    assert not outcome.failed
    assert outcome.rows == expected  # every case, the same numbers


def test_resumed_sweep_recomputes_nothing_done(client, fresh):
    plan, folder, expected = fresh
    finished: list[str] = []

    def interrupt(case: str) -> None:
        finished.append(case)
        if len(finished) == 30:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_cases(client, folder, plan, say=lambda _: None, on_done=interrupt)
    on_disk = {p.parent.name: p.stat().st_mtime_ns for p in folder.glob("cases/[!.]*/case.json")}
    assert set(on_disk) == set(finished)
    assert pq.read_table(folder / "results.parquet").num_rows == 30  # the table kept them
    undone = next(case for case in plan.cases if case not in on_disk)
    half = folder / "cases" / f".{undone}.tmp"
    half.mkdir()  # a case interrupted while its folder was being written
    (half / "case.json").write_text("{")
    outcome = run_cases(client, folder, plan, say=lambda _: None)
    assert set(outcome.computed) == set(plan.cases) - set(on_disk)
    assert {p.parent.name: p.stat().st_mtime_ns for p in folder.glob("cases/[!.]*/case.json")
            if p.parent.name in on_disk} == on_disk
    assert not half.exists() and outcome.rows == expected
    again = run_cases(client, folder, plan, say=lambda _: None)
    assert again.computed == [] and again.rows == expected


def test_case_that_raises_is_reported_and_the_others_finish(client, fresh):
    plan, folder, expected = fresh
    bad = "impact-3-control-2"
    lines: list[str] = []
    faulty = functools.partial(faults.raising, plan.cases[bad], plan.evaluate)
    outcome = run_cases(client, folder, dataclasses.replace(plan, evaluate=faulty),
                        say=lines.append)
    assert outcome.failed == {bad: "RuntimeError: a deliberate fault in this case"}
    assert any(bad in line and "FAILED: RuntimeError: a deliberate fault" in line
               for line in lines)
    assert json.loads((folder / "failures.json").read_text()) == outcome.failed
    assert outcome.rows == {k: v for k, v in expected.items() if k != bad}
    resumed = run_cases(client, folder, plan, say=lambda _: None)
    assert resumed.computed == [bad] and resumed.rows == expected
    assert not (folder / "failures.json").exists()


def test_scenario_sweep_runs_each_case_into_its_folder(client, tmp_path):
    """A grid of two drop heights: each case's run folder and summary; the higher drop
    strikes harder (Hertz: peak force ~ v^1.2)."""
    sweep = tmp_path / "drops.toml"
    sweep.write_text('[sweep]\nkind = "scenario"\nformat = "csv"\n'
                     '[scenario]\nbase = "base.toml"\n'
                     '[grid]\n"contact.drop_height" = [0.001, 0.004]\n')
    (tmp_path / "base.toml").write_text(
        '[run]\nname = "drop"\nstop_time = 0.03\nfigures = false\n'
        '[radiator]\nreceiver_count = 4\n')
    plan = sweep_plan(load_sweep(sweep))
    outcome = run_cases(client, tmp_path / "out", plan, "csv", say=lambda _: None)
    low, high = (outcome.rows[case] for case in ("0001-contact.drop_height=0.001",
                                                 "0002-contact.drop_height=0.004"))
    assert (low["contact.drop_height"], high["contact.drop_height"]) == (0.001, 0.004)
    assert high["peak_contact_force_n"] > 1.5 * low["peak_contact_force_n"]
    for case, row in outcome.rows.items():
        summary = json.loads((tmp_path / "out" / "cases" / case / "summary.json").read_text())
        assert summary["peak_contact_force_n"] == row["peak_contact_force_n"]
        assert (tmp_path / "out" / "cases" / case / "contact.csv").stat().st_size > 0
    assert (tmp_path / "out" / "results.csv").read_text().count("\n") == 3
    lines = plan.finish(tmp_path / "out", outcome.rows)
    figure = tmp_path / "out" / "results.png"
    assert lines == [f"figure           {figure} (lines against contact.drop_height)"]
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sweep_over_two_keys_draws_maps_and_over_none_points(tmp_path):
    from orchestrator.sweep.scenarios import results_figure

    rows = {f"{h}-{y}": {"contact.drop_height": h, "plate.impact_y": y, "run.figures": False,
                         "peak_contact_force_n": 1e4 * h + y, "radiated_energy_db_re_1pj": 80.0}
            for h in (0.01, 0.02, 0.05) for y in (0.2, 0.35)}
    swept = ["contact.drop_height", "plate.impact_y", "run.figures"]
    assert results_figure(tmp_path, rows, swept) == [
        f"figure           {tmp_path / 'results.png'} (maps against contact.drop_height and "
        f"plate.impact_y)"]
    assert (tmp_path / "results.png").read_bytes()[:4] == b"\x89PNG"
    one = {"0.01-0.2": rows["0.01-0.2"]}
    assert results_figure(tmp_path, one, swept)[0].endswith("(points by case)")
    assert results_figure(tmp_path, {"a": {"run.figures": True}}, swept) == []  # no result
    listed = {f"r{n}": {"run.receivers": [1] * n, "peak_contact_force_n": float(n)}
              for n in (1, 2)}  # a swept list, and a text beside a number: by case
    assert results_figure(tmp_path, listed, ["run.receivers"])[0].endswith("(points by case)")
    mixed = {f"{h}-{m}": {"contact.drop_height": h, "plate.material": m,
                          "peak_contact_force_n": h} for h in (0.01, 0.02) for m in "ab"}
    assert results_figure(tmp_path, mixed, ["contact.drop_height", "plate.material"])[0] \
        .endswith("(points by case)")


def test_case_folders_are_named_by_their_values():
    from orchestrator.sweep.scenarios import case_name

    assert case_name(3, {"contact.drop_height": 0.05, "run.figures": False}) == (
        "0003-contact.drop_height=0.05-run.figures=False")
    assert case_name(12, {"run.name": "a b/c"}) == "0012-run.name=a_b_c"
    for number in (1, 12345):
        assert len(case_name(number, {"plate.impact_x": 0.123456789} | {
            f"t.k{i}": 1.0 for i in range(40)})) == 96


def test_cli_resumes_on_a_given_scheduler_and_refuses_another_sweep(client, fresh, tmp_path,
                                                                    placement_sweep):
    from .conftest import impactnoise

    sweep, _, _ = placement_sweep
    _, folder, expected = fresh
    done = impactnoise("sweep", sweep, "-o", folder, "--scheduler", client.scheduler.address)
    assert done.returncode == 0, done.stderr
    assert f"{len(expected)} cases, 0 done before, {len(expected)} to run on 2 workers" \
        in done.stdout
    table = {row.pop("case"): row for row in pq.read_table(folder / "results.parquet").to_pylist()}
    assert table == expected
    other = tmp_path / "other.toml"
    other.write_text(sweep.read_text().replace("grid = [5, 5]", "grid = [4, 4]"))
    refused = impactnoise("sweep", other, "-o", folder)
    assert refused.returncode == 2
    assert refused.stderr == (f"impactnoise: error: {folder} holds another sweep "
                              f"({folder / 'sweep.json'} differs); resume it with the same "
                              f"sweep file, or give another output folder\n")
