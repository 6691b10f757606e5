"""The periodic LMS with several actuators (multichannel filtered-reference LMS)."""

import numpy as np
import pytest

from fmus.control.lms import PeriodicLms, periodic_lms
from fmus.control.quadratic import Channels, fold

N = 40  # record length, samples


def actuators(count: int = 2, seed: int = 1, channels: int = 6, primary_length: int = 150,
              path_length: int = 70) -> list[Channels]:
    """Channels of ``count`` actuators sharing a decaying random primary over 3 receivers."""
    rng = np.random.default_rng(seed)
    primary = rng.normal(size=(channels, primary_length)) * np.exp(-np.arange(primary_length) / 30)
    weights = rng.uniform(0.5, 2.0, channels)
    decay = np.exp(-np.arange(path_length) / 12)
    return [Channels(primary, rng.normal(size=(channels, path_length)) * decay, weights,
                     np.arange(channels) // 2) for _ in range(count)]


def block_circulant(lms: PeriodicLms) -> np.ndarray:
    """The periodic T (A N, A N) of ``lms``'s folded paths, built from its definition:
    T[(a, j), (b, l)] = sum_c w_c sum_n h_ca((n - j) mod N) h_cb((n - l) mod N)."""
    n = np.arange(N)
    shifted = lms.path[:, :, (n[None, :] - n[:, None]) % N]  # (C, A, j, n)
    t = np.einsum("c,cajn,cbln->ajbl", lms.weights, shifted, shifted)
    return t.reshape(lms.actuators * N, lms.actuators * N)


def periodic_energy(channel: list[Channels], x: np.ndarray) -> float:
    """The steady periodic energy (J) of records x (A, N): circular convolutions of the
    folded primary and paths."""
    errors = fold(channel[0].primary, N).copy()
    for c, u in zip(channel, x, strict=True):
        errors += np.real(np.fft.ifft(np.fft.fft(fold(c.path, N)) * np.fft.fft(u)))
    return float(channel[0].weights @ np.sum(errors**2, axis=1))


def periodic_optimum(channel: list[Channels]) -> np.ndarray:
    """The exact N-force optimum of the periodic problem, per frequency:
    X(f) = -(sum_c w_c H_c^* H_c^T)^-1 sum_c w_c H_c^* D_c, records (A, N)."""
    w = channel[0].weights
    d = np.fft.rfft(fold(channel[0].primary, N))  # (C, F)
    h = np.stack([np.fft.rfft(fold(c.path, N)) for c in channel], axis=1)  # (C, A, F)
    gram = np.einsum("c,caf,cbf->fab", w, h.conj(), h)
    cross = np.einsum("c,caf,cf->fa", w, h.conj(), d)
    return np.fft.irfft(-np.linalg.solve(gram, cross[..., None])[..., 0].T, N)


def test_one_actuator_as_a_list_is_the_single_actuator_lms_exactly():
    """One actuator given as one Channels, as a list of one, or with paths (C, 1, L): the
    same iterates bit for bit, and the bound 2 / max_f sum_c w_c |H_c(f)|^2."""
    (channel,) = actuators(1)
    single = periodic_lms(channel, N, 6, 0.8)
    listed = periodic_lms([channel], N, 6, 0.8)
    assert single.records.shape == (7, N) and listed.records.shape == (7, 1, N)
    assert np.array_equal(single.records, listed.records[:, 0])
    assert np.array_equal(single.energy, listed.energy)
    lms = PeriodicLms(channel.path, channel.weights, N, 0.5)
    spectrum = np.fft.rfft(fold(channel.path, N))
    assert lms.bound == 2.0 / np.max(channel.weights @ np.abs(spectrum) ** 2)
    errors = np.random.default_rng(2).normal(size=(6, N))
    record = np.random.default_rng(3).normal(size=N)
    three = PeriodicLms(channel.path[:, None, :], channel.weights, N, 0.5)
    assert np.array_equal(three.update(record[None, :], errors)[0], lms.update(record, errors))


def test_multichannel_bound_is_the_largest_eigenvalue_of_the_block_circulant_t():
    channel = actuators(3)
    lms = PeriodicLms(np.stack([c.path for c in channel], axis=1), channel[0].weights, N, 0.5)
    largest = np.linalg.eigvalsh(block_circulant(lms)).max()
    assert 2.0 / lms.bound == pytest.approx(largest, rel=1e-14)  # measured 8.9e-16
    single = max(2.0 / PeriodicLms(c.path, c.weights, N, 0.5).bound for c in channel)
    assert 2.0 / lms.bound > single  # the actuators together: a larger eigenvalue


def test_multichannel_gradient_is_half_the_gradient_of_the_periodic_energy():
    channel = actuators(2)
    lms = PeriodicLms(np.stack([c.path for c in channel], axis=1), channel[0].weights, N, 0.5,
                      first=0)
    x = np.random.default_rng(4).normal(size=(2, N))
    errors = fold(channel[0].primary, N) + sum(
        np.real(np.fft.ifft(np.fft.fft(fold(c.path, N)) * np.fft.fft(u)))
        for c, u in zip(channel, x, strict=True))
    step = 1e-4
    units = np.eye(2 * N).reshape(2, N, 2, N)
    energy = lambda y: periodic_energy(channel, y)  # noqa: E731
    finite = np.array([[energy(x + step * e) - energy(x - step * e) for e in unit]
                       for unit in units]) / (2 * step)
    gradient = lms.gradient(errors)
    assert np.max(np.abs(2 * gradient - finite)) < 1e-9 * np.max(np.abs(finite))
    assert np.max(np.abs(lms.explicit_gradient(errors) - gradient)) \
        < 1e-13 * np.max(np.abs(gradient))


def test_multichannel_thesis_form_and_fast_form_give_the_same_iterates():
    channel = actuators(2)
    explicit = periodic_lms(channel, N, 6, 0.8, explicit=True)
    fast = periodic_lms(channel, N, 6, 0.8)
    scale = np.max(np.abs(explicit.records))
    assert explicit.records.shape == (7, 2, N) and scale > 0
    assert np.max(np.abs(explicit.records - fast.records)) < 3e-15 * scale  # measured 3.0e-16
    assert np.all(fast.records[:, :, 0] == 0.0)


def test_two_actuators_at_one_point_are_one_actuator_of_their_sum():
    """Equal paths: the bound halves (the Gram matrix [[s, s], [s, s]] has eigenvalue 2 s),
    each actuator takes the same step, and their sum is the single actuator's iterate."""
    (channel,) = actuators(1)
    single = periodic_lms(channel, N, 20, 0.5)
    pair = periodic_lms([channel, channel], N, 20, 0.5)
    assert pair.alpha == pytest.approx(0.5 * single.alpha, rel=1e-15)
    total = pair.records.sum(axis=1)
    scale = np.max(np.abs(single.records))
    assert np.max(np.abs(total - single.records)) < 4e-15 * scale  # measured 4.0e-16
    assert pair.energy == pytest.approx(single.energy, rel=2e-15)  # measured 2.2e-16


def test_multichannel_lms_at_half_its_bound_converges_to_the_periodic_optimum():
    """Energy falls every period once the primary's tails repeat, and after 100 iterations
    it is within 1 dB of the exact two-force optimum (per frequency, first = 0)."""
    channel = actuators(2)
    iterates = periodic_lms(channel, N, 100, 0.5, first=0)
    steady = channel[0].primary.shape[1] // N + 1
    assert np.all(np.diff(iterates.energy[steady:]) < 0)
    optimum = periodic_energy(channel, periodic_optimum(channel))
    one = periodic_energy(channel[:1], periodic_optimum(channel[:1]))
    assert optimum < one  # the second force helps
    gap = 10 * np.log10(iterates.energy[-1] / optimum)
    assert 0 <= gap < 1.0, gap  # measured 4.3e-6 dB
