"""Observers: CSV and MAT results read back equal to the in-memory samples."""

from __future__ import annotations

import csv

import DyMat
import numpy as np
import pytest
import scipy.io

from orchestrator.cosim.algorithms import FixedStepAlgorithm
from orchestrator.cosim.observers import CsvObserver, MatObserver, MemoryObserver
from orchestrator.cosim.slave import Handle

VARIABLES = ["mass.x", "mass.v", "spring.F", "mass.m", "spring.k"]


@pytest.fixture
def results(msd_system, tmp_path):
    memory = MemoryObserver(VARIABLES)
    csv_obs = CsvObserver(tmp_path / "out.csv", VARIABLES)
    mat_obs = MatObserver(tmp_path / "out.mat", VARIABLES)
    FixedStepAlgorithm().run(msd_system, 0.5, [memory, csv_obs, mat_obs])
    return memory, csv_obs.path, mat_obs.path


def test_csv_reads_back_exactly(results):
    memory, path, _ = results
    with path.open() as f:
        assert f.readline() == '"time","mass.x","mass.v","spring.F","mass.m","spring.k"\n'
        rows = np.array([[float(v) for v in r] for r in csv.reader(f)])
    np.testing.assert_array_equal(rows[:, 0], memory.time)
    np.testing.assert_array_equal(rows[:, 1:], memory.values)


def test_mat_reads_back_with_scipy(results):
    memory, _, path = results
    mat = scipy.io.loadmat(path, chars_as_strings=False)
    names = ["".join(col).rstrip() for col in mat["name"].T]
    assert names == ["Time", *VARIABLES]
    assert ["".join(r).rstrip() for r in mat["Aclass"]] == ["Atrajectory", "1.1", "", "binTrans"]
    info = mat["dataInfo"]
    for column, name in enumerate(VARIABLES):
        block, row = info[0, column + 1], info[1, column + 1] - 1
        data = mat[f"data_{block}"][row]
        expected = memory[name] if block == 2 else memory[name][[0, -1]]
        np.testing.assert_array_equal(data, expected)
    np.testing.assert_array_equal(mat["data_2"][0], memory.time)
    assert info[0].tolist() == [0, 2, 2, 2, 1, 1]


def test_mat_reads_back_with_dymat(results):
    memory, _, path = results
    result = DyMat.DyMatFile(str(path))
    for name in ["mass.x", "mass.v", "spring.F"]:
        np.testing.assert_array_equal(result.data(name), memory[name])
    np.testing.assert_array_equal(result.abscissa(2, valuesOnly=True), memory.time)
    assert result.data("spring.k")[0] == 10.0
    assert result.description("mass.x") == "position [m]"


def test_interval_sampling(msd_system):
    every, sparse = MemoryObserver(["mass.x"]), MemoryObserver(["mass.x"], interval=0.01)
    FixedStepAlgorithm().run(msd_system, 0.1, [every, sparse])
    np.testing.assert_allclose(sparse.time, np.linspace(0.0, 0.1, 11), atol=1e-12)
    np.testing.assert_array_equal(sparse["mass.x"], every["mass.x"][::10])


def test_the_stop_time_is_always_sampled(msd_system):
    """An interval longer than the run still records the final state."""
    memory = MemoryObserver(["mass.x"], interval=1.0)
    FixedStepAlgorithm(step_size=1e-3).run(msd_system, 0.0105, [memory])
    assert list(memory.time) == pytest.approx([0.0, 0.0105])


def test_observers_of_the_same_variables_read_them_once_a_sample(msd_system, monkeypatch):
    """Three observers of the same variables (not the exchange's) cost the slaves the
    reads of one, and record the same samples."""
    reads = []
    original = Handle.read
    monkeypatch.setattr(Handle, "read", lambda self: (reads.append(self.names),
                                                      original(self))[1])

    def run(count: int) -> list[MemoryObserver]:
        reads.clear()
        observers = [MemoryObserver(["mass.m", "spring.k", "mass.F"], interval=0.01)
                     for _ in range(count)]
        FixedStepAlgorithm().run(msd_system, 0.1, observers)
        return observers

    one = run(1)
    alone = len(reads)
    three = run(3)
    assert alone >= len(one[0].time) and len(reads) == alone
    for observer in three:
        np.testing.assert_array_equal(observer.values, one[0].values)
