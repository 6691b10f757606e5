"""Scenario plausibility and size limits: nonsense the FMUs accept, or a run too big to
finish, is refused at load (before anything is built) by ``impactnoise run`` with exit
status 2 and one line naming the table, the key and the limit (scenarios/README.md)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmus.physics.materials import Plate
from fmus.physics.plate import plate_modes
from orchestrator.impact.scenario import (
    MAX_FINE_STEPS,
    MAX_MACRO_STEPS,
    MAX_MEMORY,
    MAX_MODES,
    ScenarioError,
    load_scenario,
    memory_estimate,
    mode_count,
    scenario_from_dict,
)
from orchestrator.study.cases import FULL, QUICK
from orchestrator.study.thesis import case_scenario

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted(p for p in (ROOT / "scenarios").glob("*.toml")
                 if "[sweep]" not in p.read_text())


def run_cli(tmp_path: Path, text: str) -> subprocess.CompletedProcess:
    """``impactnoise run`` of a scenario file holding ``text``, in a fresh process."""
    scenario = tmp_path / "case.toml"
    scenario.write_text(text)
    return subprocess.run(
        [sys.executable, "-c", "import sys; from orchestrator.cli import main; sys.exit(main())",
         "run", str(scenario), "-o", str(tmp_path / "out"), "--quiet", "--no-figures"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)


# what the file says -> the words its one-line error must hold: the table and key, the limit
REFUSED = {
    "sphere larger than the plate": (
        "[contact]\nsphere_radius = 2.0\n",
        ["[contact] sphere_radius = 2.0 m must be at most 0.35 m",
         "[plate] impact_x, impact_y = (0.4, 0.35) m", "0.8 x 0.7 m plate"]),
    "sphere over an edge": (
        "[plate]\nimpact_x = 0.01\n",
        ["[contact] sphere_radius = 0.02 m must be at most 0.01 m"]),
    "element size": (
        "[radiator]\nelement_size = 5.0\n",
        ["[radiator] element_size = 5.0 m must be at most 0.0227 m",
         "a sixth of the acoustic wavelength (0.0227 m)",
         "acoustic_frequency_limit = 2500 Hz", "smaller side / 10 (0.07 m)"]),
    "receiver twice": (
        "[run]\nreceivers = [1, 1]\n",
        ["[run] receivers = [1, 1] must be", "distinct receiver numbers from 1 to 513",
         "given twice: [1]"]),
    "fine step longer than the contact takes": (
        "[run]\nfine_step = 2e-5\n",
        ["[run] fine_step = 2e-05 s must be at most [contact] max_contact_step = 1e-05 s"]),
    "receiver 0": ("[run]\nreceivers = [0, 2]\n",
                   ["[run] receivers = [0, 2]", "from 1 to 513"]),
    "receiver 514": ("[run]\nreceivers = [514]\n",
                     ["[run] receivers = [514]", "from 1 to 513"]),
    "receiver beyond receiver_count": (
        "[run]\nreceivers = [5]\n[radiator]\nreceiver_count = 4\n",
        ["[run] receivers = [5]", "from 1 to [radiator] receiver_count = 4"]),
    "Integer beyond int32": (
        "[contact]\nmax_impacts = 4294967297\n",
        ["[contact] max_impacts = 4294967297 is outside the allowed range [0, 2147483647]",
         "32-bit"]),
    "Integer input beyond int32": (
        "[[event]]\ntime = 0.1\ncontact.release = 4294967297\n",
        ["[[event]] 1: contact.release = 4294967297 is outside the allowed range "
         "[-2147483648, 2147483647]"]),
    "mode frequency limit": (
        "[plate]\nmode_frequency_limit = 1e9\n",
        ["[plate] mode_frequency_limit = 1000000000.0 Hz keeps about 1.2e+07 modes",
         "12 GB", "the limit is 200,000 modes (about 0.2 GB)"]),
    "thin plate": (
        "[plate]\nthickness = 1e-6\n",
        ["[plate] mode_frequency_limit = 500000.0 Hz keeps about 2e+08 modes",
         "thickness = 1e-06 m", "the limit is 200,000 modes"]),
    "vanishing stiffness": (
        "[plate]\nthickness = 1e-300\n",
        ["[plate]", "thickness = 1e-300 m", "bending stiffness"]),
    "long run": (
        "[run]\nstop_time = 1e6\n",
        ["[run] stop_time = 1000000.0 s over [run] macro_step = 0.0002 s gives 5e+09 macro "
         "steps", "the limit is 5,000,000"]),
    "tiny fine step": (
        "[run]\nfine_step = 1e-12\n",
        ["[run] stop_time = 1.0 s over [run] fine_step = 1e-12 s gives 1e+12 fine steps",
         "the limit is 1,000,000,000"]),
    "tiny elements": (
        "[radiator]\nelement_size = 1e-4\n",
        ["[radiator] element_size = 0.0001 m (5.6e+07 plate elements) with receiver_count = "
         "513", "radiator kernel", "the limit is 8 GB"]),
    "far receivers": (
        "[radiator]\nreceiver_radius = 1e6\n",
        ["[radiator] receiver_radius = 1000000.0 m", "radiator history", "the limit is 8 GB"]),
    "long pressure record": (
        "[run]\nstop_time = 100.0\n[radiator]\npressure_record_file = \"p.npz\"\n",
        ["[radiator] pressure_record_file with [run] stop_time = 100.0 s", "pressure record",
         "the limit is 8 GB"]),
    "name up two folders": ("[run]\nname = \"../..\"\n",
                            ["[run] name = '../..' must be a plain name", "path separator"]),
    "absolute name": ("[run]\nname = \"/tmp/somewhere\"\n",
                      ["[run] name = '/tmp/somewhere' must be a plain name"]),
    "name ..": ("[run]\nname = \"..\"\n", ["[run] name = '..' must be a plain name"]),
    "empty name": ("[run]\nname = \"\"\n", ["[run] name = '' must be a non-empty string"]),
    "blank name": ("[run]\nname = \" \"\n", ["[run] name = ' ' must be a plain name"]),
}


@pytest.mark.parametrize("case", REFUSED)
def test_refused_at_load_in_one_line_naming_key_and_limit(tmp_path, case):
    text, words = REFUSED[case]
    done = run_cli(tmp_path, text)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"impactnoise: error: {tmp_path / 'case.toml'}: ")
    for word in words:
        assert word in lines[0], lines[0]
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_a_pressure_record_that_would_overwrite_a_file_is_refused(tmp_path):
    unrelated = tmp_path / "data" / "results.npz"
    unrelated.parent.mkdir()
    unrelated.write_bytes(b"someone else's results")
    for name in (str(unrelated), "data/results.npz"):
        done = run_cli(tmp_path, f"[radiator]\npressure_record_file = \"{name}\"\n")
        assert done.returncode == 2
        lines = done.stderr.splitlines()
        assert len(lines) == 1, done.stderr
        assert f"[radiator] pressure_record_file {name!r}" in lines[0]
        assert "names an existing file: the run would overwrite it" in lines[0]
    assert unrelated.read_bytes() == b"someone else's results"


def test_what_is_allowed_at_the_limits_loads(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "taken.npz").write_bytes(b"x")
    for tables in (
            {"contact": {"max_impacts": 2**31 - 1}},
            {"plate": {"impact_x": 0.02, "impact_y": 0.68}},  # the sphere touches two edges
            {"run": {"receivers": [1, 513], "name": "a..b"}},
            {"radiator": {"element_size": 340.0 / 2500.0 / 6.0}},
            {"radiator": {"pressure_record_file": "taken.npz"}},  # plain: the run's folder
            {"radiator": {"pressure_record_file": str(tmp_path / "fresh" / "new.npz")}},
            {"run": {"stop_time": MAX_MACRO_STEPS * 2e-4}},
    ):
        scenario_from_dict(tables)


def test_the_limits_match_their_constants_and_are_refused_just_above():
    with pytest.raises(ScenarioError, match="macro steps"):
        scenario_from_dict({"run": {"stop_time": (MAX_MACRO_STEPS + 1) * 2e-4}})
    with pytest.raises(ScenarioError, match="32-bit"):
        scenario_from_dict({"contact": {"max_impacts": 2**31}})
    with pytest.raises(ScenarioError, match=r"\[radiator\] element_size"):
        scenario_from_dict({"radiator": {"element_size": 1.001 * 340.0 / 2500.0 / 6.0}})
    with pytest.raises(ScenarioError, match=r"\[contact\] sphere_radius"):
        scenario_from_dict({"plate": {"impact_x": 0.0199}})


@pytest.mark.parametrize("plate, frequency", [
    (Plate(), 5e5), (Plate(thesis_literal=True), 5e5), (Plate(), 2.5e3), (Plate(), 1.0),
    (Plate(2.0, 0.3, 0.002, 2700.0, 70e9, 0.33), 2e5), (Plate(thickness=0.01), 1e5)])
def test_the_mode_count_is_plate_modes_count(plate, frequency):
    assert mode_count(plate, frequency) == plate_modes(plate, 2 * math.pi * frequency).count


def test_beyond_a_million_values_of_n_the_estimate_is_close_to_the_count():
    plate = Plate(thickness=1e-6)
    speed = math.sqrt(plate.bending_stiffness / plate.mass_per_area)
    kx, ky = math.pi / plate.length_x, math.pi / plate.length_y
    frequency = speed * (1.5e6 * kx) ** 2 / (2 * math.pi)  # n up to 1.5e6: estimated
    bound = 2 * math.pi * frequency / speed
    n = np.arange(1, int(math.sqrt(bound) / kx) + 1)
    exact = np.sum(np.ceil(np.sqrt(np.maximum(bound - (n * kx) ** 2, 0.0)) / ky) - 1)
    assert mode_count(plate, frequency) == pytest.approx(exact, rel=1e-6)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda path: path.name)
def test_the_shipped_scenarios_pass_with_a_wide_margin(path):
    scenario = load_scenario(path)
    margin(scenario, with_record=False)


@pytest.mark.parametrize("size", [FULL, QUICK], ids=["full", "quick"])
@pytest.mark.parametrize("physics", ["correct", "thesis-literal"])
def test_the_study_cases_pass_with_a_wide_margin(size, physics):
    margin(case_scenario(size, physics, 1, 4), with_record=True)


def margin(scenario, with_record: bool) -> None:
    """The scenario is at most a tenth of every limit (a pressure record included)."""
    parameters, run = scenario.parameters, scenario.run
    plate = Plate(*(parameters["plate"][k] for k in (
        "length_x", "length_y", "thickness", "density", "youngs_modulus", "poisson_ratio",
        "loss_factor")), bool(parameters["plate"]["thesis_literal"]))
    modes = mode_count(plate, parameters["plate"]["mode_frequency_limit"])
    assert modes <= 5748 <= MAX_MODES / 10
    assert run["stop_time"] / run["macro_step"] <= MAX_MACRO_STEPS / 100
    assert run["stop_time"] / run["fine_step"] <= MAX_FINE_STEPS / 100
    if with_record:
        parameters = {t: dict(v) for t, v in parameters.items()}
        parameters["radiator"]["pressure_record_file"] = "pressures.npz"
    parts = memory_estimate(parameters, run, modes, 24)
    assert sum(size for size, _ in parts.values()) <= MAX_MEMORY / 10
