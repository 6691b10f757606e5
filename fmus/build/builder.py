"""Build FMUs from source (pythonfmu) into a folder git ignores.

An FMU is described by an ``FmuSpec``: its slave module and the files it carries.
``ensure_fmus()`` rebuilds any FMU that is missing or older than a file it is made of;
``impactnoise build-fmus --force`` rebuilds all. The build folder is
$IMPACTNOISE_BUILD_DIR, else build/fmus beside the fmus package.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from fmus.fmi_slave import FAILED_FLAG

from .bundle import self_contain
from .shim import install_error_shim

BUILD = Path(__file__).resolve().parent
PACKAGE = BUILD.parent  # the fmus package
OPTIONS = {  # written into the CoSimulation element of modelDescription.xml
    "needsExecutionTool": "false",
    "canGetAndSetFMUstate": "true",
    "canHandleVariableCommunicationStepSize": "true",
}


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


def fmu_path(model: str) -> Path:
    """Where the FMU of ``model`` (a model identifier) is built."""
    return build_dir() / f"{model}.fmu"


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


def build_fmu(spec: FmuSpec) -> Path:
    """Build one FMU and return its path (Linux x86-64: the error shim is built for it)."""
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


def is_stale(spec: FmuSpec) -> bool:
    """Whether the FMU is missing or older than a file it is made of."""
    path = fmu_path(spec.model)
    return not path.exists() or path.stat().st_mtime < max(
        f.stat().st_mtime for f in spec.sources())


def ensure_fmu(spec: FmuSpec | str, force: bool = False) -> Path:
    """The path of one FMU (a spec, or a model of SPECS), built first if stale or ``force``."""
    spec = SPECS[spec] if isinstance(spec, str) else spec
    if force or is_stale(spec):
        build_fmu(spec)
    return fmu_path(spec.model)


def ensure_fmus(specs: Iterable[FmuSpec] = SPECS.values(), force: bool = False
                ) -> dict[str, Path]:
    """Paths of the FMUs of ``specs``, building those that are stale (or all, ``force``)."""
    return {spec.model: ensure_fmu(spec, force) for spec in specs}
