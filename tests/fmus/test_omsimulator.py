"""Our FMUs in OpenModelica's co-simulation tool, OMSimulator, as a Modelica user runs
them: a Python script that loads one FMU, simulates it and ends without ``delete()``, so
OMSimulator terminates the instance from its exit handlers, after the interpreter the
FMU runs on may have shut down. The process must exit 0 with the FMU's values printed.
OMSimulator is found in ../shared/tools/omsimulator (or $IMPACTNOISE_OMSIMULATOR); the
tests skip, saying so, where it is absent."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
OMSIMULATOR = Path(os.environ.get("IMPACTNOISE_OMSIMULATOR",
                                  ROOT.parent / "shared" / "tools" / "omsimulator"))
SCRIPT = """\
import sys
from OMSimulator import FMU
model = FMU(sys.argv[1], instanceName="fmu")
model.instantiate()
model.setStopTime(float(sys.argv[2]))
model.setStepSize(float(sys.argv[3]))
model.initialize()
model.simulate()
print("value", sys.argv[4], model.getValue(sys.argv[4]), flush=True)
"""  # no terminate(), no delete(): left to OMSimulator's exit handlers
CASES = {  # model -> (stop time s, step s, an output)
    "SphereContact": (2e-3, 1e-6, "sphere_position"),
    "ModalPlate": (2e-3, 2e-4, "impact_displacement"),
    "LmsController": (2e-3, 2e-4, "active_force"),
    "SphereRadiator": (2e-3, 1e-5, "energy"),
    "AcousticRadiator": (1e-2, 2e-4, "energy"),  # 10 s here; minutes to load with 8,261 unknowns
    "ImpactSystem": (2e-3, 2e-4, "contact_force"),
}

pytestmark = pytest.mark.skipif(not (OMSIMULATOR / "OMSimulator").is_dir(),
                                reason=f"OMSimulator is not at {OMSIMULATOR} (set "
                                       f"$IMPACTNOISE_OMSIMULATOR to its folder)")


@pytest.mark.parametrize("model", sorted(CASES))
def test_a_script_that_never_deletes_the_fmu_exits_0(model, fmu, environment, tmp_path):
    stop, step, output = CASES[model]
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    env = {**environment, "PYTHONPATH": str(OMSIMULATOR)}
    done = subprocess.run([sys.executable, str(script), str(fmu(model)), repr(stop),
                           repr(step), output], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=600)
    assert done.returncode == 0, (done.returncode, done.stdout[-1500:], done.stderr[-1500:])
    printed = [line.split() for line in done.stdout.splitlines() if line.startswith("value ")]
    assert len(printed) == 1 and printed[0][1] == output, done.stdout
    assert abs(float(printed[0][2])) < 1e30
