"""A kept FMU instance, reset after another run, runs exactly as a fresh one: every FMU."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.cosim import instances
from orchestrator.cosim.simulate import simulate
from orchestrator.impact.fmus import ensure_fmu
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict


def scenario(drop: float, extra: dict | None = None):
    tables = {"run": {"stop_time": 0.02, "figures": False, "receivers": [1, 7]},
              "contact": {"drop_height": drop}, "radiator": {"receiver_count": 8}}
    for table, values in (extra or {}).items():
        tables.setdefault(table, {}).update(values)
    return scenario_from_dict(tables)


def records(result) -> dict[str, np.ndarray]:
    """Every recorded series of a run: the contact record, energy, power and pressures."""
    out = {"contact time": result.contact.time, "acoustic time": result.acoustics.time}
    for series in (result.contact, result.acoustics):
        out.update({name: series[name] for name in series.names})
    return out


@pytest.fixture
def controller_record(tmp_path):
    path = tmp_path / "record.npy"
    np.save(path, 20.0 * np.sin(np.arange(100)))
    return {"controller": {"mode": 0, "record_file": str(path), "period": 0.02}}


@pytest.mark.parametrize("extra", ["plain", "controller", "sphere_radiator"])
def test_a_reset_instance_runs_as_a_fresh_one(extra, controller_record):
    """SphereContact, ModalPlate and AcousticRadiator in every case, LmsController and
    SphereRadiator in theirs; the kept instances first run another drop height."""
    tables = {"plain": {}, "controller": controller_record,
              "sphere_radiator": {"sphere_radiator": {}}}[extra]
    fresh = records(run_scenario(scenario(0.001, tables)))
    with instances.keep() as kept:
        run_scenario(scenario(0.003, tables))
        loaded = kept.loaded
        reused = records(run_scenario(scenario(0.001, tables)))
        assert kept.loaded == loaded and kept.reused == loaded  # every instance reused
    assert fresh.keys() == reused.keys()
    for name in fresh:
        np.testing.assert_array_equal(reused[name], fresh[name], err_msg=name)


def test_a_reset_impact_system_fmu_runs_as_a_fresh_one():
    path = ensure_fmu("ImpactSystem")
    outputs = ["contact_force", "energy", "pressure[1]"]
    fresh = simulate(path, 0.004, 2e-4, outputs=outputs)
    with instances.keep() as kept:
        simulate(path, 0.002, 2e-4, outputs=outputs)
        reused = simulate(path, 0.004, 2e-4, outputs=outputs)
        assert kept.reused == 1
    np.testing.assert_array_equal(reused.time, fresh.time)
    assert reused.values.keys() == fresh.values.keys()
    for name in fresh.values:
        np.testing.assert_array_equal(reused.values[name], fresh.values[name], err_msg=name)


def test_a_failed_run_frees_its_instances():
    with instances.keep() as kept:
        with pytest.raises(ValueError):
            run_scenario(scenario(0.001, {"run": {"stop_time": -1.0}}))
        run_scenario(scenario(0.001))
        assert kept.reused == 0
