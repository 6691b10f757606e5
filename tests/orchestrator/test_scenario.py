"""Scenario files: every error names the file, the table, the key, the value and what is
allowed; a scenario with events, input files and stop conditions replays as written."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.impact.scenario import ScenarioError, load_scenario, scenario_from_dict
from orchestrator.impact.system import impact_system, scenario_manipulators

FORCE = '"time","plate.active_force"\n0.0,0.0\n0.01,5.0\n'
SHIPPED = sorted(path for path in (Path(__file__).parents[2] / "scenarios").glob("*.toml")
                 if "sweep" not in tomllib.loads(path.read_text()))  # sweeps: tests/sweep


def write(folder: Path, text: str, name: str = "scenario.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def refused(path: Path) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    return str(info.value)


# (what the file says, the words its error must hold); {csv} is a CSV file's path
ERRORS = {
    "unknown key": ("[contact]\ndrop_hieght = 0.05\n",
                    ["[contact] unknown parameter 'drop_hieght'", "allowed:", "'drop_height'"]),
    "unknown event key": ("[[event]]\ntime = 0.1\nplat.active_force = 1.0\n",
                          ["[[event]] 1: unknown key(s) ['plat']",
                           "allowed: ['time', 'contact', 'plate', 'radiator']"]),
    "unknown stop key": ("[stop]\nbounces = 3\n",
                         ["[stop] unknown key 'bounces'",
                          "['impacts', 'power_level', 'sphere_energy_level']"]),
    "unknown table": ("[sphere]\nradius = 0.02\n", ["unknown table(s) ['sphere']", "'event'"]),
    "wrong type": ('[plate]\nthickness = "thin"\n',
                   ["[plate] thickness = 'thin' must be a number in (0, inf)"]),
    "wrong event type": ('[[event]]\ntime = 0.1\nplate.active_force = "big"\n',
                         ["[[event]] 1: plate.active_force = 'big' must be a number in "
                          "(-inf, inf)"]),
    "wrong run type": ("[run]\nfigures = 1\n", ["[run] figures = 1 must be true or false"]),
    "events not tables": ("event = 3\n", ["event = 3 must be [[event]] tables"]),
    "out of range": ("[stop]\nimpacts = 0\n",
                     ["[stop] impacts = 0 is outside the allowed range [1, inf]"]),
    "event out of range": ("[[event]]\ntime = 0.1\ncontact.drop_height = -0.01\n",
                           ["[[event]] 1: contact.drop_height = -0.01 is outside the allowed "
                            "range [0, inf]"]),
    "fixed parameter": ("[[event]]\ntime = 0.1\ncontact.sphere_radius = 0.03\n",
                        ["[[event]] 1: contact.sphere_radius is a fixed parameter: it cannot "
                         "change during a run", "settable:", "'drop_height'", "'release'"]),
    "algorithm's input": ("[[event]]\ntime = 0.1\nplate.prediction_step = 1e-5\n",
                          ["plate.prediction_step is set by the impact algorithm"]),
    "missing file": ('[[input]]\nfile = "nowhere.csv"\n',
                     ["[[input]] 1: file = 'nowhere.csv': no such file"]),
    "malformed TOML": ("[run]\nstop_time = = 1.0\n", ["not valid TOML", "(at line 2, column"]),
    "event after the run": ("[run]\nstop_time = 0.5\n[[event]]\ntime = 0.5\n"
                            "plate.active_force = 1.0\n",
                            ["[[event]] 1: time = 0.5 s is outside the run: allowed 0 < time < "
                             "[run] stop_time = 0.5 s"]),
    "event without a time": ("[[event]]\nplate.active_force = 1.0\n",
                             ["[[event]] 1: time = None must be a number of seconds, 0 < time "
                              "< [run] stop_time = 1.0 s"]),
    "event at the start": ("[[event]]\ntime = 0\nplate.active_force = 1.0\n",
                           ["[[event]] 1: time = 0 s is outside the run"]),
    "event off the grid": ("[[event]]\ntime = 0.0021\nplate.active_force = 1.0\n",
                           ["[[event]] 1: time = 0.0021 s is off the macro grid",
                            "[run] macro_step = 0.0002 s", "(nearest: 0.002 s and 0.0022 s)"]),
    "CSV column": ('[[input]]\nfile = "{csv}"\n',
                   ["[[input]] 1: file = '{csv}': column 'plate.activ_force' is not an input "
                    "of the scenario's components", "allowed:", "'plate.active_force'"]),
    "CSV value": ('[[input]]\nfile = "{csv}"\n',
                  ["[[input]] 1: file = '{csv}': line 3, column 'plate.active_force': 'lots' "
                   "is not a finite number"]),
    "CSV twice": ('[[input]]\nfile = "{csv}"\n[[input]]\nfile = "{csv}"\n',
                  ["[[input]] 2: file = '{csv}': column 'plate.active_force' is already "
                   "replayed from [[input]] 1"]),
    "CSV and event": ('[[input]]\nfile = "{csv}"\n[[event]]\ntime = 0.1\n'
                      'plate.active_force = 1.0\n',
                      ["[[event]] 1: plate.active_force is replayed from [[input]] 1"]),
    "interpolation": ('[[input]]\nfile = "{csv}"\ninterpolation = "cubic"\n',
                      ["[[input]] 1: interpolation = 'cubic' must be one of "
                       "['step', 'linear']"]),
}
CSVS = {"CSV column": FORCE.replace("plate.active_force", "plate.activ_force"),
        "CSV value": FORCE.replace("5.0", "lots")}


@pytest.mark.parametrize("case", ERRORS)
def test_each_error_names_file_table_key_value_and_what_is_allowed(tmp_path, case):
    text, words = ERRORS[case]
    csv = write(tmp_path, CSVS.get(case, FORCE), "force.csv")
    path = write(tmp_path, text.format(csv=csv))
    message = refused(path)
    assert message.startswith(f"{path}: ")
    for word in words:
        assert word.format(csv=csv) in message


def test_a_missing_scenario_file_is_named(tmp_path):
    assert refused(tmp_path / "nowhere.toml") == f"{tmp_path / 'nowhere.toml'}: no such " \
                                                 f"scenario file"


def test_a_connected_input_is_refused_once_the_system_is_known(tmp_path):
    """With a controller, the plate's active force comes from it at every step: neither an
    event nor an input file may set it (told before the run starts, naming the link)."""
    csv = write(tmp_path, FORCE.replace("active_force", "contact_force"), "force.csv")
    scenario = scenario_from_dict({"input": [{"file": str(csv)}]})
    with pytest.raises(ScenarioError, match=r"\[\[input\]\] 1: file = .*force.csv': column "
                       r"'plate.contact_force' is not an unconnected input \(set from "
                       r"contact.contact_force\)"):
        scenario_manipulators(scenario, impact_system(scenario))
    scenario = scenario_from_dict({"controller": {},
                                   "event": [{"time": 0.1, "plate": {"active_force": 1.0}}]})
    with pytest.raises(ScenarioError, match=r"\[\[event\]\] 1: plate.active_force is set from "
                                            r"controller.active_force at every step"):
        scenario_manipulators(scenario, impact_system(scenario))


def test_a_bad_event_in_the_cli_is_one_line_and_status_2(tmp_path, capsys):
    path = write(tmp_path, "[[event]]\ntime = 0.00031\nplate.active_force = 1.0\n")
    assert main(["run", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("impactnoise: error: ") and err.count("\n") == 1
    assert f"{path}: [[event]] 1: time = 0.00031 s is off the macro grid" in err
    assert not (tmp_path / "out").exists()


def test_events_inputs_and_stop_conditions_are_written_back_as_given(tmp_path):
    csv = write(tmp_path, FORCE, "force.csv")
    path = write(tmp_path, f"""
[run]
stop_time = 0.5
[[input]]
file = "{csv}"
interpolation = "linear"
[[event]]
time = 0.2
contact.drop_height = 0.01
contact.release = 1
[[event]]
time = 0.3
contact.release = 2
[stop]
impacts = 2
sphere_energy_level = 40
""")
    scenario = load_scenario(path)
    assert scenario.events == [(0.2, {"contact.drop_height": 0.01, "contact.release": 1}),
                               (0.3, {"contact.release": 2})]
    assert scenario.inputs == [{"file": str(csv), "interpolation": "linear"}]
    assert scenario.stop == {"impacts": 2, "sphere_energy_level": 40.0}
    again = load_scenario(write(tmp_path, scenario.resolved(), "resolved.toml"))
    assert (again.events, again.inputs, again.stop, again.parameters) == (
        scenario.events, scenario.inputs, scenario.stop, scenario.parameters)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda path: path.name)
def test_the_shipped_scenarios_load(path):
    scenario = load_scenario(path)
    assert scenario.name == path.stem.replace("_", "-")
