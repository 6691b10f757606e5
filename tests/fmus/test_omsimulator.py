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


def _omsimulator_value(path, model, environment, tmp_path) -> float:
    stop, step, output = CASES[model]
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    env = {**environment, "PYTHONPATH": str(OMSIMULATOR)}
    done = subprocess.run([sys.executable, str(script), str(path), repr(stop),
                           repr(step), output], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=600)
    assert done.returncode == 0, (done.returncode, done.stdout[-1500:], done.stderr[-1500:])
    printed = [line.split() for line in done.stdout.splitlines() if line.startswith("value ")]
    assert len(printed) == 1 and printed[0][1] == output, done.stdout
    assert abs(float(printed[0][2])) < 1e30
    return float(printed[0][2])


@pytest.mark.parametrize("model", sorted(CASES))
def test_a_script_that_never_deletes_the_fmu_exits_0(model, fmu, environment, tmp_path):
    _omsimulator_value(fmu(model), model, environment, tmp_path)


@pytest.mark.parametrize("model", sorted(set(CASES) - {"ImpactSystem"}))
def test_the_fmi3_fmu_too_and_gives_the_fmi2_value(model, fmu, environment, tmp_path):
    """OMSimulator imports the FMI 3.0 FMUs (ImpactSystem has none): the same script,
    never deleting the FMU, exits 0 (139 without the FMI 3.0 exit shim) with the FMI 2.0
    FMU's value."""
    from fmus.build import ensure_fmu

    three = _omsimulator_value(ensure_fmu(model, fmi_version=3), model, environment,
                               tmp_path)
    assert three == _omsimulator_value(fmu(model), model, environment, tmp_path)


SYSTEM = """\
[run]
stop_time = 0.01
figures = false
[contact]
drop_height = 1e-4
[radiator]
receiver_count = 4
receiver_radius = 1.0
"""  # the plate reached at 4.5 ms, the sound at the receivers 3 ms later
SYSTEM_SCRIPT = """\
import sys, tempfile
from OMSimulator import SSP
model = SSP(sys.argv[1], temp_dir=tempfile.mkdtemp()).instantiate()
model.setStopTime(float(sys.argv[2]))
if len(sys.argv) > 3:
    model.setFixedStepSize(float(sys.argv[3]))  # OMSimulator does not take the SSP's
model.initialize()
model.simulate()
model.terminate()
model.delete()
"""  # its results in model_res.mat, every signal at every step


def exported_system(folder: Path) -> Path:
    """The SYSTEM scenario's --fixed-step SSP (10 us base step) in ``folder``."""
    from orchestrator.cli import main

    scenario = folder / "drop.toml"
    scenario.write_text(SYSTEM)
    ssp = folder / "drop.ssp"
    assert main(["export-ssp", str(scenario), str(ssp), "--fixed-step", "1e-5"]) == 0
    return ssp


def omsimulator(script: str, args: list[str], environment: dict, folder: Path
                ) -> subprocess.CompletedProcess:
    path = folder / "script.py"
    path.write_text(script)
    env = {**environment, "PYTHONPATH": str(OMSIMULATOR)}
    return subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True,
                          env=env, cwd=folder, timeout=1200)


def test_omsimulator_at_its_own_default_step_is_refused_at_the_contact(environment, tmp_path):
    """OMSimulator does not apply the SSP's base step: at its default (1 ms) the contact
    FMU refuses the first step in contact, with what to do, instead of a wrong impact."""
    done = omsimulator(SYSTEM_SCRIPT, [str(exported_system(tmp_path)), "0.01"], environment,
                       tmp_path)
    assert done.returncode == 1
    assert "communication step 0.001 s in contact is longer than max_contact_step" in \
        done.stdout + done.stderr


@pytest.mark.slow  # OMSimulator takes about 2 minutes for its 1,000 steps
def test_the_exported_system_in_omsimulator_matches_our_master(environment, tmp_path):
    """The --fixed-step SSP (contact, plate, radiator at 10 us) in OMSimulator and in
    ``impactnoise simulate``: the peak contact force and the radiated energy agree to
    1e-10 (measured 1e-15 and 5e-12: OMSimulator solves the contact-plate loop that our
    Jacobi master steps, at the same step)."""
    import DyMat

    from orchestrator.cosim.simulate import simulate

    ssp = exported_system(tmp_path)
    done = omsimulator(SYSTEM_SCRIPT, [str(ssp), "0.01", "1e-5"], environment, tmp_path)
    assert done.returncode == 0, (done.stdout[-1500:], done.stderr[-1500:])
    theirs = DyMat.DyMatFile(str(tmp_path / "model_res.mat"))
    ours = simulate(ssp, outputs=["contact.contact_force", "radiator.energy"])
    force = max(ours.values["contact.contact_force"])
    energy = ours.values["radiator.energy"][-1]
    assert energy > 0.0
    prefix = next(n for n in theirs.names() if n.endswith(".contact.contact_force"))[
        :-len("contact.contact_force")]
    assert max(theirs.data(prefix + "contact.contact_force")) == pytest.approx(force, rel=1e-10)
    assert theirs.data(prefix + "radiator.energy")[-1] == pytest.approx(energy, rel=1e-10)
