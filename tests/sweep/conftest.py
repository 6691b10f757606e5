"""A 5 x 5 placement sweep at reduced size, run as users run it, shared by the sweep tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PLACEMENT = """\
[sweep]
kind = "placement"
name = "placement-5x5"
workers = 2

[placement]
size = "quick"
grid = [5, 5]
"""


def impactnoise(*args: str | Path, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """The ``impactnoise`` command of this checkout in a new process."""
    return subprocess.run([sys.executable, "-c", "import sys; from orchestrator.cli import main; "
                           "sys.exit(main())", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="session")
def placement_sweep(tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    """(sweep file, results folder, the finished command) of the 5 x 5 sweep, 3 impacts."""
    where = tmp_path_factory.mktemp("placement")
    sweep = where / "placement.toml"
    sweep.write_text(PLACEMENT)
    done = impactnoise("sweep", sweep, "-o", where / "out")
    assert done.returncode == 0, done.stderr
    return sweep, where / "out", done


@pytest.fixture(scope="session")
def placement_sets(placement_sweep, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """(results folder, the finished command) of the same sweep with the best sets of up to
    3 points searched, from the 5 x 5 sweep's basis (``shared/`` is what a resumed sweep
    reads)."""
    _, out, _ = placement_sweep
    where = tmp_path_factory.mktemp("placement-sets")
    sweep = where / "placement.toml"
    sweep.write_text(PLACEMENT.replace('name = "placement-5x5"', 'name = "placement-sets"')
                     + "actuators = 3\n")
    (where / "out" / "shared").mkdir(parents=True)
    shutil.copy(out / "shared" / "basis.npz", where / "out" / "shared" / "basis.npz")
    done = impactnoise("sweep", sweep, "-o", where / "out")
    assert done.returncode == 0, done.stderr
    return where / "out", done
