"""Fixed-step master: convergence orders, libcosim agreement, failures mid-run."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import scipy.io

from orchestrator.cosim.algorithms import FixedStepAlgorithm, SystemInstance
from orchestrator.cosim.errors import SimulationError
from orchestrator.cosim.interop import run_in_libcosim
from orchestrator.cosim.observers import CsvObserver, MatObserver, MemoryObserver
from orchestrator.cosim.ssp import Component, System, write_ssp

STEPS = (4e-3, 2e-3, 1e-3)


def _global_error(system, msd_exact, h, scheme):
    memory = MemoryObserver(["mass.x"])
    FixedStepAlgorithm(h, scheme).run(system, 3.0, [memory])
    assert memory.time[-1] == 3.0
    return np.max(np.abs(memory["mass.x"] - msd_exact(memory.time)))


@pytest.mark.parametrize("scheme", ["jacobi", "gauss-seidel"])
def test_convergence_order(msd_system, msd_exact, scheme):
    """Both schemes are first order in this force/displacement split.

    The mass integrates exactly for a force held over the step, so the coupling
    error dominates: Gauss-Seidel holds F(x_n) over [t_n, t_n+1] (a zero-order hold,
    O(h)); Jacobi holds F(x_n-1), one more step of delay (O(h), about 3x larger).
    """
    errors = np.array([_global_error(msd_system, msd_exact, h, scheme) for h in STEPS])
    orders = np.log2(errors[:-1] / errors[1:])
    print(f"{scheme}: errors {errors}, observed orders {orders}")
    assert np.all((orders > 0.9) & (orders < 1.1))  # measured 1.005 to 1.032


def test_gauss_seidel_beats_jacobi(msd_system, msd_exact):
    """The held force lags by h / 2 under Gauss-Seidel and by 3 h / 2 under Jacobi: three
    times the error as h -> 0 (measured 3.045 at 2 ms)."""
    jacobi = _global_error(msd_system, msd_exact, 2e-3, "jacobi")
    gauss_seidel = _global_error(msd_system, msd_exact, 2e-3, "gauss-seidel")
    assert jacobi / gauss_seidel == pytest.approx(3.0, abs=0.15)  # measured 3.045


def test_libcosim_runs_our_ssp_and_agrees(msd_system, tmp_path):
    path = write_ssp(msd_system, tmp_path / "msd.ssp")
    n_steps, h = 500, msd_system.base_step_size
    names = ["mass.x", "mass.v"]
    theirs = run_in_libcosim(path, n_steps * h, h, names)
    memory = MemoryObserver(names)
    FixedStepAlgorithm(scheme="jacobi").run(msd_system, n_steps * h, [memory])
    ours_ns = {round(t * 1e9): row for row, t in enumerate(memory.time)}
    for name in names:
        t_theirs, values = theirs[name]
        assert len(t_theirs) == n_steps  # libcosim leaves out the final instant
        rows = [ours_ns[round(t * 1e9)] for t in t_theirs]
        np.testing.assert_allclose(memory[name][rows], values, rtol=0.0, atol=1.5e-15)  # 4.4e-16


@pytest.fixture
def faulty_system(fmus):
    return System(
        name="faulty",
        components=[Component("bad", fmus["Faulty"], {"fail_time": 0.25})],
        base_step_size=0.01,
    )


def test_failure_mid_run_names_component_call_time_and_keeps_results(faulty_system, tmp_path):
    csv_path, mat_path = tmp_path / "out.csv", tmp_path / "out.mat"
    observers = [CsvObserver(csv_path, ["bad.y", "bad.steps"]), MatObserver(mat_path, ["bad.y"])]
    instance = SystemInstance(faulty_system)
    with pytest.raises(SimulationError) as info:
        FixedStepAlgorithm().run(instance, 1.0, observers)
    err = info.value
    assert (err.component, err.call) == ("bad", "fmi2DoStep")
    assert err.time == pytest.approx(0.25)
    assert str(err).startswith("bad: fmi2DoStep returned fmi2Error at t=0.25")
    assert "deliberate failure" in str(err)
    assert all(s._component is None for s in instance.slaves.values())

    with csv_path.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time", "bad.y", "bad.steps"]
    times = [float(r[0]) for r in rows[1:]]
    assert times[-1] == pytest.approx(0.25) and len(times) == 26
    assert float(rows[-1][2]) == 25.0
    data = scipy.io.loadmat(mat_path)["data_2"]
    assert data[0, -1] == pytest.approx(0.25)


def test_step_size_hint_decimates(faulty_system):
    faulty_system.components[0].parameters = {}
    faulty_system.components[0].step_size_hint = 0.05
    memory = MemoryObserver(["bad.y", "bad.steps"])
    FixedStepAlgorithm().run(faulty_system, 1.0, [memory])
    assert memory["bad.steps"][-1] == 20
    assert memory["bad.y"][-1] == pytest.approx(1.0)
