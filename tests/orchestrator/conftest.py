"""Session fixtures: the test FMUs of tests/fixtures built once with pythonfmu."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pythonfmu.builder import FmuBuilder

from fmus.build import build_dir
from fmus.build.shim import install_error_shim
from orchestrator.cosim.ssp import Component, Connection, System

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
SOURCES = {"Mass": "mass.py", "SpringDamper": "spring_damper.py", "Faulty": "faulty.py",
           "Counter": "counter.py", "Stopper": "stopper.py"}

# mass-spring-damper parameters: m [kg], k [N/m], c [N s/m], x0 [m], v0 [m/s]
M, K, C, X0, V0 = 1.0, 10.0, 0.5, 1.0, 0.0


@pytest.fixture(scope="session")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Model identifier -> built .fmu path (Faulty with the error shim, as ours are)."""
    dest = tmp_path_factory.mktemp("fmus")
    paths = {
        name: Path(
            FmuBuilder.build_FMU(
                FIXTURES / script,
                dest=dest,
                needsExecutionTool="false",
                canGetAndSetFMUstate="true",
            )
        )
        for name, script in SOURCES.items()
    }
    install_error_shim(paths["Faulty"], build_dir() / "shim", failure_flag=0)
    return paths


@pytest.fixture
def msd_system(fmus: dict[str, Path]) -> System:
    """The mass-spring-damper split into a mass FMU and a spring-damper FMU."""
    return System(
        name="msd",
        components=[
            Component("mass", fmus["Mass"], {"m": M, "x0": X0, "v0": V0}),
            Component("spring", fmus["SpringDamper"], {"k": K, "c": C}),
        ],
        connections=[
            Connection.parse("mass.x", "spring.x"),
            Connection.parse("mass.v", "spring.v"),
            Connection.parse("spring.F", "mass.F"),
        ],
        base_step_size=1e-3,
    )


@pytest.fixture
def msd_exact():
    """The analytic position x(t) [m] of the underdamped m x'' + c x' + k x = 0."""
    return _msd_exact


def _msd_exact(t: np.ndarray) -> np.ndarray:
    wn = np.sqrt(K / M)
    zeta = C / (2.0 * np.sqrt(K * M))
    sigma, wd = zeta * wn, wn * np.sqrt(1.0 - zeta**2)
    return np.exp(-sigma * t) * (X0 * np.cos(wd * t) + (V0 + sigma * X0) / wd * np.sin(wd * t))
