"""SSP 1.0: round trips through .ssp and .ssd, libcosim annotations, validation errors."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from orchestrator.cosim.errors import FmuFileError, SystemStructureError
from orchestrator.cosim.ssp import Component, Connection, System, read_system, write_ssd, write_ssp


def _by_file_name(system: System) -> System:
    """The system with each source reduced to its file name (sources move on a round trip)."""
    comps = [dataclasses.replace(c, source=c.source.name) for c in system.components]
    return dataclasses.replace(system, components=comps)


def _hinted(system: System) -> System:
    system.components[1].step_size_hint = 2e-3
    system.stop_time = 1.5
    return system


def test_ssp_round_trip(msd_system, tmp_path):
    system = _hinted(msd_system)
    path = write_ssp(system, tmp_path / "msd.ssp")
    back = read_system(path, tmp_path / "extracted")
    assert _by_file_name(back) == _by_file_name(system)
    for orig, copy in zip(system.components, back.components, strict=True):
        assert copy.source.read_bytes() == orig.source.read_bytes()
    assert back.components[0].parameters == {"m": 1.0, "x0": 1.0, "v0": 0.0}


def test_ssd_round_trip(msd_system, tmp_path):
    system = _hinted(msd_system)
    back = read_system(write_ssd(system, tmp_path / "SystemStructure.ssd"))
    assert back == system


def test_libcosim_annotations_and_connectors(msd_system, tmp_path):
    path = write_ssp(_hinted(msd_system), tmp_path / "msd.ssp")
    text = zipfile.ZipFile(path).read("SystemStructure.ssd").decode()
    root = ET.fromstring(text)
    osp = "{http://opensimulationplatform.com/SSP/OSPAnnotations}"
    algorithm = root.find(f".//{osp}FixedStepAlgorithm")
    assert algorithm.get("baseStepSize") == "0.001"
    assert root.find(f".//{osp}StepSizeHint").get("value") == "0.002"
    # libcosim matches literal prefixes, not namespaces
    for literal in (
        '<ssc:Annotation type="com.opensimulationplatform">',
        "<osp:Algorithm>",
        '<ssd:Connector name="F" kind="input">',
        "<ssc:Real />",
        '<ssv:Real value="10.0" />',
    ):
        assert literal in text


@pytest.mark.parametrize(
    ("start", "end", "message"),
    [
        ("mass.nope", "spring.x", "component 'mass' \\(Mass\\) has no variable 'nope'"),
        ("ghost.x", "spring.x", "no component named 'ghost'"),
        (
            "spring.F",
            "mass.x",
            "connection spring.F -> mass.x: causality mismatch, "
            "output -> output \\(must be output -> input\\)",
        ),
        ("mass.F", "spring.x", "connection mass.F -> spring.x: causality mismatch, input -> input"),
        ("mass.x", "bad.n", "connection mass.x -> bad.n: type mismatch, Real -> Integer"),
        ("spring.F", "spring.x", "input spring.x is driven twice"),
    ],
)
def test_validation_errors(msd_system, fmus, start, end, message):
    msd_system.components.append(Component("bad", fmus["Faulty"]))
    msd_system.connections.append(Connection.parse(start, end))
    with pytest.raises(SystemStructureError, match=message):
        msd_system.validate()


def test_bad_parameter_binding(msd_system):
    msd_system.components[1].parameters["k"] = True
    with pytest.raises(SystemStructureError, match="spring.k: bool value True for a Real"):
        msd_system.validate()


def test_validation_on_load(msd_system, tmp_path):
    path = write_ssd(msd_system, tmp_path / "SystemStructure.ssd")
    path.write_text(path.read_text().replace('endConnector="F"', 'endConnector="x"'))
    with pytest.raises(SystemStructureError, match="spring.F -> mass.x: causality mismatch"):
        read_system(path)
    path.write_text(path.read_text().replace('startConnector="F"', 'startConnector="G"'))
    with pytest.raises(SystemStructureError, match="'spring' declares no connector 'G'"):
        read_system(path)


def test_missing_fmu_in_system(msd_system, tmp_path):
    msd_system.components[0].source = tmp_path / "gone.fmu"
    with pytest.raises(FmuFileError, match="FMU file not found: .*gone.fmu"):
        msd_system.validate()


def test_ssp_traversal_refused(msd_system, tmp_path):
    path = write_ssp(msd_system, tmp_path / "msd.ssp")
    with zipfile.ZipFile(path, "a") as z:
        z.writestr("../evil.txt", "evil")
    with pytest.raises(FmuFileError, match="unsafe archive entry '../evil.txt'"):
        read_system(path, tmp_path / "out")
    assert not (tmp_path / "evil.txt").exists()


def test_fmpy_simulate_ssp_runs_the_exported_impact_system_as_written(tmp_path):
    """FMPy's own SSP master on our exported .ssp, its parameters from the archive's
    parameter set: the contact and the plate as our fixed-step Jacobi master gives them
    at 1 us (FMPy steps every component every step, the radiator too)."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv

    from orchestrator.cli import main
    from orchestrator.cosim.algorithms import FixedStepAlgorithm
    from orchestrator.cosim.observers import MemoryObserver
    from orchestrator.cosim.ssp import PARAMETERS_NAME, read_system
    from orchestrator.impact.scenario import scenario_from_dict

    scenario = scenario_from_dict({  # the sphere touches at 0.1 ms and leaves at 0.56 ms
        "run": {"stop_time": 1e-3, "figures": False},
        "contact": {"drop_height": 1e-4, "initial_velocity": 0.99},
        "radiator": {"receiver_count": 4}})
    (tmp_path / "impact.toml").write_text(scenario.resolved())
    ssp = tmp_path / "impact.ssp"
    assert main(["export-ssp", str(tmp_path / "impact.toml"), str(ssp), "--fixed-step"]) == 0
    theirs = simulate_ssp(str(ssp), stop_time=1e-3, step_size=1e-6,
                          parameter_set=read_ssv(str(ssp), PARAMETERS_NAME))
    names = ["contact.contact_force", "plate.contact_free_displacement",
             "contact.plate_compliance"]
    ours = MemoryObserver(names)
    FixedStepAlgorithm(1e-6, "jacobi").run(read_system(ssp), 1e-3, [ours])
    assert theirs["contact.contact_force"].max() > 1000.0  # the whole impact
    for column, name in enumerate(names):  # FMPy's row k: the values after step k
        mine = ours.values[1:, column]
        # measured 4.4e-15 of the largest value (contact force), 1.3e-15, 0
        assert theirs[name] == pytest.approx(mine, rel=0.0, abs=1.5e-14 * np.abs(mine).max())
