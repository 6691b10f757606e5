"""Build FMUs from source into a folder git ignores: FMI 2.0 (pythonfmu) and FMI 3.0
(pythonfmu3) variants of the same slave classes.

An FMU is described by an ``FmuSpec``: its slave module and the files it carries.
``ensure_fmus()`` rebuilds any FMU that is missing or older than a file it is made of;
``impactnoise build-fmus --force`` rebuilds all. The build folder is
$IMPACTNOISE_BUILD_DIR, else build/fmus beside the fmus package; the FMI 2.0 FMUs are
in it, the FMI 3.0 ones in its ``fmi3`` folder.

An FMI 3.0 FMU carries the same package as the FMI 2.0 one plus ``_fmi_version.py``
(which makes ``fmus.fmi_slave`` take pythonfmu3's Fmi3Slave as the base) and a slave
module of two lines naming the class for pythonfmu3 (``FMI3_SLAVE``). Its model
description is made in a fresh interpreter, where ``fmus`` is that package.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from fmus.fmi_slave import FAILED_FLAG

from .bundle import self_contain
from .shim import install_error_shim, install_fmi3_shim

BUILD = Path(__file__).resolve().parent
PACKAGE = BUILD.parent  # the fmus package
OPTIONS = {  # written into the CoSimulation element of modelDescription.xml
    "needsExecutionTool": "false",
    "canGetAndSetFMUstate": "true",
    "canHandleVariableCommunicationStepSize": "true",
}
OPTIONS3 = {**{k: v for k, v in OPTIONS.items() if k != "canGetAndSetFMUstate"},
            "canGetAndSetFMUState": "true"}  # FMI 3.0 spells it with a capital S
FMI_VERSIONS = (2, 3)
FMI3_SLAVE = '''"""{model} for FMI 3.0: the class of {module} over pythonfmu3."""
from pythonfmu3 import Fmi3Slave
from {module} import {model} as _Declared
class {model}(_Declared, Fmi3Slave):
    """{model}, its variables as {module} declares them."""
'''
_BUILD3 = """import sys
from pythonfmu3.builder import FmuBuilder
script, dest, package, *options = sys.argv[1:]
options = dict(option.split("=", 1) for option in options)
print(FmuBuilder.build_FMU(script, dest=dest, project_files=[package], **options))
"""


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: its model identifier, the module of its slave class (named after the
    model) and what it carries: (source file or folder, its path in the FMU's package)."""

    model: str
    module: str
    carried: tuple[tuple[Path, str], ...]

    @property
    def slave(self) -> Path:
        """The slave module's file, which pythonfmu's builder reads."""
        found = importlib.util.find_spec(self.module)
        if found is None or found.origin is None:
            raise ModuleNotFoundError(f"{self.model}: no module {self.module}")
        return Path(found.origin)

    def sources(self) -> list[Path]:
        """The .py and .c files the FMU is made of (what it carries and the build tools)."""
        roots = [source for source, _ in self.carried] + [BUILD]
        return sorted({f for root in roots for f in ([root] if root.is_file() else root.rglob("*"))
                       if f.suffix in {".py", ".c"} and "__pycache__" not in f.parts})


_MODELS = {"SphereContact": "sphere_contact", "ModalPlate": "modal_plate",
           "AcousticRadiator": "acoustic_radiator", "LmsController": "lms_controller",
           "SphereRadiator": "sphere_radiator"}
SLAVE_PACKAGE = (  # what each of the project's slaves imports at run time
    *((PACKAGE / name, name) for name in ("__init__.py", "fmi_slave.py", "physics", "control")),
    *((PACKAGE / f"{module}.py", f"{module}.py") for module in _MODELS.values()))
SPECS = {model: FmuSpec(model, f"fmus.{module}", SLAVE_PACKAGE)
         for model, module in _MODELS.items()}


def build_dir() -> Path:
    return Path(os.environ.get("IMPACTNOISE_BUILD_DIR", PACKAGE.parent / "build" / "fmus"))


def fmu_path(model: str, fmi_version: int = 2) -> Path:
    """Where the FMU of ``model`` (a model identifier) is built for ``fmi_version``
    (2: build_dir()/<model>.fmu, 3: build_dir()/fmi3/<model>.fmu)."""
    _check_version(fmi_version)
    folder = build_dir() if fmi_version == 2 else build_dir() / "fmi3"
    return folder / f"{model}.fmu"


def _check_version(fmi_version: int) -> None:
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version = {fmi_version!r}: allowed "
                         f"{', '.join(map(str, FMI_VERSIONS))}")


def _stage_package(folder: Path, spec: FmuSpec) -> Path:
    """A copy of what the FMU's slave imports at run time, as the package ``fmus``."""
    staged = folder / "fmus"
    for source, name in spec.carried:
        if source.is_dir():
            shutil.copytree(source, staged / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (staged / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, staged / name)
    return staged


def build_fmu(spec: FmuSpec, fmi_version: int = 2) -> Path:
    """Build one FMU for ``fmi_version`` and return its path (FMI 2.0 on Linux x86-64: the
    error shim is built for it)."""
    if fmi_version == 3:
        return _build_fmi3(spec)
    from pythonfmu.builder import FmuBuilder  # only to build: most processes never do

    dest = fmu_path(spec.model)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="impactnoise_fmu_") as temp:
        package = _stage_package(Path(temp) / "stage", spec)
        path = list(sys.path)
        try:
            built = Path(FmuBuilder.build_FMU(spec.slave, dest=temp, project_files=[package],
                                              **OPTIONS))
        finally:  # the builder leaves the slave's folder on sys.path, shadowing packages
            sys.path[:] = path
        self_contain(built, spec.model)
        install_error_shim(built, build_dir() / "shim", failure_flag=FAILED_FLAG)
        built.replace(dest)
    return dest


def _build_fmi3(spec: FmuSpec) -> Path:
    """Build the FMI 3.0 FMU of ``spec`` with pythonfmu3, its exit shim in front of
    pythonfmu3's binary (Linux x86-64; docs/fmus/README.md, "FMI 3.0")."""
    dest = fmu_path(spec.model, 3)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="impactnoise_fmu3_") as temp:
        stage = Path(temp) / "stage"
        package = _stage_package(stage, spec)
        (package / "_fmi_version.py").write_text(
            '"""This package was built into an FMI 3.0 FMU (fmus/build/builder.py)."""\n'
            "FMI_VERSION = 3\n")
        script = stage / f"{spec.model}.py"
        script.write_text(FMI3_SLAVE.format(model=spec.model, module=spec.module))
        environment = {**os.environ, "PYTHONPATH": str(stage)}
        command = [sys.executable, "-c", _BUILD3, str(script), temp, str(package),
                   *(f"{key}={value}" for key, value in OPTIONS3.items())]
        done = subprocess.run(command, cwd=stage, env=environment, capture_output=True,
                              text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"building the FMI 3.0 FMU {spec.model} failed:\n{done.stderr}")
        built = Path(done.stdout.strip().splitlines()[-1])
        self_contain(built, spec.model)
        install_fmi3_shim(built, build_dir() / "shim")
        built.replace(dest)
    return dest


def is_stale(spec: FmuSpec, fmi_version: int = 2) -> bool:
    """Whether the FMU is missing or older than a file it is made of."""
    path = fmu_path(spec.model, fmi_version)
    return not path.exists() or path.stat().st_mtime < max(
        f.stat().st_mtime for f in spec.sources())


def ensure_fmu(spec: FmuSpec | str, force: bool = False, fmi_version: int = 2) -> Path:
    """The path of one FMU (a spec, or a model of SPECS) for ``fmi_version``, built first
    if stale or ``force``."""
    spec = SPECS[spec] if isinstance(spec, str) else spec
    if force or is_stale(spec, fmi_version):
        build_fmu(spec, fmi_version)
    return fmu_path(spec.model, fmi_version)


def ensure_fmus(specs: Iterable[FmuSpec] = SPECS.values(), force: bool = False,
                fmi_version: int = 2) -> dict[str, Path]:
    """Paths of the FMUs of ``specs`` for ``fmi_version``, building those that are stale
    (or all, ``force``)."""
    return {spec.model: ensure_fmu(spec, force, fmi_version) for spec in specs}
