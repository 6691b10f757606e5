"""The FMI 3.0 variants of the model FMUs (pythonfmu3), built from the same slave classes
as the FMI 2.0 ones: FMPy's validation, their arrays (``<Dimension>``, units), the same
variables and values as the FMI 2.0 FMUs, their own carried code in a clean process
(read and written an array at a time) and a C importer that exits without freeing."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from fmus.acoustic_radiator import QUADRATURE_SLOTS, RECEIVER_SLOTS
from fmus.build import build_dir, ensure_fmu, fmu_path
from fmus.modal_plate import ACOUSTIC_MODE_SLOTS
from orchestrator.cli import main
from orchestrator.cosim.fmi3 import Slave3, fmi_version, open_slave
from orchestrator.cosim.slave import Slave
from orchestrator.cosim.ssp import model_description
from tests.fmus.test_c_importer import compiled

MODELS = ("SphereContact", "ModalPlate", "AcousticRadiator", "LmsController",
          "SphereRadiator")
EXIT_SOURCE = Path(__file__).resolve().parent / "c_importer" / "fmi3_exit.c"


@pytest.fixture(scope="session")
def fmu3():
    """fmu3(model) -> path of the built FMI 3.0 FMU."""
    return lambda model: ensure_fmu(model, fmi_version=3)


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validates_each_fmi3_fmu_clean(model, fmu3):
    path = fmu3(model)
    assert path == build_dir() / "fmi3" / f"{model}.fmu" == fmu_path(model, 3)
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    assert md.fmiVersion == "3.0"
    assert md.coSimulation is not None and md.modelExchange is None
    assert md.coSimulation.canGetAndSetFMUstate
    assert stat.S_IMODE(path.stat().st_mode) == 0o644  # world-readable, as the FMI 2.0 ones
    assert fmi_version(path) == "3.0" and fmi_version(fmu_path(model)) == "2.0"


@pytest.mark.parametrize(("option", "versions"), [([], (2, 3)), (["--fmi-version", "both"], (2, 3)),
                                                  (["--fmi-version", "2"], (2,)),
                                                  (["--fmi-version", "3"], (3,))])
def test_build_fmus_builds_both_versions_unless_told(option, versions, fmu3, capsys):
    fmu3("ModalPlate")
    assert main(["build-fmus", "--no-force", *option]) == 0
    printed = capsys.readouterr().out.split()
    expected = ([str(fmu_path(m)) for m in (*MODELS, "ImpactSystem")] if 2 in versions
                else []) + ([str(fmu_path(m, 3)) for m in MODELS] if 3 in versions else [])
    assert sorted(printed) == sorted(expected)


def _variables(path: Path) -> dict[str, ET.Element]:
    with zipfile.ZipFile(path) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
    units = {unit.get("name") for unit in root.iter("Unit")}
    variables = {v.get("name"): v for v in root.find("ModelVariables")}
    for name, var in variables.items():  # every Float64 has a unit, and it is defined
        if var.tag == "Float64" and var.get("causality") != "independent":
            assert var.get("unit") in units, name
    return variables


@pytest.mark.parametrize(("model", "name", "shape", "unit", "causality"), [
    ("ModalPlate", "modal_displacement", [ACOUSTIC_MODE_SLOTS], "m", "output"),
    ("ModalPlate", "modal_velocity", [ACOUSTIC_MODE_SLOTS], "m/s", "output"),
    ("ModalPlate", "modal_acceleration", [ACOUSTIC_MODE_SLOTS], "m/s2", "output"),
    ("ModalPlate", "acoustic_mode_frequency", [ACOUSTIC_MODE_SLOTS], "Hz",
     "calculatedParameter"),
    ("AcousticRadiator", "pressure", [RECEIVER_SLOTS], "Pa", "output"),
    ("AcousticRadiator", "interval_pressure", [QUADRATURE_SLOTS, RECEIVER_SLOTS], "Pa", "local"),
    ("AcousticRadiator", "modal_displacement", [ACOUSTIC_MODE_SLOTS], "m", "input"),
    ("AcousticRadiator", "modal_velocity", [ACOUSTIC_MODE_SLOTS], "m/s", "input"),
    ("AcousticRadiator", "receiver_x", [RECEIVER_SLOTS], "m", "local"),
    ("LmsController", "pressure", [RECEIVER_SLOTS], "Pa", "input"),
    ("SphereRadiator", "pressure", [RECEIVER_SLOTS], "Pa", "output"),
])
def test_arrays_are_float64_variables_with_their_dimensions_and_units(
        model, name, shape, unit, causality, fmu3):
    var = _variables(fmu3(model))[name]
    assert var.tag == "Float64"
    assert [int(d.get("start")) for d in var.findall("Dimension")] == shape
    assert (var.get("unit"), var.get("causality")) == (unit, causality)


def test_fmi3_fmus_have_fewer_bigger_variables(fmu, fmu3):
    """The radiator: 8,326 scalars in FMI 2.0, a few dozen variables in FMI 3.0."""
    two = _variables(fmu("AcousticRadiator"))
    three = _variables(fmu3("AcousticRadiator"))
    assert len(two) > 8000 and len(three) < 50
    assert "pressure[513]" in two and "pressure" in three


@pytest.mark.parametrize("model", MODELS)
def test_the_master_sees_the_same_variables_in_both_versions(model, fmu, fmu3):
    """The master's scalar view of the FMI 3.0 FMU (an array p as p[1] .. p[n]) names the
    FMI 2.0 FMU's variables, with the same types, causalities, variabilities and units,
    plus FMI 3.0's independent variable time."""
    def seen(path: Path) -> dict[str, tuple]:
        return {v.name: (v.type, v.causality, v.variability, v.unit, v.initial)
                for v in model_description(path).modelVariables}
    two, three = seen(fmu(model)), seen(fmu3(model))
    assert set(three) - set(two) == {"time"}
    assert {name: three[name] for name in two} == two


def test_open_slave_picks_the_slave_of_the_fmu_s_version(fmu, fmu3):
    with open_slave(fmu3("ModalPlate"), "three") as three, \
            open_slave(fmu("ModalPlate"), "two") as two:
        assert isinstance(three, Slave3) and type(two) is Slave


def test_an_array_is_read_in_one_call_and_equals_the_fmi2_values(fmu, fmu3, monkeypatch):
    """A handle of every element of two arrays and a scalar: one fmi3GetFloat64 call (its
    nValues: 2 x 24 + 1), values equal to the bit to the FMI 2.0 FMU's."""
    names = ([f"modal_displacement[{k}]" for k in range(1, ACOUSTIC_MODE_SLOTS + 1)]
             + [f"modal_velocity[{k}]" for k in range(1, ACOUSTIC_MODE_SLOTS + 1)]
             + ["impact_displacement"])
    values = {}
    for version, path in ((2, fmu("ModalPlate")), (3, fmu3("ModalPlate"))):
        with open_slave(path, f"plate{version}") as plate:
            plate.set("contact_force", 25.0)
            plate.initialize(0.0)
            for k in range(5):
                plate.do_step(k * 2e-4, 2e-4)
            handle = plate.handle(names)
            if version == 3:
                calls = []
                get = handle._get
                monkeypatch.setattr(handle, "_get",
                                    lambda *a, c=calls, g=get: c.append(a[4]) or g(*a))
            values[version] = handle.read().copy()
            if version == 3:
                assert calls == [2 * ACOUSTIC_MODE_SLOTS + 1]
    assert np.abs(values[2]).max() > 0
    assert np.array_equal(values[2], values[3])


CHILD = '''
import importlib.abc, json, sys
import numpy as np

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("fmus", "orchestrator", "tests"):
            raise ImportError(f"the project module {name} was imported")
        return None

sys.meta_path.insert(0, Refuse())
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave

def open_fmu(path, name):
    md = read_model_description(path)
    refs = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU3Slave(guid=md.guid, unzipDirectory=extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    slave.instantiate()
    return slave, refs

paths = json.loads(sys.argv[1])
plate, p = open_fmu(paths["ModalPlate"], "plate")
radiator, r = open_fmu(paths["AcousticRadiator"], "radiator")
plate.setFloat64([p["contact_force"]], [25.0])
for slave in (plate, radiator):
    slave.enterInitializationMode(startTime=0.0)
    slave.exitInitializationMode()
t, h = 0.0, 2e-4
for k in range(150):  # 30 ms: the sound reaches the receivers
    q = plate.getFloat64([p["modal_displacement"], p["modal_velocity"]], 48)
    radiator.setFloat64([r["modal_displacement"], r["modal_velocity"]], q)
    plate.doStep(t, h)
    radiator.doStep(t, h)
    t = (k + 1) * h
pressure = radiator.getFloat64([r["pressure"]], 513)  # one call, the whole array
energy = radiator.getFloat64([r["energy"]])
np.savez(sys.argv[2], pressure=pressure, energy=energy, modes=q)
for slave in (plate, radiator):
    slave.terminate()
    slave.freeInstance()
'''


def test_fmi3_fmus_run_their_own_code_in_a_clean_process_as_the_fmi2_ones(fmu, fmu3,
                                                                          tmp_path):
    """FMPy in an isolated interpreter that refuses to import the project: the FMUs'
    carried code runs plate and radiator for 30 ms, arrays got and set whole, and gives
    what the FMI 2.0 FMUs give under the master in this process, to the bit."""
    out = tmp_path / "out.npz"
    paths = {model: str(fmu3(model)) for model in ("ModalPlate", "AcousticRadiator")}
    run = subprocess.run([sys.executable, "-I", "-c", textwrap.dedent(CHILD),
                          json.dumps(paths), str(out)],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    n = ACOUSTIC_MODE_SLOTS
    modal = [f"{kind}[{k}]" for kind in ("modal_displacement", "modal_velocity")
             for k in range(1, n + 1)]
    with Slave(fmu("ModalPlate"), "plate") as plate, \
            Slave(fmu("AcousticRadiator"), "radiator") as radiator:
        plate.set("contact_force", 25.0)
        for slave in (plate, radiator):
            slave.initialize(0.0)
        read, write = plate.handle(modal), radiator.handle(modal)
        t, h = 0.0, 2e-4
        for k in range(150):
            write.set(read.get())
            plate.do_step(t, h)
            radiator.do_step(t, h)
            t = (k + 1) * h
        pressure = radiator.handle([f"pressure[{i}]" for i in range(1, 514)]).read()
        energy = radiator.get("energy")
    with np.load(out) as child:
        assert np.abs(child["pressure"]).max() > 0
        assert np.array_equal(child["pressure"], pressure)
        assert child["energy"][0] == energy > 0
        assert np.array_equal(child["modes"], read.values)


@pytest.fixture(scope="module")
def exit_importer(tmp_path_factory) -> Path:
    return compiled(EXIT_SOURCE, tmp_path_factory.mktemp("c_fmi3_exit"))


@pytest.mark.parametrize("mode", ["free", "leave", "atexit"])
@pytest.mark.parametrize("model", MODELS)
def test_a_c_importer_exits_0_whether_it_frees_the_instance_or_not(model, mode, fmu3,
                                                                   environment,
                                                                   exit_importer, tmp_path):
    """A C importer (tests/fmus/c_importer/fmi3_exit.c) under the environment
    ``impactnoise fmi-env`` prints: one step, then fmi3FreeInstance and dlclose ("free"),
    no free at all ("leave"), or fmi3Terminate and fmi3FreeInstance from an exit handler
    that runs after the FMU's ("atexit", answered fmi3Error (3) without a Python call).
    Exit status 0 each time: the exit shim (fmus/build/native/fmi3_exit_shim.c) releases
    pythonfmu3's interpreter state before the libraries' destructors (without it: 134 and
    139 for AcousticRadiator and LmsController)."""
    folder = tmp_path / "fmu"
    with zipfile.ZipFile(fmu3(model)) as archive:
        archive.extractall(folder)
    md = fmpy.read_model_description(str(fmu3(model)))
    binary = folder / "binaries" / "x86_64-linux" / f"{model}.so"
    assert (binary.parent / "pythonfmu3-export.so").is_file()  # the shim in front of it
    done = subprocess.run([str(exit_importer), str(binary), f"{folder / 'resources'}/",
                           md.guid, "2e-4", mode], capture_output=True, text=True,
                          env=environment, timeout=300)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    lines = done.stdout.splitlines()
    assert lines[0] == "stepped to 0.0002 s; returning from main"
    assert lines[1:] == {"free": ["fmi3Terminate: 0", "dlclose: 0"], "leave": [],
                         "atexit": ["fmi3Terminate at exit: 3",
                                    "fmi3FreeInstance at exit: done"]}[mode]


@pytest.mark.parametrize("free", [True, False])
def test_a_python_host_exits_0_whether_it_frees_the_instances_or_not(free, fmu3, tmp_path):
    """FMPy in a clean interpreter: every FMI 3.0 FMU instantiated, stepped once, then
    freed or left to the interpreter's exit."""
    script = textwrap.dedent('''
        import json, sys
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave
        kept = []
        for path in json.loads(sys.argv[1]):
            md = read_model_description(path)
            slave = FMU3Slave(guid=md.guid, unzipDirectory=extract(path),
                              modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName="x")
            slave.instantiate()
            slave.enterInitializationMode(startTime=0.0)
            slave.exitInitializationMode()
            slave.doStep(0.0, 2e-4)
            if sys.argv[2] == "free":
                slave.terminate()
                slave.freeInstance()
            kept.append(slave)
        print("done", flush=True)
    ''')
    paths = [str(fmu3(model)) for model in MODELS]
    done = subprocess.run([sys.executable, "-I", "-c", script, json.dumps(paths),
                           "free" if free else "leave"], capture_output=True, text=True,
                          timeout=600, cwd=tmp_path)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout == "done\n"


def test_a_failed_step_is_fmi3_error_and_a_refused_set_fmi3_fatal(fmu3):
    """What FMI 3.0 importers get (docs/fmus/README.md, "FMI 3.0"): a step that does not
    continue the last one answers fmi3Error with its message logged, the instance then
    refusing steps; a refused set (a NaN input) raises through pythonfmu3, which answers
    fmi3Fatal with the message (no FMI 3.0 error shim yet)."""
    from orchestrator.cosim.errors import SimulationError

    with open_slave(fmu3("ModalPlate"), "plate") as plate:
        plate.initialize(0.0)
        plate.do_step(0.0, 1e-6)
        with pytest.raises(SimulationError) as failed:
            plate.do_step(5e-6, 1e-6)
        assert (failed.value.call, failed.value.status) == ("fmi3DoStep", 3)
        assert any("does not continue the last step" in m for m in failed.value.log)
        assert plate.get("failed") is True
    with open_slave(fmu3("ModalPlate"), "plate") as plate:
        with pytest.raises(SimulationError) as refused:
            plate.set("contact_force", float("nan"))
        assert (refused.value.call, refused.value.status) == ("fmi3SetFloat64", 4)
        assert any("input contact_force = nan is not a finite number" in m
                   for m in refused.value.log)
