"""The SphereRadiator FMU in the impact co-simulation: the sphere's acceleration noise
against the rigid sphere's closed form for the same mass and deceleration history, and
the rest of the run untouched by it."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict
from tests.physics.test_acceleration_noise import closed_form

# thrown at 1 m/s from 1 mm: contact at 1 ms, heard at the 10 m receivers by 31 ms
TABLES = {"run": {"name": "acceleration-noise", "stop_time": 0.04, "figures": False},
          "contact": {"drop_height": 1e-3, "initial_velocity": 1.0}}


@pytest.fixture(scope="module")
def runs():
    """(the run with [sphere_radiator], the same run without)."""
    return (run_scenario(scenario_from_dict({**TABLES, "sphere_radiator": {}})),
            run_scenario(scenario_from_dict(TABLES)))


def test_energy_is_the_closed_form_of_the_recorded_deceleration(runs):
    """The FMU's energy over its 513 receivers against the closed form (image in the
    baffle) of the contact force recorded at every 1 us sub-step, held linear between
    samples as the FMU takes it: the issue asks for 5 %; it is within 0.1 %."""
    result = runs[0]
    time, force = result.contact.time, result.contact["contact.contact_force"]
    touching = np.flatnonzero(force > 0.0)
    uniform = np.arange(time[touching[0] - 1], time[touching[-1] + 1], 0.25e-6)
    expected = closed_form(uniform, np.interp(uniform, time, force), image=True)
    energy = result.acoustics["sphere_radiator.energy"]
    assert energy[-1] == pytest.approx(expected, rel=1e-3)
    assert energy[-1] == pytest.approx(energy[-10], rel=1e-9)  # the sound has passed


def test_share_in_the_summary_and_the_rest_of_the_run_unchanged(runs):
    on, off = runs
    np.testing.assert_array_equal(on.contact.values, off.contact.values)
    np.testing.assert_array_equal(on.acoustics["radiator.energy"],
                                  off.acoustics["radiator.energy"])
    sphere = on.summary["acceleration_noise_energy_j"]
    assert sphere == on.acoustics["sphere_radiator.energy"][-1] > 0.0
    assert on.summary["acceleration_noise_share"] == pytest.approx(
        sphere / (sphere + on.summary["radiated_energy_j"]), rel=1e-12)
    assert "acceleration_noise_share" not in off.summary
    pressure = on.acoustics["sphere_radiator.pressure[1]"]
    assert np.max(np.abs(pressure)) > 0.0 and pressure[0] == 0.0
