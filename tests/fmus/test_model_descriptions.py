"""Every FMU is a clean, self-describing FMI 2.0 Co-Simulation unit."""

import importlib
from xml.etree.ElementTree import tostring

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from orchestrator.impact.fmus import SPECS


@pytest.mark.parametrize("model", sorted(SPECS))
def test_fmpy_validate_is_clean(fmu, model):
    assert validate_fmu(str(fmu(model))) == []


@pytest.mark.parametrize("model", sorted(SPECS))
def test_capabilities_units_and_descriptions(fmu, model):
    md = read_model_description(str(fmu(model)))
    cs = md.coSimulation
    assert cs.needsExecutionTool is False
    assert cs.canGetAndSetFMUstate is True
    assert cs.canHandleVariableCommunicationStepSize is True
    assert md.defaultExperiment is not None and float(md.defaultExperiment.stepSize) > 0
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
    assert {"m", "s", "N"} & units


@pytest.mark.parametrize("model", ["ModalPlate", "AcousticRadiator", "SphereRadiator"])
def test_a_compact_instance_reads_as_its_model_description(fmu, model):
    """Inside an FMU the array outputs are read through their arrays, without a variable
    per element: every Real of the built model description reads the same value there
    as in an instance that declares them all, and the description it writes is the same."""
    module = importlib.import_module(SPECS[model].module)
    compact, full = (getattr(module, model)(instance_name="i", resources=None, compact=c)
                     for c in (True, False))
    assert len(compact.vars) == len(full.vars)
    md = read_model_description(str(fmu(model)))
    reals = [v.valueReference for v in md.modelVariables if v.type == "Real"]
    for slave in (compact, full):
        slave.setup_experiment(0.0)
        slave.exit_initialization_mode()
        assert slave.do_step(0.0, 2e-4)
    assert compact.get_real(reals) == full.get_real(reals)
    assert any(compact.get_real(reals))

    def made(slave) -> bytes:  # without what differs between any two instances
        root = slave.to_xml()
        root.attrib.pop("guid")
        root.attrib.pop("generationDateAndTime")
        return tostring(root)
    assert made(compact) == made(full)


def test_the_radiator_declares_as_outputs_only_what_a_connection_needs(fmu):
    """OMSimulator builds its dependency graph in time quadratic in the outputs and
    initial unknowns: 6,673 outputs and 8,261 initial unknowns kept the radiator loading
    for minutes. The node pressures and receiver coordinates are locals: read by value
    reference as before, in no graph."""
    md = read_model_description(str(fmu("AcousticRadiator")))
    outputs = [unknown.variable.name for unknown in md.outputs]
    assert outputs[:513] == [f"pressure[{r}]" for r in range(1, 514)]
    assert sorted(outputs[513:]) == ["energy", "energy_level", "power", "power_level"]
    assert len(md.initialUnknowns) < 600
    causality = {v.name: v.causality for v in md.modelVariables}
    assert causality["interval_pressure[12,513]"] == causality["receiver_z[513]"] == "local"
