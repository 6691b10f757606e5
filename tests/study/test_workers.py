"""The study's workers chosen from the machine: cores, and memory for the main process
and each worker in each stage."""

from __future__ import annotations

import pytest

from orchestrator.study.workers import GB, MEMORY, choose


def test_as_many_workers_as_cores_when_the_memory_allows():
    memory = MEMORY["full"]
    chosen = choose("full", cores=2, available=memory.expected(2) + 1)
    assert chosen.count == 2
    assert chosen.expected == pytest.approx(memory.expected(2))


def test_fewer_workers_where_the_memory_is_short():
    memory = MEMORY["full"]
    assert choose("full", cores=8, available=memory.expected(2) - 1).count == 1
    assert choose("full", cores=8, available=memory.expected(3) + 1).count == 3


def test_the_expected_memory_is_the_larger_stage():
    memory = MEMORY["full"]
    for n in (1, 8):
        runs, cases = (memory.main_runs + n * memory.run_worker,
                       memory.main_cases + n * memory.case_worker)
        assert memory.expected(n) == pytest.approx(max(runs, cases))
    bigger_runs = type(memory)(3 * GB, 1 * GB, 0.1 * GB, 0.1 * GB)
    assert bigger_runs.expected(2) == pytest.approx(5 * GB)


def test_a_machine_too_small_for_one_worker_is_told_in_one_line():
    assert MEMORY["full"].expected(1) == pytest.approx(1.2 * GB)
    with pytest.raises(ValueError, match=r"needs about 1\.2 GB .*; 1\.0 GB is available"):
        choose("full", cores=2, available=1 * GB)


def test_workers_asked_for_are_given_with_the_memory_they_need():
    chosen = choose("quick", asked=3, cores=1, available=0.1 * GB)
    assert chosen.count == 3 and chosen.expected > chosen.available
    assert "3 workers, about 0.9 GB of memory expected (0.1 GB available)" == chosen.line()
