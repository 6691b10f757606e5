"""Every FMU through the FMU Compliance Checker (modelica-tools/FMUComplianceChecker on
FMI Library 2.0.3), a C importer that validates the model description and simulates,
reading the outputs one by one, under the lines ``impactnoise fmi-env`` prints. It is
found in ../shared/tools/fmu-compliance-checker (or $IMPACTNOISE_FMUCHECK); the tests
skip, saying so, where it is absent."""

from __future__ import annotations

import csv
import os
import subprocess
from pathlib import Path

import fmpy
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
CHECKER = Path(os.environ.get(
    "IMPACTNOISE_FMUCHECK",
    ROOT.parent / "shared" / "tools" / "fmu-compliance-checker" / "fmuCheck.linux64"))
CASES = {  # model -> (stop time s, step s, an output compared with FMPy's run)
    "SphereContact": (2e-3, 1e-6, "sphere_position"),
    "ModalPlate": (2e-3, 2e-4, "contact_compliance"),
    "AcousticRadiator": (1e-2, 2e-4, "energy"),
    "LmsController": (2e-3, 2e-4, "active_force"),
    "SphereRadiator": (2e-3, 1e-5, "energy"),
    "ImpactSystem": (2e-3, 2e-4, "contact_force"),
}

pytestmark = pytest.mark.skipif(not CHECKER.is_file(),
                                reason=f"the FMU Compliance Checker is not at {CHECKER} "
                                       f"(set $IMPACTNOISE_FMUCHECK to it)")


@pytest.mark.parametrize("model", sorted(CASES))
def test_the_compliance_checker_finds_nothing_and_reads_what_fmpy_computes(
        model, fmu, environment, tmp_path):
    stop, step, output = CASES[model]
    done = subprocess.run([str(CHECKER), "-k", "cs", "-l", "3", "-s", repr(stop), "-h",
                           repr(step), "-n", "0",  # an output at every step
                           "-o", "out.csv", "-e", "log.txt", str(fmu(model))],
                          capture_output=True, text=True, env=environment, cwd=tmp_path,
                          timeout=600)
    log = (tmp_path / "log.txt").read_text()
    assert done.returncode == 0, log[-2000:]
    assert "0 warning(s) and error(s)" in log and "\t0 Error(s)" in log, log[-2000:]
    with (tmp_path / "out.csv").open(newline="") as file:
        rows = list(csv.reader(file))
    column = rows[0].index(output)
    theirs = np.array([float(row[column]) for row in rows[1:]])
    ours = fmpy.simulate_fmu(str(fmu(model)), stop_time=stop, step_size=step,
                             output_interval=step, output=[output])[output]
    assert theirs.shape == ours.shape
    np.testing.assert_allclose(theirs, ours, rtol=1e-15, atol=0.0)  # printed with 17 digits
