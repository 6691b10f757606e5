"""Several forces at once: the block form against explicit sums, its exact optimum against
the single-force Levinson solution and a dense solve, and what adding a force can do."""

import itertools

import numpy as np
import pytest

from fmus.control.multichannel import BlockForm, block_optimum, channel_form, levinson, solve
from fmus.control.optimum import exact_optimum
from fmus.control.quadratic import Channels, QuadraticForm

N = 40  # record length, samples


def paths_and_primary(seed: int = 1, forces: int = 3, count: int = 6, primary_length: int = 150,
                      path_length: int = 70) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decaying random paths (C, m, L) Pa/N, primary (C, M) Pa and weights (C,) J/Pa^2."""
    rng = np.random.default_rng(seed)
    primary = rng.normal(size=(count, primary_length)) * np.exp(-np.arange(primary_length) / 30)
    path = rng.normal(size=(count, forces, path_length)) * np.exp(-np.arange(path_length) / 12)
    return path, primary, rng.uniform(0.5, 2.0, count)


def form_of(path: np.ndarray, primary: np.ndarray, weights: np.ndarray) -> BlockForm:
    """The block form from its definition: R_ab(tau) = sum_c w_c sum_n h_ca(n) h_cb(n + tau),
    b_a(j) = sum_c w_c sum_n d_c(n) h_ca(n - j), by explicit sums."""
    count, forces, length = path.shape
    r = np.zeros((N, forces, forces))
    b = np.zeros((forces, N))
    for c, a, bb in itertools.product(range(count), range(forces), range(forces)):
        padded = np.r_[path[c, bb], np.zeros(N)]
        for tau in range(N):
            r[tau, a, bb] += weights[c] * path[c, a] @ padded[tau:tau + length]
    for c, a, j in itertools.product(range(count), range(forces), range(N)):
        shifted = np.r_[np.zeros(j), path[c, a]][:primary.shape[1]]
        b[a, j] += weights[c] * primary[c, :shifted.size] @ shifted
    return BlockForm(r, b, float(weights @ np.sum(primary**2, axis=1)))


def explicit_energy(path, primary, weights, x) -> float:
    """sum_c w_c sum_n (d_c(n) + sum_a (h_ca * x_a)(n))^2, J."""
    horizon = max(primary.shape[1], path.shape[2] + x.shape[1] - 1)
    e = np.zeros((primary.shape[0], horizon))
    e[:, :primary.shape[1]] = primary
    for c, a in itertools.product(range(path.shape[0]), range(path.shape[1])):
        response = np.convolve(path[c, a], x[a])
        e[c, :response.size] += response
    return float(weights @ np.sum(e**2, axis=1))


def dense(form: BlockForm) -> np.ndarray:
    """T as a dense (m N, m N) array, from products with unit records."""
    m, n = form.forces, form.length
    return np.column_stack([form.matvec(e.reshape(m, n)).ravel() for e in np.eye(m * n)])


def test_block_form_equals_explicit_time_domain_energy():
    path, primary, weights = paths_and_primary()
    form = form_of(path, primary, weights)
    x = np.random.default_rng(2).normal(size=(3, N))
    assert form.energy(x) == pytest.approx(explicit_energy(path, primary, weights, x),
                                           rel=1e-13)
    t = dense(form)
    np.testing.assert_allclose(t, t.T, rtol=0, atol=1e-14 * abs(t).max())


def test_one_force_is_the_single_force_optimum_to_round_off():
    path, primary, weights = paths_and_primary(forces=1)
    scalar = QuadraticForm.from_channels(Channels(primary, path[:, 0], weights,
                                                  np.arange(weights.size) // 2), N)
    block = BlockForm.of(scalar)
    assert block.energy(np.ones((1, N))) == pytest.approx(scalar.energy(np.ones(N)), rel=1e-13)
    for first, effort in ((0, 0.0), (1, 0.0), (3, 0.05)):
        single = exact_optimum(scalar, first, effort)
        several = block_optimum(block, first, effort)[0]
        np.testing.assert_allclose(several, single, rtol=0, atol=1e-11 * abs(single).max())
        assert block.energy(several[None]) == pytest.approx(scalar.energy(single), rel=1e-12)


def test_block_optimum_solves_the_normal_equations_as_a_dense_solve():
    path, primary, weights = paths_and_primary()
    form = form_of(path, primary, weights)
    for first, effort in ((0, 0.0), (2, np.array([0.1, 0.0, 0.3]))):
        x = block_optimum(form, first, effort)
        part = form.restricted(first, effort)
        y = np.linalg.solve(dense(part), -part.b.ravel()).reshape(3, N - first)
        np.testing.assert_allclose(x[:, first:], y, rtol=0, atol=1e-10 * abs(y).max())
        assert np.all(x[:, :first] == 0.0)


def test_a_batch_of_forms_is_solved_as_each_alone():
    forms = [form_of(*paths_and_primary(seed)) for seed in (3, 4, 5)]
    r = np.stack([f.r for f in forms])
    b = np.stack([f.b for f in forms])
    together = levinson(r, -b)
    for k, form in enumerate(forms):
        np.testing.assert_allclose(together[k], levinson(form.r, -form.b), rtol=0,
                                   atol=1e-12 * abs(together[k]).max())
    refined = solve(r, -b)
    for k, form in enumerate(forms):
        residual = form.matvec(refined[k]) + form.b
        assert np.linalg.norm(residual) < 1e-12 * np.linalg.norm(form.b)


def test_adding_a_force_never_makes_the_optimum_worse():
    path, primary, weights = paths_and_primary(forces=4, seed=7)
    full = form_of(path, primary, weights)
    best = {}
    for size in (1, 2, 3, 4):
        for chosen in itertools.combinations(range(4), size):
            index = list(chosen)
            form = BlockForm(full.r[:, index][:, :, index], full.b[index], full.e0)
            best[chosen] = form.energy(block_optimum(form))
    for chosen, energy in best.items():
        for extra in set(range(4)) - set(chosen):
            bigger = tuple(sorted((*chosen, extra)))
            assert best[bigger] <= energy * (1 + 1e-12)
    assert best[(0, 1, 2, 3)] < min(best[(a,)] for a in range(4)) * 0.9  # it does gain here


def test_two_forces_at_one_point_are_one_force_of_their_sum():
    path, primary, weights = paths_and_primary(forces=1)
    twice = np.repeat(path, 2, axis=1)
    pair, single = form_of(twice, primary, weights), form_of(path, primary, weights)
    x = np.random.default_rng(5).normal(size=(2, N))
    assert pair.energy(x) == pytest.approx(single.energy(x.sum(axis=0)[None]), rel=1e-13)


def test_peak_limited_block_optimum_holds_the_limit_and_the_optimality_conditions():
    path, primary, weights = paths_and_primary(forces=2)
    form = form_of(path, primary, weights)
    free = block_optimum(form)
    peak = 0.5 * abs(free).max()
    x = block_optimum(form, 0, 0.0, peak)
    assert abs(x).max() <= peak * (1 + 1e-9)
    gradient = form.matvec(x) + form.b  # half dE/dx, J/N
    held = abs(x) > peak * (1 - 1e-9)
    assert held.any()
    assert np.all(abs(gradient[~held]) < 1e-8 * abs(gradient).max())
    assert np.all(np.sign(x[held]) * gradient[held] <= 1e-8 * abs(gradient).max())  # KKT
    assert form.energy(free) < form.energy(x) < form.e0


def test_channel_form_is_the_definition_and_played_records_shift_the_primary():
    path, primary, weights = paths_and_primary()
    explicit = form_of(path, primary, weights)
    form = channel_form(primary, [path[:, a] for a in range(3)], weights, N)
    np.testing.assert_allclose(form.r, explicit.r, rtol=0, atol=1e-13 * abs(explicit.r).max())
    np.testing.assert_allclose(form.b, explicit.b, rtol=0, atol=1e-13 * abs(explicit.b).max())
    assert form.e0 == pytest.approx(explicit.e0, rel=1e-14)
    x = np.random.default_rng(8).normal(size=(3, N))  # played: the primary less sum h_a * x_a
    shifted = channel_form(primary, [path[:, a] for a in range(3)], weights, N, played=x)
    y = np.random.default_rng(9).normal(size=(3, N))
    assert shifted.energy(y) == pytest.approx(explicit.energy(y - x), rel=1e-12)
