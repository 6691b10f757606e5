"""The project's FMUs run in this process, without FMI (``cosim.local.LocalSlave``)."""

from __future__ import annotations

import importlib
from pathlib import Path

from orchestrator.cosim.errors import ModelError
from orchestrator.cosim.local import LocalSlave
from orchestrator.cosim.ssp import Component, model_description

from .fmus import SPECS


def local_slave(component: Component) -> LocalSlave:
    """The local model of a component whose source is one of the project's FMUs."""
    identifier = model_description(component.source).coSimulation.modelIdentifier
    if identifier not in SPECS:
        raise ModelError(f"{component.name}: {Path(component.source).name} is not one of the "
                         f"project's FMUs ({', '.join(SPECS)}); it cannot run in process")
    module = importlib.import_module(SPECS[identifier].module)
    return LocalSlave(getattr(module, identifier), component.name)
