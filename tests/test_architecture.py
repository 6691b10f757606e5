"""The house plan holds: import contracts kept, and broken by a forbidden import; an FMU
is stale only when a file it is made of changes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fmus.build import FmuSpec, build_fmu, fmu_path, is_stale
from orchestrator.impact.fmus import SPECS

ROOT = Path(__file__).resolve().parent.parent
LINT = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))


def lint(tree: Path) -> subprocess.CompletedProcess:
    """lint-imports on the packages of ``tree`` with the repository's contracts."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([LINT, "--config", str(tree / "pyproject.toml"), "--no-cache"],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the packages and the contracts, free to be broken."""
    for name in ("fmus", "orchestrator"):
        shutil.copytree(ROOT / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy2(ROOT / "pyproject.toml", tmp_path)
    return tmp_path


def test_the_contracts_are_kept(tree):
    result = lint(tree)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize("module, line, contract", [
    ("fmus/physics/plate.py", "import orchestrator.cli", "fmus never imports orchestrator"),
    ("orchestrator/cosim/ssp.py", "from orchestrator.impact import run",
     "orchestrator's layers import downward only"),
    ("orchestrator/cosim/local.py", "import fmus.fmi_slave",
     "the generic master knows nothing of the impact models"),
    ("fmus/control/lms.py", "import pythonfmu", "the physics and control models are pure numpy"),
    ("orchestrator/study/report.py", "from . import thesis",
     "no import cycle between sibling modules"),
])
def test_a_forbidden_import_breaks_its_contract(tree, module, line, contract):
    with open(tree / module, "a") as source:
        source.write(f"\n{line}  # noqa\n")
    result = lint(tree)
    assert result.returncode != 0
    assert f"{contract} BROKEN" in result.stdout, result.stdout


def test_an_import_under_type_checking_still_counts(tree):
    with open(tree / "orchestrator/cosim/manipulators.py", "a") as source:
        source.write("\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                     "    from .algorithms import SystemInstance  # noqa\n")
    with open(tree / "orchestrator/cosim/algorithms.py", "a") as source:
        source.write("\nfrom . import manipulators  # noqa\n")
    result = lint(tree)
    assert "no import cycle between sibling modules BROKEN" in result.stdout, result.stdout


def test_the_fmus_carry_what_they_import_and_not_the_command_line():
    cli = ROOT / "orchestrator" / "cli.py"
    for spec in SPECS.values():
        sources = spec.sources()
        assert spec.slave in sources
        assert cli not in sources
        assert not any("study" in p.parts or "sweep" in p.parts for p in sources)
    assert ROOT / "orchestrator" / "impact" / "multirate.py" in SPECS["ImpactSystem"].sources()
    assert not any("orchestrator" in p.parts for p in SPECS["ModalPlate"].sources())


def test_an_fmu_is_stale_only_when_a_file_it_is_made_of_is_newer(tmp_path, monkeypatch):
    monkeypatch.setenv("IMPACTNOISE_BUILD_DIR", str(tmp_path))
    spec: FmuSpec = SPECS["ModalPlate"]
    assert is_stale(spec)  # missing
    built = tmp_path / "ModalPlate.fmu"
    built.write_bytes(b"")
    newest = max(p.stat().st_mtime for p in spec.sources())
    os.utime(built, (newest + 10, newest + 10))
    assert not is_stale(spec)
    for edited, stale in ((ROOT / "orchestrator" / "cli.py", False),
                          (ROOT / "orchestrator" / "study" / "report.py", False),
                          (ROOT / "fmus" / "physics" / "plate.py", True),
                          (ROOT / "fmus" / "build" / "bundle.py", True)):
        before = edited.stat()
        try:
            os.utime(edited, (newest + 20, newest + 20))  # as an edit would leave it
            assert is_stale(spec) is stale, edited
        finally:
            os.utime(edited, ns=(before.st_atime_ns, before.st_mtime_ns))


def test_each_fmi_version_of_an_fmu_is_stale_on_its_own(tmp_path, monkeypatch):
    """FMI 2.0 in the build folder, FMI 3.0 in its fmi3/ folder; each missing or older than
    a file of the one slave description they share is rebuilt."""
    monkeypatch.setenv("IMPACTNOISE_BUILD_DIR", str(tmp_path))
    spec: FmuSpec = SPECS["ModalPlate"]
    assert (fmu_path(spec.model), fmu_path(spec.model, 3)) == (
        tmp_path / "ModalPlate.fmu", tmp_path / "fmi3" / "ModalPlate.fmu")
    newest = max(p.stat().st_mtime for p in spec.sources())
    built = fmu_path(spec.model)
    built.write_bytes(b"")
    os.utime(built, (newest + 10, newest + 10))
    assert not is_stale(spec, 2) and is_stale(spec, 3)
    fmu_path(spec.model, 3).parent.mkdir()
    fmu_path(spec.model, 3).write_bytes(b"")
    os.utime(fmu_path(spec.model, 3), (newest + 10, newest + 10))
    assert not is_stale(spec, 3)
    edited = ROOT / "fmus" / "fmi_slave.py"
    before = edited.stat()
    try:
        os.utime(edited, (newest + 20, newest + 20))
        assert is_stale(spec, 2) and is_stale(spec, 3)
    finally:
        os.utime(edited, ns=(before.st_atime_ns, before.st_mtime_ns))
    with pytest.raises(ValueError, match="fmi_version = 4: allowed 2, 3"):
        fmu_path(spec.model, 4)


def test_building_an_fmu_leaves_sys_path_as_it_was(tmp_path, monkeypatch):
    """pythonfmu's builder puts the slave's folder on sys.path: orchestrator/impact there
    would shadow the fmus package in every process forked after."""
    monkeypatch.setenv("IMPACTNOISE_BUILD_DIR", str(tmp_path))
    before = list(sys.path)
    build_fmu(SPECS["ImpactSystem"])
    assert sys.path == before
