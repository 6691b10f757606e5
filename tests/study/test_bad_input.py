"""Bad input to the control and the study: one line naming the setting, exit status 2."""

import numpy as np
import pytest

from fmus.control.pathfile import PLATE_KEYS, PathModel
from orchestrator.cli import main

SCENARIO = """
[run]
stop_time = 0.002
figures = false
[contact]
drop_height = 0.001
initial_velocity = 0.98
[radiator]
receiver_count = 4
"""


def run_cli(tmp_path, capsys, text, *arguments):
    scenario = tmp_path / "case.toml"
    scenario.write_text(SCENARIO + text)
    status = main(["run", str(scenario), "-o", str(tmp_path / "out"), "--quiet", *arguments])
    error = capsys.readouterr().err.strip()
    return status, error


def path_file(tmp_path, receiver_count=4, **changes):
    plate = {"length_x": 0.8, "length_y": 0.7, "thickness": 0.035, "density": 1150.0,
             "youngs_modulus": 5.6e9, "poisson_ratio": 0.37, "loss_factor": 0.02,
             "thesis_literal": 0.0}
    plate.update(changes)
    model = PathModel(np.zeros((4, 10)), np.arange(1, 5), np.ones(4), 2e-4, (0.6, 0.2),
                      {k: plate[k] for k in PLATE_KEYS}, 10.0, 340.0, receiver_count)
    return model.save(tmp_path / "paths.npz")


def test_control_point_off_the_plate(tmp_path, capsys):
    status, error = run_cli(tmp_path, capsys, "[plate]\ncontrol_x = 0.95\n")
    assert status == 2 and len(error.splitlines()) == 1
    assert "control_x, control_y = (0.95, 0.2) m must lie inside the plate" in error


def test_lms_step_above_the_stability_bound(tmp_path, capsys):
    status, error = run_cli(tmp_path, capsys, f'[controller]\nmode = 1\nstep_fraction = 1.5\n'
                            f'path_file = "{path_file(tmp_path)}"\n')
    assert status == 2 and len(error.splitlines()) == 1
    assert "[controller]" in error and "step_fraction = 1.5" in error


def test_path_file_for_another_plate(tmp_path, capsys):
    other = path_file(tmp_path, loss_factor=0.05)
    status, error = run_cli(tmp_path, capsys, f'[controller]\nmode = 1\npath_file = "{other}"\n')
    assert status == 2 and len(error.splitlines()) == 1
    assert "loss_factor = 0.05 in the path file, 0.02 in this system" in error


def test_path_file_for_another_receiver_layout(tmp_path, capsys):
    other = path_file(tmp_path, receiver_count=513)
    status, error = run_cli(tmp_path, capsys, f'[controller]\nmode = 1\npath_file = "{other}"\n')
    assert status == 2 and len(error.splitlines()) == 1
    assert "receiver_count = 513 in the path file, 4 in this system" in error


@pytest.mark.parametrize("content", [b"not numpy at all", b"PK\x03\x04truncated"])
def test_path_file_that_is_not_an_npz(tmp_path, capsys, content):
    broken = tmp_path / "broken.npz"
    broken.write_bytes(content)
    status, error = run_cli(tmp_path, capsys, f'[controller]\nmode = 1\npath_file = "{broken}"\n')
    assert status == 2 and len(error.splitlines()) == 1
    assert "path_file" in error and "not a readable .npz file" in error


def test_path_file_of_the_wrong_shape(tmp_path, capsys):
    broken = tmp_path / "broken.npz"
    good = dict(np.load(path_file(tmp_path)))
    good["path"] = np.zeros(10)  # one-dimensional
    np.savez(broken, **good)
    status, error = run_cli(tmp_path, capsys, f'[controller]\nmode = 1\npath_file = "{broken}"\n')
    assert status == 2 and len(error.splitlines()) == 1
    assert "path has shape (10,)" in error and "expected (R, L)" in error


def test_unknown_study(capsys):
    assert main(["study", "nope"]) == 2
    error = capsys.readouterr().err.strip()
    assert error == "impactnoise: error: unknown study 'nope'; available: thesis"


@pytest.mark.parametrize("jobs", ["0", "-1"])
def test_study_jobs_must_be_positive(capsys, jobs):
    assert main(["study", "thesis", "--jobs", jobs]) == 2
    assert "--jobs" in capsys.readouterr().err


def test_exported_ssp_carries_the_controller(tmp_path, capsys):
    """The controller in the exported system: its connections and String bindings."""
    from orchestrator.cosim.ssp import read_system

    scenario = tmp_path / "controlled.toml"
    scenario.write_text(SCENARIO + f'[controller]\nmode = 1\npath_file = "{path_file(tmp_path)}"\n')
    assert main(["export-ssp", str(scenario), str(tmp_path / "controlled.ssp")]) == 0
    system = read_system(tmp_path / "controlled.ssp", tmp_path / "extracted")
    controller = system.component("controller")
    assert controller.parameters["path_file"] == str(tmp_path / "paths.npz")
    assert controller.parameters["mode"] == 1
    links = {(c.start_component, c.start_variable, c.end_component, c.end_variable)
             for c in system.connections}
    assert ("controller", "active_force", "plate", "active_force") in links
    assert ("contact", "impact_count", "controller", "impact_count") in links
    assert {r for r in range(1, 5)
            if ("radiator", f"pressure[{r}]", "controller", f"pressure[{r}]") in links} == \
        {1, 2, 3, 4}
