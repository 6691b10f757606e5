"""The project's FMUs: the five model FMUs of ``fmus.build`` and the one-block
ImpactSystem, which carries this application's master (``impact_system``)."""

from __future__ import annotations

from pathlib import Path

from fmus import build
from fmus.build import FmuSpec

ORCHESTRATOR = Path(__file__).resolve().parent.parent
IMPACT_SYSTEM = FmuSpec("ImpactSystem", "orchestrator.impact.impact_system", (
    *build.builder.SLAVE_PACKAGE,
    (build.builder.BUILD, "build"),  # the system's wiring finds the FMUs it describes
    (ORCHESTRATOR / "__init__.py", "orchestrator/__init__.py"),
    (ORCHESTRATOR / "cosim", "orchestrator/cosim"),
    (ORCHESTRATOR / "impact", "orchestrator/impact"),
))
SPECS = {**build.SPECS, IMPACT_SYSTEM.model: IMPACT_SYSTEM}


def ensure_fmu(model: str, force: bool = False) -> Path:
    """The path of the FMU of ``model`` (a key of SPECS), built first if stale."""
    return build.ensure_fmu(SPECS[model], force)


def ensure_fmus(force: bool = False) -> dict[str, Path]:
    """Paths of all the project's FMUs, building those that are stale (all, ``force``)."""
    return build.ensure_fmus(SPECS.values(), force)
