"""The FMUs in a C importer, as most FMI tools are: a small program compiled with ``cc``
(tests/fmus/c_importer/fmi2_run.c: dlopen, the FMI 2.0 calls in the standard order,
fmi2FreeInstance, dlclose, exit) under exactly the environment ``impactnoise fmi-env``
prints. Each FMU runs 20 times in a row; every run must exit 0 and print what FMPy
computes."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import fmpy
import numpy as np
import pytest

SOURCE = Path(__file__).resolve().parent / "c_importer" / "fmi2_run.c"
AT_EXIT = SOURCE.with_name("fmi2_exit.c")
RUNS = 20
CASES = {  # model -> (stop time s, step s, Real start values, Real outputs)
    "SphereContact": (5e-4, 1e-6, {"drop_height": 1e-4}, ["contact_force", "sphere_position"]),
    "ModalPlate": (2e-3, 2e-4, {"contact_force": 10.0}, ["impact_displacement",
                                                          "impact_velocity"]),
    "AcousticRadiator": (0.03, 2e-4, {"modal_velocity[1]": 1e-3},
                         ["pressure[1]", "energy"]),
    "LmsController": (2e-3, 2e-4, {}, ["active_force"]),
    "SphereRadiator": (5e-3, 1e-5, {"contact_force": 100.0, "receiver_radius": 1.0},
                       ["pressure[1]", "energy"]),
    "ImpactSystem": (2e-3, 2e-4, {"contact_drop_height": 1e-4}, ["contact_force", "energy"]),
}


def compiled(source: Path, folder: Path) -> Path:
    """``source`` built with $CC (default cc) against FMPy's copy of the FMI 2.0 headers."""
    compiler = os.environ.get("CC", "cc")
    if shutil.which(shlex.split(compiler)[0]) is None:
        pytest.fail(f"no C compiler {compiler!r} (set $CC): the C importer cannot be built")
    program = folder / source.stem
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([*shlex.split(compiler), "-O1", "-Wall", "-Wextra", "-Werror",
                    f"-I{headers}", "-o", str(program), str(source), "-ldl"], check=True)
    return program


@pytest.fixture(scope="module")
def importer(tmp_path_factory) -> Path:
    return compiled(SOURCE, tmp_path_factory.mktemp("c_importer"))


@pytest.fixture(scope="module")
def exit_importer(tmp_path_factory) -> Path:
    return compiled(AT_EXIT, tmp_path_factory.mktemp("c_exit_importer"))


def unpacked(fmu: Path, folder: Path) -> tuple[Path, str, str, dict[str, int]]:
    """The FMU extracted: its binary, resources URI, GUID and value references."""
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    md = fmpy.read_model_description(str(fmu))
    binary = folder / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    refs = {v.name: v.valueReference for v in md.modelVariables}
    return binary, (folder / "resources").as_uri(), md.guid, refs


@pytest.mark.parametrize("model", sorted(CASES))
def test_fmu_runs_in_a_c_importer_and_the_process_exits_cleanly(model, fmu, importer,
                                                                environment, tmp_path):
    stop, step, starts, outputs = CASES[model]
    binary, uri, guid, refs = unpacked(fmu(model), tmp_path / "fmu")
    command = [str(importer), str(binary), uri, guid, repr(stop), repr(step),
               ",".join(f"{refs[k]}={v!r}" for k, v in starts.items()),
               ",".join(str(refs[name]) for name in outputs)]

    def run(_: int) -> subprocess.CompletedProcess:
        return subprocess.run(command, capture_output=True, text=True, env=environment,
                              timeout=300)

    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = list(pool.map(run, range(RUNS)))
    for k, result in enumerate(runs):
        assert result.returncode == 0, (k, result.returncode, result.stderr[-2000:])
    printed = np.array([[float(v) for v in line.split()] for line in runs[0].stdout.split("\n")
                        if line])
    assert all(result.stdout == runs[0].stdout for result in runs)
    expected = fmpy.simulate_fmu(str(fmu(model)), stop_time=stop, step_size=step,
                                 output_interval=step, start_values=starts, output=outputs)
    assert printed.shape == (len(expected), 1 + len(outputs))
    assert np.allclose(printed[:, 0], expected["time"], rtol=0.0, atol=1e-12)
    for column, name in enumerate(outputs, start=1):
        assert np.array_equal(printed[:, column], expected[name]), name


@pytest.mark.parametrize("model", sorted(CASES))
def test_an_instance_left_to_the_importer_s_exit_handlers_does_not_crash_it(
        model, fmu, environment, exit_importer, tmp_path):
    """fmi2Terminate and fmi2FreeInstance from an exit handler that runs after the FMU's
    own (the interpreter then shut down, as OMSimulator does without delete()): the
    process exits 0, fmi2Terminate answering fmi2Error (3) without entering Python."""
    binary, uri, guid, _ = unpacked(fmu(model), tmp_path / "fmu")
    done = subprocess.run([str(exit_importer), str(binary), uri, guid, repr(CASES[model][1])],
                          capture_output=True, text=True, env=environment, timeout=300)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert done.stdout.splitlines()[-2:] == ["fmi2Terminate at exit: 3",
                                             "fmi2FreeInstance at exit: done"], done.stdout
