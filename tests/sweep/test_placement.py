"""The placement map against the thesis study's exact optimum, the FMU-identified secondary
path and the full co-simulation, at reduced size (the study's QUICK)."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from fmus.control.optimum import exact_optimum
from fmus.control.quadratic import QuadraticForm
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.study import cases, paths, thesis, verification
from orchestrator.study.identification import reduction_db
from orchestrator.study.modal_basis import REFERENCE, Basis, ModePath, modal_responses
from orchestrator.sweep.placement import BASIS_FILE

CASES = [(1, 4), (2, 1), (3, 2), (3, 3)]  # every impact and control position at least once


def rows(folder) -> dict[str, dict]:
    table = pq.read_table(folder / "results.parquet").to_pylist()
    return {row["case"]: row for row in table}


@pytest.fixture(scope="module")
def study():
    return thesis.prepare("correct", cases.QUICK, CASES, say=lambda _: None)


def at_point(impact: int, x: float, y: float):
    """The thesis case scenario of ``impact`` with the control force at (x, y) m."""
    given = thesis.case_scenario(cases.QUICK, "correct", impact, impact).given
    given = {table: dict(values) for table, values in given.items()}
    given["plate"].update(control_x=x, control_y=y)
    return scenario_from_dict(given)


def test_sweep_writes_every_case_its_table_and_a_map_per_impact(placement_sweep):
    _, out, done = placement_sweep
    table = rows(out)
    assert len(table) == 3 * (25 + 4)
    assert sum(line.startswith("[") for line in done.stdout.splitlines()) == len(table)
    for case, row in table.items():
        record = json.loads((out / "cases" / case / "case.json").read_text())
        assert record["row"] == {k: v for k, v in row.items() if k != "case"}
        assert set(record["files"]) == {"record.npy"}
        record = np.load(out / "cases" / case / "record.npy")
        assert record.size == round(cases.QUICK.record / 2e-4)
        assert math.isclose(float(np.abs(record).max()), row["force_peak_n"])
        assert row["reduction_db"] <= 0.0  # x = 0 is a candidate: never louder
    for impact in (1, 2, 3):
        assert (out / f"placement-impact-{impact}.png").read_bytes()[:4] == b"\x89PNG"


def test_best_point_is_where_the_force_meets_the_impact(placement_sweep):
    """Collocated control cancels the impact's own modal forcing: the deepest reduction,
    by far (QUICK: about -20 dB against at most -5 dB elsewhere)."""
    _, out, _ = placement_sweep
    best = {int(k): v for k, v in json.loads((out / "best.json").read_text()).items()}
    table = rows(out)
    for impact, (x, y) in cases.IMPACTS.items():
        assert (best[impact]["x_m"], best[impact]["y_m"]) == pytest.approx((x, y))
        others = [r["reduction_db"] for r in table.values() if r["impact"] == impact
                  and math.dist((r["x_m"], r["y_m"]), (x, y)) > 0.1]
        assert best[impact]["reduction_db"] < min(others) - 10.0


def test_map_at_control_positions_is_the_study_exact_optimum(placement_sweep, study, tmp_path):
    """``impactnoise study thesis``'s exact optimum (run_case) for the same cases."""
    _, out, _ = placement_sweep
    table = rows(out)
    for impact, control in CASES:
        case = thesis.run_case(study, impact, control, tmp_path)
        mapped = table[f"impact-{impact}-control-{control}"]["reduction_db"]
        assert abs(mapped - case.row()["exact_optimum_db"]) < 0.01, (impact, control)


def test_modal_sum_is_the_fmu_identified_path_at_a_grid_point(placement_sweep, study):
    """At a grid point: T and b of the modal sum equal those of the secondary path
    identified there by the plate and radiator FMUs, and so does the optimum's reduction."""
    _, out, _ = placement_sweep
    basis = Basis.load(out / "shared" / BASIS_FILE)
    row = rows(out)["impact-2-grid-001-003"]
    scenario = at_point(2, row["x_m"], row["y_m"])
    secondary = paths.radiate(scenario, paths.secondary_history(scenario))
    direct = QuadraticForm.from_channels(
        paths.channels(study.primary[2], secondary, study.origin[2]), basis.length)
    modal = basis.form(2, row["x_m"], row["y_m"])
    np.testing.assert_allclose(modal.column, direct.column, rtol=0,
                               atol=1e-10 * abs(direct.column).max())
    np.testing.assert_allclose(modal.linear, direct.linear, rtol=0,
                               atol=1e-10 * abs(direct.linear).max())
    optimum = exact_optimum(direct, 0)
    assert abs(reduction_db(direct.energy(optimum), float(direct.e0.sum()))
               - row["reduction_db"]) < 1e-6


def test_a_mode_alone_is_two_node_components_of_the_radiator_pressures():
    """A mode's radiated pressures at the G quadrature nodes: two components rebuild them
    to round-off; the pressures of every mode at once need more, and keep them."""
    reference = thesis.case_scenario(cases.QUICK, "correct", 1, REFERENCE)
    responses = modal_responses(reference)
    count = responses.q.shape[1]

    def factored(modes: slice) -> ModePath:
        q = np.zeros((responses.q.shape[0], len(paths.MODAL_OUTPUTS) // 2))
        v = np.zeros_like(q)
        q[:, modes], v[:, modes] = responses.q[:, modes], responses.v[:, modes]
        pressures = paths.radiate(reference, paths.ModalHistory(responses.sample_period, q, v))
        path = ModePath.of(pressures)
        rebuilt = np.einsum("ga,ran->rng", path.basis, path.coefficients)
        np.testing.assert_allclose(rebuilt, pressures.nodes, rtol=0,
                                   atol=1e-13 * np.abs(pressures.nodes).max())
        return path

    assert factored(slice(3, 4)).basis.shape[1] == 2
    assert factored(slice(0, count)).basis.shape[1] > 2


def test_grid_points_hold_in_the_full_cosimulation(placement_sweep, study, tmp_path):
    """The map's optimum played in the impact co-simulation (the contact responds to the
    force) at two grid points away from the impact: the map's value within 0.05 dB."""
    _, out, _ = placement_sweep
    uncontrolled = study.uncontrolled[1].result.summary["radiated_energy_j"]
    for case in ("impact-1-grid-001-001", "impact-1-grid-003-002"):
        row = rows(out)[case]
        record = np.load(out / "cases" / case / "record.npy")
        origin = round(row["record_start_s"] / 2e-4)
        assert origin == study.origin[1]
        run = verification.coupled(at_point(1, row["x_m"], row["y_m"]), record, origin,
                                   uncontrolled, tmp_path / case, pressures=False)
        assert abs(run.reduction_db - row["reduction_db"]) < 0.05, case


@pytest.mark.slow
def test_full_size_map_holds_against_the_study_and_the_cosimulation(tmp_path):
    """Full size (1 s records, 513 receivers): at control position 4 the map is the study's
    exact optimum; at a point off the thesis's positions, the co-simulation playing the
    map's optimum gives the map's value within 0.1 dB."""
    from .conftest import impactnoise

    sweep = tmp_path / "placement.toml"
    sweep.write_text('[sweep]\nkind = "placement"\nworkers = 2\n[placement]\ngrid = [0, 0]\n'
                     'impacts = [1]\npoints = [[0.2, 0.5]]\n')
    done = impactnoise("sweep", sweep, "-o", tmp_path / "out")
    assert done.returncode == 0, done.stderr
    table = rows(tmp_path / "out")
    study = thesis.prepare("correct", cases.FULL, [(1, 4)], say=lambda _: None)
    case = thesis.run_case(study, 1, 4, tmp_path / "study")
    assert abs(table["impact-1-control-4"]["reduction_db"]
               - case.row()["exact_optimum_db"]) < 0.01
    point = table["impact-1-point-1"]
    record = np.load(tmp_path / "out" / "cases" / "impact-1-point-1" / "record.npy")
    given = {k: dict(v) for k, v in case.scenario.given.items()}
    given["plate"].update(control_x=point["x_m"], control_y=point["y_m"])
    run = verification.coupled(scenario_from_dict(given), record, study.origin[1],
                               study.uncontrolled[1].result.summary["radiated_energy_j"],
                               tmp_path / "coupled", pressures=False)
    print(f"map {point['reduction_db']:.3f} dB, co-simulation {run.reduction_db:.3f} dB; "
          f"control 4: map {table['impact-1-control-4']['reduction_db']:.3f} dB, study "
          f"{case.row()['exact_optimum_db']:.3f} dB, coupled {case.row()['coupled_db']:.3f} dB")
    assert abs(run.reduction_db - point["reduction_db"]) < 0.1
