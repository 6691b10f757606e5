"""Build the project's FMUs from source (pythonfmu), into a folder git ignores.

``ensure_fmus()`` rebuilds any FMU that is missing or older than its sources; the
command ``impactnoise build-fmus`` forces a rebuild. The build folder is
$IMPACTNOISE_BUILD_DIR, else build/fmus beside the fmus package.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from pythonfmu.builder import FmuBuilder

from fmus.fmi_slave import FAILED_FLAG
from fmus.shim import install_error_shim

PACKAGE = Path(__file__).resolve().parent
SLAVES = {  # model identifier -> slave script
    "SphereContact": PACKAGE / "sphere_contact.py",
    "ModalPlate": PACKAGE / "modal_plate.py",
    "AcousticRadiator": PACKAGE / "acoustic_radiator.py",
    "LmsController": PACKAGE / "lms_controller.py",
}
PACKAGES = ("physics", "control")  # subpackages the slaves import at run time
OPTIONS = {  # written into the CoSimulation element of modelDescription.xml
    "needsExecutionTool": "false",
    "canGetAndSetFMUstate": "true",
    "canHandleVariableCommunicationStepSize": "true",
}


def build_dir() -> Path:
    return Path(os.environ.get("IMPACTNOISE_BUILD_DIR", PACKAGE.parent / "build" / "fmus"))


def fmu_path(model: str) -> Path:
    """Where the FMU of ``model`` (a key of SLAVES) is built."""
    return build_dir() / f"{model}.fmu"


def _newest_source() -> float:
    files = [f for f in PACKAGE.rglob("*") if f.suffix in {".py", ".c"}]
    return max(f.stat().st_mtime for f in files)


def _stage_package(folder: Path) -> Path:
    """A copy of what the slaves import at run time: the slave modules and PACKAGES."""
    staged = folder / "fmus"
    for name in PACKAGES:
        shutil.copytree(PACKAGE / name, staged / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("__init__.py", "fmi_slave.py", *(s.name for s in SLAVES.values())):
        shutil.copy2(PACKAGE / name, staged / name)
    return staged


def build_fmu(model: str) -> Path:
    """Build one FMU and return its path (Linux x86-64: the error shim is built for it)."""
    dest = fmu_path(model)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="impactnoise_fmu_") as temp:
        package = _stage_package(Path(temp) / "stage")
        built = Path(FmuBuilder.build_FMU(SLAVES[model], dest=temp, project_files=[package],
                                          **OPTIONS))
        install_error_shim(built, build_dir() / "shim", failure_flag=FAILED_FLAG)
        built.replace(dest)
    return dest


def ensure_fmu(model: str, force: bool = False) -> Path:
    """The path of one FMU, built first if missing or stale (or if ``force``)."""
    path = fmu_path(model)
    if force or not path.exists() or path.stat().st_mtime < _newest_source():
        build_fmu(model)
    return path


def ensure_fmus(force: bool = False) -> dict[str, Path]:
    """Paths of all FMUs, building those that are missing or stale (or all, ``force``)."""
    return {model: ensure_fmu(model, force) for model in SLAVES}
