"""The study's workers chosen from the machine: cores, and memory for the main process
and each worker."""

from __future__ import annotations

import pytest

from orchestrator.study.workers import GB, MEMORY, choose


def test_as_many_workers_as_cores_when_the_memory_allows():
    main, worker = MEMORY["full"]
    chosen = choose("full", cores=2, available=main + 2 * worker + 1)
    assert chosen.count == 2
    assert chosen.expected == pytest.approx(main + 2 * worker)


def test_fewer_workers_where_the_memory_is_short():
    main, worker = MEMORY["full"]
    assert choose("full", cores=8, available=main + 1.5 * worker).count == 1
    assert choose("full", cores=8, available=main + 3.5 * worker).count == 3


def test_a_machine_too_small_for_one_worker_is_told_in_one_line():
    main, worker = MEMORY["full"]
    with pytest.raises(ValueError, match=r"needs about 7\.7 GB .*; 6\.0 GB is available"):
        choose("full", cores=2, available=6 * GB)
    assert main + worker == pytest.approx(7.7 * GB)


def test_workers_asked_for_are_given_with_the_memory_they_need():
    chosen = choose("quick", asked=3, cores=1, available=0.1 * GB)
    assert chosen.count == 3 and chosen.expected > chosen.available
    assert "3 workers, about 0.9 GB of memory expected (0.1 GB available)" == chosen.line()
