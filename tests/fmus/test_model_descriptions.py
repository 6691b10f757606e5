"""Every FMU is a clean, self-describing FMI 2.0 Co-Simulation unit."""

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fmus.build import SLAVES


@pytest.mark.parametrize("model", sorted(SLAVES))
def test_fmpy_validate_is_clean(fmu, model):
    assert validate_fmu(str(fmu(model))) == []


@pytest.mark.parametrize("model", sorted(SLAVES))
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
