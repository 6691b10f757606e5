"""The LMS controller FMU in the loop of the impact co-simulation, over periodic impacts."""

import json

import numpy as np

from orchestrator.cosim.observers import MemoryObserver
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.study import paths

PERIOD = 0.03  # s, 150 samples


def test_lms_in_the_loop_quietens_each_period(tmp_path):
    """Periodic impacts on a damped plate (the sound dies within a period); the controller
    adapts once a period, aligned with each impact. Each period's error energy, as the
    controller measures it and as the radiator integrates it, falls."""
    tables = {
        "run": {"stop_time": 6 * PERIOD, "figures": False},
        "contact": {"drop_height": 0.001, "initial_velocity": 0.98, "drop_period": PERIOD},
        "plate": {"control_x": 0.455, "control_y": 0.585, "loss_factor": 0.5},
        "radiator": {"receiver_count": 16, "receiver_radius": 2.0},
    }
    plain = scenario_from_dict(tables)
    secondary = paths.radiate(plain, paths.secondary_history(plain, PERIOD), nodes=None)
    path_file = paths.path_model(plain, secondary).save(tmp_path / "paths.npz")
    tables["controller"] = {"mode": 1, "path_file": str(path_file), "period": PERIOD,
                            "align_to_impact": True, "first_sample": 2, "step_fraction": 0.25}
    observer = MemoryObserver(["controller.period_energy", "controller.iteration",
                               "radiator.energy", "contact.impact_count"], 2e-4)
    tables["run"]["figures"] = True
    result = run_scenario(scenario_from_dict(tables), tmp_path / "run", observers=[observer])
    assert observer["contact.impact_count"][-1] == 6
    iteration = observer["controller.iteration"]
    assert iteration[-1] == 5  # one update at the end of each complete record
    ends = np.flatnonzero(np.diff(iteration) > 0) + 1  # the first sample after each update
    controller_energy = observer["controller.period_energy"][ends]
    assert np.all(np.diff(controller_energy) < 0)
    # the radiator's energy per drop period (the contact recomputed each time)
    boundaries = np.searchsorted(observer.time, np.arange(1, 7) * PERIOD - 1e-9)
    radiated = np.diff(np.concatenate([[0.0], observer["radiator.energy"][boundaries]]))
    assert np.all(np.diff(radiated[1:]) < 0)
    assert radiated[-1] < 0.85 * radiated[0]  # measured 0.790 (-1.0 dB) after five updates
    # what the run records of it: per update, the controller's and the radiator's energies
    learned = json.loads((tmp_path / "run" / "summary.json").read_text())["controller"]
    assert learned == result.summary["controller"] and learned["updates"] == 5
    np.testing.assert_array_equal(learned["period_energy_j"], controller_energy)
    np.testing.assert_allclose(learned["radiated_energy_j"][1:], radiated[1:-1], rtol=0.05)
    np.testing.assert_allclose(learned["reduction_db_re_first_period"],
                               10.0 * np.log10(np.array(learned["radiated_energy_j"])
                                               / learned["radiated_energy_j"][0]))
    assert learned["update_time_s"] == observer.time[ends].tolist()
    force = learned["force_energy_n2_s"]
    assert force[0] == 0.0 and all(f > 0.0 for f in force[1:])  # nothing learned before
    header = (tmp_path / "run" / "acoustics.csv").read_text().splitlines()[0]
    assert "controller.active_force" in header and "controller.period_energy" in header
    assert (tmp_path / "run" / "controller.png").read_bytes()[:4] == b"\x89PNG"
