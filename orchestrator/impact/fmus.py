"""The project's FMUs: the five model FMUs of ``fmus.build`` (FMI 2.0 and 3.0) and the
one-block ImpactSystem (FMI 2.0), which carries this application's master
(``impact_system``)."""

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


def ensure_fmus(force: bool = False, fmi_version: int = 2) -> dict[str, Path]:
    """Paths of all the project's FMUs for ``fmi_version``, building those that are stale
    (all, ``force``). FMI 3.0: the five model FMUs (ImpactSystem is FMI 2.0 only: it runs
    the models in process through ``LocalSlave``, which speaks FMI 2.0's scalars)."""
    specs = SPECS.values() if fmi_version == 2 else build.SPECS.values()
    return build.ensure_fmus(specs, force, fmi_version)
