"""Fixtures: the project's FMUs, built from source when missing or stale, and the
environment an FMI tool outside Python runs them in."""

import contextlib
import io
import shlex
import subprocess

import pytest

from orchestrator.cli import main
from orchestrator.cosim.slave import Slave
from orchestrator.impact.fmus import ensure_fmu


@pytest.fixture(scope="session")
def fmu():
    """fmu(model) -> path of the built FMU (SphereContact, ModalPlate, AcousticRadiator)."""
    return ensure_fmu


@pytest.fixture
def open_slave(fmu):
    """open_slave(model, **parameters) -> an initialised Slave, closed after the test."""
    opened = []

    def make(model, name=None, initialize=True, **parameters):
        slave = Slave(fmu(model), name or model.lower())
        opened.append(slave)
        slave.set_values(parameters)
        if initialize:
            slave.initialize(0.0)
        return slave

    yield make
    for slave in opened:
        slave.close()


@pytest.fixture(scope="session")
def environment(tmp_path_factory) -> dict[str, str]:
    """This process's environment after the lines ``impactnoise fmi-env`` prints, as a
    shell runs them."""
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert main(["fmi-env"]) == 0
    lines = tmp_path_factory.mktemp("env") / "env.sh"
    lines.write_text(buffer.getvalue())
    shell = subprocess.run(["sh", "-c", f". {shlex.quote(str(lines))} && env -0"],
                           capture_output=True, check=True)
    return dict(item.split("=", 1) for item in shell.stdout.decode().split("\0") if "=" in item)
