"""The manifest of a run: what produced a result folder, written as manifest.json.

It holds the scenario as given (the file's tables) and as resolved (every setting
and parameter, defaults included: what a replay runs), the algorithm's settings and
whether the run went through FMI or in process, the project's version and git commit
("unknown" outside a checkout), a digest of its code, each component's FMU (model,
GUID, source digest: see ``fmus.build.source_digest``), and the versions of Python,
numpy, scipy, fmpy and pythonfmu and the platform. ``changes`` lists how a manifest
differs from the code, FMUs and environment of this process; ``fmu_differences`` says,
per component, how its FMU record differs from the FMU a replay runs.
"""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
import tomllib
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from fmus.build import source_digest
from orchestrator.cosim.ssp import System, model_description

from .multirate import ImpactAlgorithm
from .scenario import Scenario

MANIFEST = "manifest.json"
FORMAT = 1  # manifest layout version
UNKNOWN = "unknown"
PACKAGES = ("numpy", "scipy", "fmpy", "pythonfmu")
ALGORITHM_SETTINGS = ("macro_step", "fine_step", "always_fine", "lookahead", "predict")
ROOT = Path(__file__).resolve().parents[2]  # the repository or the installed tree


class ManifestError(ValueError):
    """A result folder whose manifest is missing or unreadable; the message says which."""


def run_manifest(scenario: Scenario, system: System, algorithm: ImpactAlgorithm,
                 in_process: bool, results: list[str]) -> dict:
    """The manifest of a run of ``scenario`` as ``system`` under ``algorithm``;
    ``results`` are the names of the series files the run writes."""
    return {
        "format": FORMAT,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "scenario": {"source": str(scenario.source) if scenario.source else None,
                     "given": scenario.given,
                     "resolved": tomllib.loads(scenario.resolved())},
        "algorithm": {"class": type(algorithm).__name__,
                      **{key: getattr(algorithm, key) for key in ALGORITHM_SETTINGS}},
        "execution": "in-process" if in_process else "fmi",
        "results": results,
        "project": project(),
        "fmus": {c.name: fmu_record(c.source) for c in system.components},
        "environment": environment(),
    }


def write_manifest(folder: Path, manifest: dict) -> Path:
    """Write ``manifest`` as folder/manifest.json (values JSON lacks, such as TOML dates,
    as text)."""
    path = folder / MANIFEST
    path.write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    return path


def read_manifest(folder: Path) -> dict:
    """The manifest of a result folder; ManifestError if missing, not JSON or incomplete."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise ManifestError(f"{path}: no such file; {folder} is not a result folder of "
                            f"impactnoise run, or one written before manifests were")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ManifestError(f"{path}: not valid JSON: {error}") from None
    missing = [key for key in ("format", "scenario", "algorithm", "execution", "results",
                               "project", "fmus", "environment") if key not in manifest]
    if missing:
        raise ManifestError(f"{path}: missing key(s) {missing}")
    if manifest["format"] != FORMAT:
        raise ManifestError(f"{path}: format = {manifest['format']!r}; this version reads "
                            f"format {FORMAT}")
    return manifest


def project() -> dict:
    """The project's version, git commit and whether its code has uncommitted changes
    (UNKNOWN outside a git checkout), and the digest of its code."""
    try:
        version = metadata.version("impactnoise")
    except metadata.PackageNotFoundError:
        version = UNKNOWN
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--", "fmus", "orchestrator")
    return {"version": version, "commit": commit or UNKNOWN,
            "modified": UNKNOWN if commit is None else bool(status),
            "code_digest": code_digest()}


def code_digest() -> str:
    """SHA-256 of the project's code (its .py and .c files under fmus/ and orchestrator/:
    names and contents)."""
    digest = hashlib.sha256()
    for path in project_sources():
        digest.update(path.relative_to(ROOT).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def project_sources() -> list[Path]:
    """The .py and .c files of the packages fmus and orchestrator, sorted."""
    return sorted(f for folder in (ROOT / "fmus", ROOT / "orchestrator") for f in folder.rglob("*")
                  if f.suffix in {".py", ".c"} and "__pycache__" not in f.parts)


def fmu_record(fmu: Path) -> dict:
    """Model identifier, GUID and source digest of a built FMU (its model description
    parsed once per process: the run parses it anyway)."""
    description = model_description(fmu)
    return {"model": description.coSimulation.modelIdentifier, "guid": description.guid,
            "source_digest": source_digest(fmu)}


def environment() -> dict:
    """Python, the numerical and FMI packages' versions, and the platform."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = UNKNOWN
    return {"python": platform.python_version(), **versions,
            "platform": platform.platform(), "machine": platform.machine()}


@dataclass(frozen=True)
class FmuDifference:
    """How a component's FMU record in a manifest differs from the FMU a replay runs.

    ``field`` is "model", "guid" or "source_digest" (``stored`` and ``current`` its two
    values), or "component" for a component in only one of them (the other value None).
    ``explained``: whether a rebuild or a change of the FMU's code since the run accounts
    for it. pythonfmu gives every build a new GUID, so a GUID difference is always one
    (a rebuild and an edited manifest look the same); the source digest names the FMU's
    code, so does a difference of it; a different model identifier is one only when the
    source digest differs too (the same code builds the same model)."""

    component: str
    model: str  # the model identifier now (the stored one if the component is gone)
    field: str
    stored: str | None
    current: str | None
    explained: bool

    def __str__(self) -> str:
        head = f"FMU of {self.component!r}"
        if self.field == "component":
            return (f"{head} ({self.model}): not in the manifest" if self.stored is None
                    else f"{head}: in the manifest, not in the system now")
        label = {"guid": "GUID", "source_digest": "source digest"}.get(self.field, self.field)
        line = f"{head} ({self.model}): {label} {self.stored} -> {self.current}"
        if self.field == "guid":
            line += " (every build gives an FMU a new GUID: rebuilt, or the manifest edited)"
        elif not self.explained:
            line += (" with the same source digest: the same code builds the same model, so "
                     "the manifest was edited or the FMU replaced")
        return line


def fmu_differences(manifest: dict, fmus: dict[str, Path]) -> list[FmuDifference]:
    """Each difference of the manifest's FMU records (``fmu_record``) from the component
    FMUs ``fmus`` a replay runs: per component, model, GUID, then source digest."""
    found: list[FmuDifference] = []
    stored_fmus = manifest["fmus"]
    for component, path in fmus.items():
        current = fmu_record(path)
        record = stored_fmus.get(component)
        if not isinstance(record, dict):
            found.append(FmuDifference(component, current["model"], "component", None,
                                       component, True))
            continue
        rebuilt_from_other_code = record.get("source_digest") != current["source_digest"]
        for key in ("model", "guid", "source_digest"):
            if record.get(key) != current[key]:
                found.append(FmuDifference(
                    component, current["model"], key, record.get(key), current[key],
                    key != "model" or rebuilt_from_other_code))
    for component in sorted(set(stored_fmus) - set(fmus)):
        record = stored_fmus[component]
        model = record.get("model", UNKNOWN) if isinstance(record, dict) else UNKNOWN
        found.append(FmuDifference(component, model, "component", component, None, True))
    return found


def changes(manifest: dict, fmus: dict[str, Path],
            fmu_found: list[FmuDifference] | None = None) -> tuple[list[str], list[str]]:
    """How ``manifest`` differs from now: (code and FMU changes, environment changes),
    each a list of lines. ``fmus`` are the component FMUs a replay runs; ``fmu_found``
    their ``fmu_differences`` if already known. FMU differences a rebuild or a code
    change explains are changes (a new GUID alone included); the others are not listed
    here (a replay names them as differences)."""
    code: list[str] = []
    then, now = manifest["project"], project()
    if then["code_digest"] != now["code_digest"]:
        code.append(f"code digest {then['code_digest'][:12]} -> {now['code_digest'][:12]} "
                    f"(commit {_short(then['commit'])} -> {_short(now['commit'])})")
    elif then["commit"] != now["commit"]:  # same code: only the history moved on
        code.append(f"commit {_short(then['commit'])} -> {_short(now['commit'])} "
                    f"(the code is the same)")
    if fmu_found is None:
        fmu_found = fmu_differences(manifest, fmus)
    code += [str(d) for d in fmu_found if d.explained]
    here = environment()
    env = [f"{key} {value} -> {here.get(key, UNKNOWN)}"
           for key, value in manifest["environment"].items() if here.get(key, UNKNOWN) != value]
    return code, env


def _short(commit: str) -> str:
    return commit[:12] if commit != UNKNOWN else commit


def _git(*args: str) -> str | None:
    """The output of a git command in the project's folder, None if git fails."""
    try:
        done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                              text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()
