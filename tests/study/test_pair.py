"""Two control forces played in the full impact co-simulation (orchestrator/study/
verification.py with records (A, M)): they sound as the linear model predicts from the
secondary paths identified at each point, and two forces at one point are one force of
their sum."""

import dataclasses

import numpy as np
import pytest

from orchestrator.impact.multirate import ImpactAlgorithm
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.study import paths, verification

POINTS = ((0.3, 0.15), (0.6, 0.6))  # m: impact position 3 and 2 of the thesis


def case_at(points, **plate) -> dict:
    """A 0.1 s case whose sphere touches after the run (no contact within it), the sound
    dying away (loss factor 0.5), 4 receivers, control at ``points``."""
    given = {"run": {"stop_time": 0.1, "figures": False}, "contact": {"drop_height": 0.1},
             "plate": {"loss_factor": 0.5, "control_count": len(points), **plate},
             "radiator": {"receiver_count": 4}}
    for k, (x, y) in enumerate(points, start=1):
        suffix = "" if k == 1 else f"_{k}"
        given["plate"][f"control_x{suffix}"], given["plate"][f"control_y{suffix}"] = x, y
    return given


# through 1 us sub-steps: 1e5 steps of the full plate, 50 s, left to the slow run
@pytest.mark.parametrize("always_fine", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_played_pair_sounds_as_the_linear_model_predicts(tmp_path, always_fine):
    """No contact within the run: records of two forces played by the controller at two
    points, stepped coarse or through 1 us sub-steps, sound as sum_a h_a * x_a with h_a
    the secondary path identified at point a, to the tolerance of the single-force check
    (tests/study/test_paths.py, test_played_record_sounds_as_its_secondary_path_response)."""
    case = scenario_from_dict(case_at(POINTS))
    record = np.random.default_rng(0).normal(size=(2, 30)) * 100.0  # N, from grid point 5 on
    scenario = verification.controlled_scenario(case, record, 5, tmp_path / "record.npy")
    run = paths.cosimulate(scenario, True, ImpactAlgorithm(always_fine=always_fine)).radiated
    secondary = [paths.radiate(case, paths.secondary_history(case, point=k)) for k in (1, 2)]
    predicted = verification.linear_prediction(None, secondary, record, 5)
    energy = run.quadrature_energy()
    residual = dataclasses.replace(run, nodes=run.nodes - predicted).quadrature_energy()
    assert energy > 0
    # the single-force check's bound on the energy left (its quadratic form's round-off);
    # taken directly, the residual is round-off of the pressures themselves
    assert residual < 4e-14 * energy  # measured 5.1e-28 (coarse), 2.3e-25 (fine)
    # measured 1.5e-14 (coarse) and 3.5e-13 (fine: the round-off of 1e5 plate steps)
    assert np.max(np.abs(run.nodes - predicted)) < 1e-12 * np.max(np.abs(run.nodes))
    alone = verification.linear_prediction(None, secondary[:1], record[:1], 5)
    assert dataclasses.replace(run, nodes=run.nodes - alone).quadrature_energy() > 0.1 * energy


def test_two_forces_at_one_point_are_one_force_of_their_sum_in_the_cosimulation(tmp_path):
    """With the impact in the run (the contact responding to the forces): two records at
    one point give the contact force and the pressures of one record of their sum."""
    impact = {"run": {"stop_time": 0.03, "figures": False},
              "contact": {"drop_height": 0.001, "initial_velocity": 0.98},
              "radiator": {"receiver_count": 4}}
    rng = np.random.default_rng(1)
    record = rng.normal(size=(2, 40)) * 200.0  # N, from grid point 2: through the contact
    runs = []
    for name, points, played in (("pair", POINTS[:1] * 2, record),
                                 ("one", POINTS[:1], record.sum(axis=0))):
        case = scenario_from_dict({**impact, "plate": case_at(points)["plate"] | {
            "loss_factor": 0.02}})
        scenario = verification.controlled_scenario(case, played, 2, tmp_path / f"{name}.npy")
        runs.append(paths.cosimulate(scenario, True, modal=False))
    pair, one = runs
    force = [r.result.contact["contact.contact_force"] for r in runs]
    assert np.max(force[1]) > 100.0  # an impact
    assert np.max(np.abs(force[0] - force[1])) < 1e-14 * np.max(force[1])  # measured 9.1e-16
    grid = [r.radiated.grid for r in runs]
    assert np.max(np.abs(grid[0] - grid[1])) < 3e-14 * np.max(np.abs(grid[1]))  # 3.1e-15
    assert pair.result.summary["radiated_energy_j"] == pytest.approx(
        one.result.summary["radiated_energy_j"], rel=1e-13)  # measured 3.3e-14


def test_a_record_for_another_count_of_points_is_refused(tmp_path):
    case = scenario_from_dict(case_at(POINTS))
    with pytest.raises(ValueError, match=r"record of shape \(3, 30\) for 2 control point"):
        verification.controlled_scenario(case, np.ones((3, 30)), 5, tmp_path / "r.npy")
    one = verification.controlled_scenario(case, np.ones(30), 5, tmp_path / "r.npy",
                                           points=POINTS[:1])
    assert one.parameters["plate"]["control_count"] == 1
    assert one.parameters["controller"]["control_count"] == 1


@pytest.mark.slow  # the study's quick size: an impact co-simulation and 100 LMS periods
def test_multichannel_lms_nears_the_pair_optimum_at_the_quick_size():
    """Impact position 1, forces at control positions 2 and 4, the real secondary paths at
    the Gauss nodes: the two-force periodic LMS at half its bound comes within 1 dB of the
    periodic two-force optimum (per frequency) after 100 iterations, and the pair does
    better than either force alone."""
    from fmus.control.lms import periodic_lms
    from fmus.control.quadratic import Channels, fold
    from orchestrator.study.cases import QUICK
    from orchestrator.study.thesis import case_scenario, onset_grid

    scenario = case_scenario(QUICK, "correct", 1, 1)
    run = paths.cosimulate(scenario, pressures=True, modal=False)
    origin, length = onset_grid(run, 2e-4), round(QUICK.record / 2e-4)
    channels = []
    for control in (2, 4):
        at = case_scenario(QUICK, "correct", 1, control)
        given = paths.channels(run.radiated, paths.radiate(at, paths.secondary_history(at)),
                               origin)
        channels.append(Channels(np.asarray(given.primary), np.asarray(given.path),
                                 given.weights, given.receiver))

    def optimum_db(chosen: list[Channels]) -> float:
        w, d = chosen[0].weights, fold(chosen[0].primary, length)
        h = np.stack([np.fft.rfft(fold(c.path, length)) for c in chosen], axis=1)
        gram = np.einsum("c,caf,cbf->fab", w, h.conj(), h)
        cross = np.einsum("c,caf,cf->fa", w, h.conj(), np.fft.rfft(d))
        x = np.fft.irfft(-np.linalg.solve(gram, cross[..., None])[..., 0].T, length)
        e = d + sum(np.fft.irfft(np.fft.rfft(fold(c.path, length)) * np.fft.rfft(u), length)
                    for c, u in zip(chosen, x, strict=True))
        return float(10 * np.log10((w @ np.sum(e**2, axis=1)) / (w @ np.sum(d**2, axis=1))))

    lms = periodic_lms(channels, length, 100, 0.5, first=0)
    pair = optimum_db(channels)
    # measured -2.55 dB for the pair, -1.95 and -1.86 dB for the forces alone
    assert pair < min(optimum_db(channels[:1]), optimum_db(channels[1:])) - 0.3
    assert 0.0 <= lms.reduction_db[-1] - pair < 1.0  # measured 0.017 dB
