"""The impact system on the FMI 3.0 FMUs ([run] fmi_version = 3) against the same system on
the FMI 2.0 FMUs: the same slave classes behind both, so the same contact record, sound and
radiated energy, to round-off (measured: equal to the bit)."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator import api
from orchestrator.impact.scenario import ScenarioError, scenario_from_dict
from orchestrator.impact.system import impact_system

SHORT = {  # the sphere starts just above the plate: one impact and 45 ms of its sound
    "contact": {"drop_height": 1e-4, "initial_velocity": 0.99},
    "sphere_radiator": {}, "controller": {},
    "run": {"stop_time": 0.045, "figures": False, "receivers": [1, 200, 513]},
}


def _run(version: int):
    data = {**SHORT, "run": {**SHORT["run"], "fmi_version": version}}
    return api.run(scenario_from_dict(data))


@pytest.fixture(scope="module")
def runs():
    return {version: _run(version) for version in (2, 3)}


def test_the_fmi3_system_runs_the_fmi3_fmus(runs):
    scenario = scenario_from_dict({**SHORT, "run": {**SHORT["run"], "fmi_version": 3}})
    sources = {c.name: c.source for c in impact_system(scenario).components}
    assert set(sources) == {"contact", "plate", "radiator", "sphere_radiator", "controller"}
    assert all(path.parent.name == "fmi3" for path in sources.values())
    two = impact_system(scenario_from_dict(SHORT)).components
    assert all(c.source.parent.name != "fmi3" for c in two)


def test_fmi3_gives_the_contact_record_and_energy_of_fmi2_to_round_off(runs):
    two, three = runs[2], runs[3]
    assert two.summary["radiated_energy_j"] > 0 and two.summary["impacts"] == 1
    assert three.summary["radiated_energy_j"] == pytest.approx(
        two.summary["radiated_energy_j"], rel=1e-12, abs=0.0)
    for record in ("contact", "acoustics"):
        a, b = getattr(two, record), getattr(three, record)
        assert a.names == b.names
        assert np.array_equal(a.time, b.time)
        assert np.allclose(b.values, a.values, rtol=1e-12, atol=0.0), record
    assert np.abs(two.contact["contact.contact_force"]).max() > 100.0  # N: an impact
    for key in ("peak_radiated_power_w", "acceleration_noise_energy_j"):
        assert three.summary[key] == pytest.approx(two.summary[key], rel=1e-12), key
    (impact2,), (impact3,) = two.summary["impact_list"], three.summary["impact_list"]
    assert impact2["peak_force_n"] > 1000.0
    assert impact3 == pytest.approx(impact2, rel=1e-12)  # peak, duration, impulse, rebound


@pytest.mark.parametrize("value", [1, 4, "3", 3.5, True])
def test_a_wrong_fmi_version_is_refused_naming_the_key_and_the_allowed_values(value):
    with pytest.raises(ScenarioError, match=r"\[run\] fmi_version = .* must be one of 2, 3"):
        scenario_from_dict({"run": {"fmi_version": value}})


def test_a_scenario_file_with_fmi_version_3_runs_and_export_ssp_refuses_it(tmp_path, capsys):
    """``impactnoise run`` on a scenario file saying fmi_version = 3 (its scenario.toml
    keeps it); export-ssp, whose connectors name FMI 2.0's scalars, refuses it in one
    line naming the key."""
    from orchestrator.cli import main

    scenario = tmp_path / "short.toml"
    scenario.write_text('[run]\nname = "short3"\nstop_time = 0.002\nfmi_version = 3\n'
                        'figures = false\n[contact]\ndrop_height = 1e-4\n')
    assert main(["run", str(scenario), "-o", str(tmp_path / "out"), "--quiet"]) == 0
    assert "fmi_version = 3" in (tmp_path / "out" / "scenario.toml").read_text()
    capsys.readouterr()
    assert main(["export-ssp", str(scenario), str(tmp_path / "x.ssp")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[run] fmi_version = 3" in err
    assert not (tmp_path / "x.ssp").exists()
