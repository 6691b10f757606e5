"""The control library on synthetic channels: energy, gradient, LMS forms, optimum."""

import numpy as np
import pytest

from fmus.control.lms import PeriodicLms, periodic_lms, steepest_descent
from fmus.control.optimum import conjugate_gradient, exact_optimum, peak_limited_optimum
from fmus.control.quadratic import Channels, PathSpectra, QuadraticForm, fold

N = 40  # record length, samples


def synthetic(seed: int = 1, count: int = 6, primary_length: int = 150,
              path_length: int = 70) -> Channels:
    """Decaying random channels over 3 receivers with unequal weights (J/Pa^2)."""
    rng = np.random.default_rng(seed)
    primary = rng.normal(size=(count, primary_length)) * np.exp(-np.arange(primary_length) / 30)
    path = rng.normal(size=(count, path_length)) * np.exp(-np.arange(path_length) / 12)
    return Channels(primary, path, rng.uniform(0.5, 2.0, count), np.arange(count) // 2)


def dense(form: QuadraticForm) -> tuple[np.ndarray, np.ndarray]:
    """T and b of the total energy as dense arrays, built from products with unit vectors."""
    return np.column_stack([form.matvec(e) for e in np.eye(form.length)]), form.b.sum(axis=0)


def test_quadratic_form_equals_explicit_time_domain_energy():
    channels = synthetic()
    form = QuadraticForm.from_channels(channels, N)
    x = np.random.default_rng(2).normal(size=N)
    assert form.receiver_energy(x) == pytest.approx(channels.receiver_energy(x),
                                                    rel=1.5e-15)  # measured 4.4e-16
    assert form.energy(np.zeros(N)) == pytest.approx(channels.energy(np.zeros(N)), rel=1e-14)  # 0


def test_lms_gradient_equals_finite_difference_of_the_energy():
    channels = synthetic()
    form = QuadraticForm.from_channels(channels, N)
    x = np.random.default_rng(3).normal(size=N)
    step = 1e-4
    finite = np.array([(channels.energy(x + step * e) - channels.energy(x - step * e)) / (2 * step)
                       for e in np.eye(N)])
    # central differences are exact for a quadratic: measured 1.0e-11, their round-off
    assert np.max(np.abs(form.gradient(x) - finite)) < 3e-11 * np.max(np.abs(finite))


def test_periodic_gradient_is_the_gradient_of_the_periodic_energy():
    channels = synthetic()
    form = QuadraticForm.from_channels(channels, N, periodic=True)
    lms = PeriodicLms(channels.path, channels.weights, N, 0.5, first=0)
    x = np.random.default_rng(4).normal(size=N)
    d, h = fold(channels.primary, N), fold(channels.path, N)  # one steady period: circular
    errors = d + np.real(np.fft.ifft(np.fft.fft(h) * np.fft.fft(x)))
    energy = float(channels.weights @ np.sum(errors**2, axis=1))
    assert energy == pytest.approx(form.energy(x), rel=1e-15)  # measured 2.2e-16
    # measured 1.0e-14 and 5.9e-15
    assert 2 * lms.gradient(errors) == pytest.approx(form.gradient(x), rel=3e-14, abs=1e-12)
    assert lms.explicit_gradient(errors) == pytest.approx(lms.gradient(errors), rel=2e-14)


def test_thesis_form_and_fast_form_give_the_same_iterates():
    channels = synthetic()
    explicit = periodic_lms(channels, N, 6, 0.8, first=1, explicit=True)
    fast = periodic_lms(channels, N, 6, 0.8, first=1)
    scale = np.max(np.abs(explicit.records))
    assert scale > 0
    assert np.max(np.abs(explicit.records - fast.records)) < 1.5e-15 * scale  # 4.7e-16
    assert np.all(explicit.records[:, 0] == 0.0)
    steady = channels.primary.shape[1] // N + 1  # periods until the primary's tails repeat
    assert np.all(np.diff(fast.energy[steady:]) < 0)  # then each period is quieter


def test_steepest_descent_decreases_and_refuses_a_step_above_the_bound():
    form = QuadraticForm.from_channels(synthetic(), N)
    iterates = steepest_descent(form, 30, 0.99)
    assert np.all(np.diff(iterates.energy) < 0)
    assert iterates.alpha == pytest.approx(0.99 * form.step_bound())
    t, _ = dense(form)
    largest = np.linalg.eigvalsh(t).max()
    assert largest <= form.largest_eigenvalue() < 1.3 * largest  # a safe, near bound: 1.17
    assert form.trace_bound() < form.step_bound()  # eq. 2.46: sufficient, smaller
    too_far = steepest_descent(form, 200, 0.99)
    assert too_far.alpha < 2.0 / largest and too_far.energy[-1] < too_far.energy[0]
    with pytest.raises(ValueError, match=r"step_fraction = 1.5 must be in \(0, 1\)"):
        steepest_descent(form, 3, 1.5)


def test_circulant_largest_eigenvalue_is_exact():
    form = QuadraticForm.from_channels(synthetic(), N, periodic=True)
    t, _ = dense(form)
    assert form.largest_eigenvalue() == pytest.approx(np.linalg.eigvalsh(t).max(),
                                                      rel=2e-15)  # measured 6.7e-16


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("first", [0, 3])
def test_exact_optimum_is_the_minimum(periodic, first):
    form = QuadraticForm.from_channels(synthetic(), N, periodic=periodic)
    x = exact_optimum(form, first)
    t, b = dense(form)
    expected = np.zeros(N)
    expected[first:] = np.linalg.solve(t[first:, first:], -b[first:])
    # measured 1.1e-14 of each sample, 8.7e-16 of the largest
    assert x == pytest.approx(expected, rel=3e-14, abs=3e-15 * np.abs(expected).max())
    assert np.all(x[:first] == 0.0)
    best = form.energy(x)
    rng = np.random.default_rng(5)
    for _ in range(20):
        bump = np.zeros(N)
        bump[first:] = rng.normal(size=N - first) * 1e-3 * np.abs(x).max()
        assert form.energy(x + bump) > best


def test_conjugate_gradient_reaches_the_optimum():
    form = QuadraticForm.from_channels(synthetic(), N)
    best = form.energy(exact_optimum(form, 1))
    cg = conjugate_gradient(form, N, first=1)
    assert cg.energy[-1] == pytest.approx(best, rel=1e-14)  # measured 0
    lms = steepest_descent(form, N, 0.5)
    assert cg.energy[10] < lms.energy[10]  # the accelerated iteration is faster


def test_effort_penalty_and_peak_limit_cost_reduction():
    form = QuadraticForm.from_channels(synthetic(), N)
    free = exact_optimum(form, 1)
    weight = 0.1 * form.r.sum(axis=0)[0]  # J/N^2
    penalised = exact_optimum(form, 1, effort=weight)
    assert np.sum(penalised**2) < np.sum(free**2)
    assert form.energy(penalised) > form.energy(free)
    peak = 0.5 * np.abs(free).max()
    limited = peak_limited_optimum(form, peak, 1)
    assert np.abs(limited).max() <= peak * (1 + 1e-12)
    assert form.energy(free) < form.energy(limited) < form.energy(np.zeros(N))
    with pytest.raises(ValueError, match="peak force limit"):
        peak_limited_optimum(form, 0.0)


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.7])
def test_peak_limited_optimum_meets_the_conditions_of_optimality(fraction):
    """Free samples: zero gradient; samples at the bound: the gradient pushes outwards
    (the problem is convex, so that is its minimum)."""
    form = QuadraticForm.from_channels(synthetic(), N)
    peak = fraction * np.abs(exact_optimum(form, 1)).max()
    x = peak_limited_optimum(form, peak, 1)
    g = form.gradient(x)[1:]
    held = np.abs(x[1:]) >= peak * (1 - 1e-12)
    assert held.any() and not held.all()
    scale = np.abs(form.gradient(np.zeros(N))).max()
    assert np.abs(g[~held]).max() < 1e-14 * scale  # measured 2.2e-16
    assert np.all(-g[held] * np.sign(x[1:][held]) > -1e-12 * scale)


class _ChunkedRecords:
    """The primary of ``channels`` handed out a chunk of channels at a time, each chunk
    checked to be one of the forms' own (consecutive, at most 128)."""

    def __init__(self, primary: np.ndarray) -> None:
        self._primary, self.shape, self.asked = primary, primary.shape, 0

    def rows(self, channels: np.ndarray) -> np.ndarray:
        assert channels.size <= 128 and np.all(np.diff(channels) == 1)
        self.asked += channels.size
        return self._primary[channels]


def test_spectra_not_held_and_paths_read_a_chunk_at_a_time_give_the_same_forms():
    channels = synthetic(count=300)
    held = PathSpectra(channels, N)
    paths = _ChunkedRecords(channels.path)
    streamed = PathSpectra(Channels(channels.primary, paths, channels.weights,
                                    channels.receiver), N, held=False)
    assert np.array_equal(held.r, streamed.r)
    x = np.random.default_rng(4).normal(size=N)
    for played in (None, x):
        whole, chunked = held.form(channels.primary, played), streamed.form(channels.primary,
                                                                            played)
        assert np.array_equal(whole.b, chunked.b) and np.array_equal(whole.e0, chunked.e0)
    assert paths.asked == 3 * 300  # the paths read again for every form: none of them kept


def test_forms_of_records_given_a_chunk_at_a_time_equal_those_of_whole_records():
    channels = synthetic(count=300)  # three chunks, receivers across their bounds
    spectra = PathSpectra(channels, N)
    source = _ChunkedRecords(channels.primary)
    x = np.random.default_rng(3).normal(size=N)
    for played in (None, x):
        whole, chunked = spectra.form(channels.primary, played), spectra.form(source, played)
        assert np.array_equal(whole.b, chunked.b) and np.array_equal(whole.e0, chunked.e0)
    assert source.asked == 2 * 300
    with pytest.raises(ValueError, match="longer than"):
        PathSpectra(channels, N, horizon=100).form(source)
