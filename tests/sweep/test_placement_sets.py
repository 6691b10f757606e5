"""The best sets of 2 and 3 control forces: the search against every set solved exactly,
the basis's two-force form against two FMU-identified secondary paths, and what a set
can and cannot do, at reduced size (the study's QUICK)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import scipy.fft

from fmus.control.multichannel import block_optimum
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.study import actuators, cases, paths, thesis
from orchestrator.study.modal_basis import Basis
from orchestrator.study.sets import parse_points
from orchestrator.sweep.placement import BASIS_FILE, search_sites


@pytest.fixture(scope="module")
def table(placement_sets) -> dict[str, dict]:
    out, _ = placement_sets
    return {row["case"]: row for row in pq.read_table(out / "results.parquet").to_pylist()}


@pytest.fixture(scope="module")
def basis(placement_sets) -> Basis:
    out, _ = placement_sets
    return Basis.load(out / "shared" / BASIS_FILE)


def sites(basis: Basis) -> np.ndarray:
    """The sites the sweep searched: the control positions and the cells of the 5 x 5
    grid that hold none (m)."""
    return np.array(search_sites([5, 5], (basis.modes.length_x, basis.modes.length_y), True,
                                 []))


def test_control_positions_take_the_place_of_their_cells(basis):
    points = sites(basis)
    assert len(points) == 25 + 4 - 4  # each control position lies in a cell of its own
    assert {tuple(p) for p in points[:4]} == set(cases.CONTROLS.values())
    gaps = np.linalg.norm(points[:, None] - points[None], axis=2) + np.eye(len(points))
    assert gaps.min() > 0.05  # m: no two sites closer than about half a cell


def energies(basis: Basis, impact: int, points: np.ndarray, sets: list[tuple[int, ...]]
             ) -> np.ndarray:
    """The exact optimum's energy (J) of each set of the ``points``, one at a time."""
    return np.array([basis.block_form(impact, points[list(chosen)]).energy(
        block_optimum(basis.block_form(impact, points[list(chosen)]))) for chosen in sets])


def test_the_sweep_writes_the_best_sets_per_impact_and_effort(placement_sets, table):
    out, done = placement_sets
    searched = {case: row for case, row in table.items() if row["site"] == "search"}
    assert sorted(searched) == [f"search-impact-{i}-effort-{e}" for i in (1, 2, 3)
                                for e in ("0", "0.1")]
    for case, row in searched.items():
        files = json.loads((out / "cases" / case / "case.json").read_text())["files"]
        assert set(files) == {"search.json", "records-1.npy", "records-2.npy", "records-3.npy"}
        for m in (1, 2, 3):
            records = np.load(out / "cases" / case / f"records-{m}.npy")
            assert records.shape == (m, round(cases.QUICK.record / 2e-4))
            assert len(parse_points(row[f"best_{m}_points"])) == m
            assert row[f"best_{m}_rank"] < actuators.FINALISTS
    assert "impact 3, effort 0.1: best of 1, 2, 3 points" in done.stdout
    played = [row for row in searched.values() if row["cosimulated_2_db"] is not None]
    assert sorted(row["impact"] for row in played) == [1, 2, 3]  # one pair each
    assert {row["effort"] for row in played} == {0.1}  # the effort-limited
    for row in played:  # the pair played in the co-simulation, and learned there
        assert row["learned_2_db"] <= row["cosimulated_2_db"] + 0.1
        at_impact = [p for p in parse_points(row["best_2_points"])
                     if np.hypot(*np.subtract(p, cases.IMPACTS[row["impact"]])) < 0.05]
        if at_impact:
            assert row["learned_2_runs"] > 1  # a force at the impact point moves the contact
        assert row["best_2_db"] < row["learned_2_db"]  # the contact's answer costs some
    assert len(json.loads((out / "sets.json").read_text())) == 6


def test_one_point_is_the_map_s_best_and_more_points_never_do_worse(table):
    for impact in (1, 2, 3):
        mapped = min(row["reduction_db"] for row in table.values()
                     if row["impact"] == impact and row["site"] != "search")
        row = table[f"search-impact-{impact}-effort-0"]
        assert row["best_1_db"] == pytest.approx(mapped, abs=1e-6)
        assert row["best_1_db"] >= row["best_2_db"] - 1e-9 >= row["best_3_db"] - 2e-9
        assert row["controls_1_db"] >= row["controls_2_db"] - 1e-9 >= row["controls_3_db"] - 2e-9
        assert row["best_2_db"] <= row["controls_2_db"] + 1e-9  # the controls are sites too


def test_the_pair_search_finds_the_best_of_every_pair_solved_exactly(basis, table):
    """Every pair of the 25 sites solved on the whole record: the screen's finalists hold
    the best (the screen is exhaustive; only its ranking could miss)."""
    points = sites(basis)
    for impact in (3,):
        e0 = float(basis.correlations.e0[basis.impacts.index(impact)])
        best = energies(basis, impact, points,
                        list(itertools.combinations(range(len(points)), 2))).min()
        found = table[f"search-impact-{impact}-effort-0"]["best_2_db"]
        assert found == pytest.approx(10 * np.log10(best / e0), abs=1e-6)


def test_the_triple_search_finds_the_best_triple_of_a_small_set(basis):
    """Greedy step and exchange against all 286 triples of 13 sites, solved exactly (impact
    position 3, where a greedy step from the best pair alone missed by 0.26 dB)."""
    points = sites(basis)[::2]
    for impact in (3,):
        found = actuators.search(basis, impact, points, 3)[2]
        best = energies(basis, impact, points,
                        list(itertools.combinations(range(len(points)), 3))).min()
        assert found.energy == pytest.approx(best, rel=1e-9)


def test_two_forces_at_one_point_are_one_force_of_their_sum(basis):
    point = [(0.21, 0.47)]
    pair = basis.block_form(2, point * 2)
    single = basis.form(2, *point[0])
    x = np.random.default_rng(4).normal(size=(2, basis.length))
    assert pair.energy(x) == pytest.approx(single.energy(x.sum(axis=0)), rel=1e-12)


def test_two_point_form_is_the_two_fmu_identified_paths(basis):
    """R_ab(tau) = sum_c w_c sum_n h_ca(n) h_cb(n + tau) and b_a of the secondary paths that
    the plate and radiator FMUs give at two points, against the basis's contraction."""
    points = [(0.14, 0.21), (0.62, 0.47)]
    study = thesis.case_scenario(cases.QUICK, "correct", 3, 3)
    found = []
    for x, y in points:
        given = {table: dict(values) for table, values in study.given.items()}
        given["plate"].update(control_x=x, control_y=y)
        scenario = scenario_from_dict(given)
        found.append(paths.radiate(scenario, paths.secondary_history(scenario)))
    primary = paths.cosimulate(study, pressures=True, modal=False)
    origin = basis.origins[basis.impacts.index(3)]
    chans = [paths.channels(primary.radiated, s, origin) for s in found]
    h = np.stack([np.asarray(c.path) for c in chans])  # (2, C, L)
    d, w = np.asarray(chans[0].primary), chans[0].weights
    n = basis.length
    size = scipy.fft.next_fast_len(max(d.shape[1], h.shape[2] + n - 1))
    spectra = scipy.fft.rfft(h, size, axis=2)
    r = np.stack([[scipy.fft.irfft(np.sum(w[:, None] * spectra[a].conj() * spectra[b], axis=0),
                                   size)[:n]
                   for b in range(2)] for a in range(2)]).transpose(2, 0, 1)
    b = np.stack([scipy.fft.irfft(np.sum(w[:, None] * scipy.fft.rfft(d, size, axis=1)
                                         * spectra[a].conj(), axis=0), size)[:n]
                  for a in range(2)])
    form = basis.block_form(3, points)
    np.testing.assert_allclose(form.r, r, rtol=0, atol=1e-10 * abs(r).max())
    np.testing.assert_allclose(form.b, b, rtol=0, atol=1e-10 * abs(b).max())
    assert abs(r[1:, 0, 1] - r[1:, 1, 0]).max() > 0.1 * abs(r[:, 0, 1]).max()  # lags' sense
    records = block_optimum(form)
    assert form.energy(records) < min(basis.form(3, *p).energy(
        block_optimum(basis.block_form(3, [p]))[0]) for p in points)
