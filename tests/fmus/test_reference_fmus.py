"""The Modelica Association's Reference FMUs, FMI 2.0 and FMI 3.0, through ``impactnoise
simulate`` (the generic master, its default experiment and step), against their reference
outputs. They are found in ../shared/tools/reference-fmus (or $IMPACTNOISE_REFERENCE_FMUS);
the tests skip, saying so, where it is absent."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_FMUS = Path(os.environ.get("IMPACTNOISE_REFERENCE_FMUS",
                                     ROOT.parent / "shared" / "tools" / "reference-fmus"))
MODELS = ("BouncingBall", "Dahlquist", "VanDerPol", "Stair")

pytestmark = pytest.mark.skipif(
    not (REFERENCE_FMUS / "references").is_dir(),
    reason=f"the Reference FMUs are not at {REFERENCE_FMUS} (set $IMPACTNOISE_REFERENCE_FMUS "
           f"to the folder holding fmi2/, fmi3/ and references/)")


def _table(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as file:
        rows = list(csv.reader(file))
    return rows[0], np.array([[float(v) for v in row] for row in rows[1:]])


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
@pytest.mark.parametrize("model", MODELS)
def test_a_reference_fmu_simulates_to_its_reference_output(model, version, tmp_path,
                                                           capsys):
    fmu = REFERENCE_FMUS / version / f"{model}.fmu"
    assert main(["simulate", str(fmu), "-o", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    if model == "Stair":  # it asks to terminate at 9 s, where its reference ends
        assert "Stair asks to terminate at t = 9.0 s" in printed
    names, reference = _table(REFERENCE_FMUS / "references" / f"{model}_out.csv")
    header, ours = _table(tmp_path / "out" / "results.csv")
    columns = [header.index(f"{model}.{name}") for name in names[1:]]
    rows = [int(np.argmin(np.abs(ours[:, 0] - t))) for t in reference[:, 0]]
    assert np.allclose(ours[rows, 0], reference[:, 0], rtol=0.0, atol=1e-9)
    assert ours[-1, 0] == pytest.approx(reference[-1, 0], abs=1e-9)  # no more, no fewer
    assert np.allclose(ours[np.ix_(rows, columns)], reference[:, 1:], rtol=1e-9, atol=1e-12)
