"""Fixtures: the project's FMUs, built from source when missing or stale."""

import pytest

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
