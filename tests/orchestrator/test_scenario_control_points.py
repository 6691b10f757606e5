"""Scenarios with several control points: [plate] control_count and control_x_k,
control_y_k, copied to the controller, wired force by force, refused when they cannot act."""

from __future__ import annotations

import tomllib

import pytest

from orchestrator.cli import main
from orchestrator.cosim.ssp import read_system
from orchestrator.impact.scenario import ScenarioError, scenario_from_dict
from orchestrator.impact.system import impact_system

BASE = {"run": {"stop_time": 0.01, "figures": False}, "radiator": {"receiver_count": 4}}
PAIR = {"control_count": 2, "control_x": 0.3, "control_y": 0.15, "control_x_2": 0.6,
        "control_y_2": 0.6}


def scenario(plate: dict, controller: dict | None = None):
    given = {**BASE, "plate": plate}
    if controller is not None:
        given["controller"] = controller
    return scenario_from_dict(given)


def test_control_points_reach_the_controller_and_replay_as_given():
    loaded = scenario(PAIR, {})
    for key, value in PAIR.items():
        assert loaded.parameters["controller"][key] == value
    again = scenario_from_dict(tomllib.loads(loaded.resolved()))
    assert again.parameters == loaded.parameters
    one = scenario({})
    assert "control_x_2" not in tomllib.loads(one.resolved())["plate"]  # acts on nothing
    assert one.parameters["plate"]["control_count"] == 1


def test_controller_force_k_drives_plate_force_k(tmp_path):
    links = {(c.start_component, c.start_variable, c.end_component, c.end_variable)
             for c in impact_system(scenario(PAIR, {})).connections}
    assert {("controller", f, "plate", f) for f in ("active_force", "active_force_2")} <= links
    assert not any(c[1] == "active_force_3" for c in links)
    single = {(c.start_variable, c.end_variable)
              for c in impact_system(scenario({}, {})).connections
              if c.start_component == "controller"}
    assert single == {("active_force", "active_force")}
    file = tmp_path / "pair.toml"
    file.write_text(scenario(PAIR, {}).resolved())
    assert main(["export-ssp", str(file), str(tmp_path / "pair.ssp")]) == 0
    exported = read_system(tmp_path / "pair.ssp", tmp_path / "extracted")
    assert ("controller", "active_force_2", "plate", "active_force_2") in {
        (c.start_component, c.start_variable, c.end_component, c.end_variable)
        for c in exported.connections}
    assert exported.component("plate").parameters["control_count"] == 2
    assert exported.component("controller").parameters["control_y_2"] == 0.6


@pytest.mark.parametrize("plate, controller, words", [
    ({"control_count": 4}, None, "[plate] control_count = 4 is outside the allowed range [1, 3]"),
    ({"control_count": 0}, None, "[plate] control_count = 0 is outside the allowed range [1, 3]"),
    ({"control_x_2": 0.5}, None, "[plate] control_x_2 given, but control_count = 1 uses "
                                 "control points 1 to 1 only; set control_count = 2"),
    ({"control_count": 2, "control_y_3": 0.5}, None, "[plate] control_y_3 given, but "
                                                     "control_count = 2"),
    ({**PAIR, "control_x_2": 0.9}, None, "[plate] parameters control_x_2, control_y_2 = (0.9, "
                                         "0.6) m must lie inside the plate (0, 0.8) x (0, 0.7)"),
    (PAIR, {"control_x_2": 0.6}, "[controller] control_x_2 is set from [plate] control_x_2"),
    (PAIR, {"control_count": 2}, "[controller] control_count is set from [plate] "
                                 "control_count"),
])
def test_control_points_that_cannot_act_are_refused_naming_them(plate, controller, words):
    with pytest.raises(ScenarioError) as info:
        scenario(plate, controller)
    assert words in str(info.value)
