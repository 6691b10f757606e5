"""The FMUs as another FMI tool loads them: in a clean process that cannot import the
project, one after another in every order, side by side, two instances of one FMU, and
under a host that imported a pythonfmu of its own first."""

from __future__ import annotations

import importlib.util
import io
import itertools
import json
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmus.build.bundle import _on_path, bundle
from fmus.physics import radiation

MODELS = ("SphereContact", "ModalPlate", "AcousticRadiator")
SETTINGS = {  # model -> (stop time s, step s, start values)
    "SphereContact": (2e-3, 1e-6, {"drop_height": 1e-4}),
    "ModalPlate": (2e-3, 2e-4, {"contact_force": 10.0, "impact_x": 0.3}),
    "AcousticRadiator": (0.04, 2e-4, {"modal_velocity[1]": 1e-3, "receiver_count": 8}),
}
OUTPUTS = {
    "SphereContact": ["contact_force", "sphere_position", "sphere_velocity"],
    "ModalPlate": ["impact_displacement", "impact_velocity", "modal_velocity[1]"],
    "AcousticRadiator": ["pressure[1]", "pressure[8]", "energy"],
}

# Runs in the child: the project cannot be imported there, so the FMUs run what they carry.
PRELUDE = '''
import importlib.abc, json, sys
import numpy as np

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("fmus", "orchestrator", "tests"):
            raise ImportError(f"the project module {name} was imported")
        return None

sys.meta_path.insert(0, Refuse())
SETTINGS, OUTPUTS, PATHS = json.loads(sys.argv[1]), json.loads(sys.argv[2]), json.loads(sys.argv[3])
'''

SIMULATE = '''
def simulate(model, **changes):
    import fmpy
    stop, step, start = SETTINGS[model]
    result = fmpy.simulate_fmu(PATHS[model], stop_time=stop, step_size=step,
                               output_interval=step, start_values={**start, **changes},
                               output=OUTPUTS[model])
    return np.column_stack([result[name] for name in OUTPUTS[model]])
'''


def child(code: str, fmus: dict[str, Path], tmp_path: Path, host_path: Path | None = None
          ) -> dict[str, np.ndarray]:
    """Run ``code`` (after PRELUDE and SIMULATE; it saves arrays with ``save``) in a fresh
    interpreter in isolated mode, ``host_path`` first on its path; the saved arrays."""
    out = tmp_path / "out.npz"
    head = f"import sys; sys.path.insert(0, {str(host_path)!r})\n" if host_path else ""
    script = (head + PRELUDE + SIMULATE + "\nSAVED = {}\ndef save(key, value):\n"
              "    SAVED[key] = value\n" + textwrap.dedent(code)
              + f"\nnp.savez({str(out)!r}, **SAVED)\n")
    settings = {m: [s[0], s[1], s[2]] for m, s in SETTINGS.items()}
    run = subprocess.run(
        [sys.executable, "-I", "-c", script, json.dumps(settings), json.dumps(OUTPUTS),
         json.dumps({m: str(p) for m, p in fmus.items()})],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    with np.load(out) as saved:
        return {key: saved[key] for key in saved.files}


def in_process(fmu: Path, model: str, **changes) -> np.ndarray:
    import fmpy
    stop, step, start = SETTINGS[model]
    result = fmpy.simulate_fmu(str(fmu), stop_time=stop, step_size=step, output_interval=step,
                               start_values={**start, **changes}, output=OUTPUTS[model])
    return np.column_stack([result[name] for name in OUTPUTS[model]])


@pytest.fixture(scope="module")
def fmus(fmu) -> dict[str, Path]:
    return {model: fmu(model) for model in MODELS}


@pytest.fixture(scope="module")
def reference(fmus) -> dict[str, np.ndarray]:
    """Each FMU simulated in this process (which imported the project)."""
    return {model: in_process(path, model) for model, path in fmus.items()}


def carried_code(archive: zipfile.ZipFile) -> tuple[str, dict[str, bytes]]:
    """The package an FMU's code is bundled in, and every file it carries in resources
    (the slave module, and the bundle's files under their names in it)."""
    names = archive.namelist()
    bundles = [n for n in names if n.startswith("resources/") and n.endswith(".zip")]
    assert len(bundles) == 1, bundles
    package = bundles[0].removeprefix("resources/").removesuffix(".zip")
    files = {n: archive.read(n) for n in names if n.endswith(".py")}
    with zipfile.ZipFile(io.BytesIO(archive.read(bundles[0]))) as inner:
        files.update({n: inner.read(n) for n in inner.namelist()})
    return package, files


def test_fmus_carry_their_code_under_their_own_names(fmus, fmu):
    for model, path in {**fmus, "ImpactSystem": fmu("ImpactSystem")}.items():
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            module = archive.read("resources/slavemodule.txt").decode()
            package, files = carried_code(archive)
        assert not any(n.startswith(("resources/fmus/", "resources/pythonfmu/"))
                       for n in names), model
        assert package.startswith(f"impactnoise_{model.lower()}_")
        assert module.endswith(package.rsplit("_", 1)[1])  # the slave module's name too
        assert f"resources/{module}.py" in files
        assert all(n.startswith(f"{package}/") for n in files if not n.startswith("resources/"))
        for name, data in files.items():
            if name.endswith(".py"):
                text = data.decode()
                for other in ("fmus", "pythonfmu", "orchestrator"):
                    assert f"from {other}" not in text and f"import {other}" not in text, name


def test_the_bundle_carries_the_bytecode_of_its_sources(fmus):
    """Each module in the bundle beside bytecode of this Python, compiled from that very
    source (unchecked hash-based .pyc: its header holds the source's hash), so that an
    importer running this Python compiles none of it."""
    for model, path in fmus.items():
        with zipfile.ZipFile(path) as archive:
            _, files = carried_code(archive)
        sources = [n for n in files if n.endswith(".py") and not n.startswith("resources/")]
        assert len(sources) > 10, model
        for name in sources:
            pyc = files[name + "c"]
            assert pyc[:4] == importlib.util.MAGIC_NUMBER, name
            assert int.from_bytes(pyc[4:8], "little") == 0b01, name  # hash-based, unchecked
            assert pyc[8:16] == importlib.util.source_hash(files[name]), name


def test_a_bundle_imports_its_bytecode_and_the_source_under_another_python(tmp_path):
    """Python imports a bundle's module from its bytecode (a source edited after the build
    is not compiled), and from its source when the bytecode's magic number is another
    Python's."""
    info = zipfile.ZipInfo("pkg/__init__.py")
    built = bundle({"pkg/__init__.py": (info, b"WHICH = 'built'\n")})
    for magic, expected in ((None, "built"), (b"\x00\x00\r\n", "edited")):
        with zipfile.ZipFile(io.BytesIO(built)) as src:
            files = {n: src.read(n) for n in src.namelist()}
        files["pkg/__init__.py"] = b"WHICH = 'edited'\n"
        if magic:
            files["pkg/__init__.pyc"] = magic + files["pkg/__init__.pyc"][4:]
        path = tmp_path / f"{expected}.zip"
        with zipfile.ZipFile(path, "w") as dst:
            for name, data in files.items():
                dst.writestr(name, data)
        found = subprocess.run([sys.executable, "-I", "-c", "import sys; sys.path.insert(0, "
                                f"{str(path)!r}); import pkg; print(pkg.WHICH)"],
                               capture_output=True, text=True, check=True).stdout.strip()
        assert found == expected


def test_the_radiation_kernel_cache_is_shared_with_the_fmus(fmus, tmp_path):
    """The kernel's cache key takes the radiation module's source, the same in this
    process and in an FMU, which imports the module's bytecode: one kernel for both."""
    with zipfile.ZipFile(fmus["AcousticRadiator"]) as archive:
        package, _ = carried_code(archive)
        path = tmp_path / f"{package}.zip"
        path.write_bytes(archive.read(f"resources/{package}.zip"))
    found = subprocess.run([sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, "
                            f"{str(path)!r}); import {package}.physics.radiation as r; "
                            "print(r.__file__, r._SOURCE)"],
                           capture_output=True, text=True, check=True).stdout.split()
    assert found[0].endswith(".pyc")  # its bytecode imported
    assert found[1] == radiation._SOURCE


def test_the_slave_module_puts_the_bundle_on_the_path_after_its_docstring_and_future():
    source = b'"""doc\n"""\n\nfrom __future__ import annotations\n\n@d\nclass A:\n    pass\n'
    lines = _on_path(source, "pkg").decode().splitlines()
    assert lines[:4] == ['"""doc', '"""', "", "from __future__ import annotations"]
    assert lines[6].startswith("_sys.path.insert(0,") and lines[-3:] == ["@d", "class A:",
                                                                         "    pass"]


def test_every_order_one_after_another_in_a_clean_process(fmus, reference, tmp_path):
    orders = list(itertools.permutations(MODELS))
    saved = child(f"""
        for i, order in enumerate({orders!r}):
            for model in order:
                save(f"{{i}}-{{model}}", simulate(model))
        """, fmus, tmp_path)
    assert len(saved) == len(orders) * len(MODELS)
    for key, values in saved.items():
        model = key.split("-", 1)[1]
        assert np.array_equal(values, reference[model]), key
        assert np.abs(values).max() > 0, key


def test_side_by_side_and_two_plates_in_a_clean_process(fmus, reference, tmp_path):
    """All three instantiated at once and stepped in turn; then two ModalPlate instances
    with different impact points stepped together: each keeps its own state."""
    other = in_process(fmus["ModalPlate"], "ModalPlate", impact_x=0.5)
    saved = child("""
        from fmpy import read_model_description, extract
        from fmpy.fmi2 import FMU2Slave
        import shutil

        def open_fmu(model, name, **changes):
            md = read_model_description(PATHS[model])
            folder = extract(PATHS[model])
            refs = {v.name: v.valueReference for v in md.modelVariables}
            slave = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            slave.instantiate()
            stop, step, start = SETTINGS[model]
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            for key, value in {**start, **changes}.items():
                kind = md.modelVariables[[v.name for v in md.modelVariables].index(key)].type
                (slave.setInteger if kind == "Integer" else slave.setReal)([refs[key]], [value])
            slave.exitInitializationMode()
            outputs = [refs[n] for n in OUTPUTS[model]]
            return slave, folder, outputs, stop, step

        def together(opened, key):
            rows = {name: [] for name in opened}
            for name, (slave, _, outputs, stop, step) in opened.items():
                rows[name].append(slave.getReal(outputs))
            steps = {name: round(o[3] / o[4]) for name, o in opened.items()}
            for n in range(max(steps.values())):
                for name, (slave, _, outputs, stop, step) in opened.items():
                    if n < steps[name]:  # FMPy's communication points: n * step
                        slave.doStep(n * step, (n + 1) * step - n * step)
                        rows[name].append(slave.getReal(outputs))
            for name, (slave, folder, *_) in opened.items():
                slave.terminate()
                slave.freeInstance()
                shutil.rmtree(folder, ignore_errors=True)
                save(f"{key}-{name}", np.array(rows[name]))

        together({m: open_fmu(m, m) for m in SETTINGS}, "side")
        together({"near": open_fmu("ModalPlate", "near"),
                  "far": open_fmu("ModalPlate", "far", impact_x=0.5)}, "plates")
        """, fmus, tmp_path)
    for model in MODELS:
        assert np.array_equal(saved[f"side-{model}"], reference[model]), model
    assert np.array_equal(saved["plates-near"], reference["ModalPlate"])
    assert np.array_equal(saved["plates-far"], other)
    assert not np.array_equal(other, reference["ModalPlate"])


def test_a_host_with_its_own_pythonfmu_runs_the_fmus_unchanged(fmus, reference, tmp_path):
    """A stand-in pythonfmu (another version's API) imported by the host first."""
    host = tmp_path / "host"
    (host / "pythonfmu").mkdir(parents=True)
    (host / "pythonfmu" / "__init__.py").write_text(
        "__version__ = '0.6.3'\n"
        "class Fmi2Slave:\n"
        "    def setup_experiment(self, start_time):\n"
        "        raise RuntimeError('the host pythonfmu ran inside an FMU')\n")
    saved = child("""
        import pythonfmu
        assert pythonfmu.__version__ == "0.6.3"
        for model in SETTINGS:
            save(model, simulate(model))
        assert pythonfmu.__version__ == "0.6.3"
        """, fmus, tmp_path, host_path=host)
    for model in MODELS:
        assert np.array_equal(saved[model], reference[model]), model
