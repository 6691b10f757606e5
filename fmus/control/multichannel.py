"""Several active forces at once: the block-Toeplitz quadratic form and its exact optimum.

With m force records x_a (N samples each, in N) on channels c with secondary paths h_ca
(Pa/N) and weights w_c (J/Pa^2), the radiated energy is E(x) = e0 + 2 sum_a b_a.x_a +
sum_ab x_a' T_ab x_b in J, T block Toeplitz: T_ab(i, j) = R_ab(i - j) for i >= j and
R_ba(j - i) otherwise, R_ab(tau) = sum_c w_c sum_n h_ca(n) h_cb(n + tau) in J/N^2. With
one force it is the scalar form of ``quadratic``. The exact optimum solves the block
Toeplitz normal equations by block Levinson recursion (refined), for one form or a batch
of them at once; a peak limit by the dual active set of ``optimum``. Derivation:
docs/physics/control.md ("Several forces").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.fft

from .optimum import dual_active_set
from .quadratic import ChannelRecords, QuadraticForm, _rows

_CHUNK = 128  # channels transformed at once
POLISH = 3  # preconditioned conjugate-gradient steps after the recursion, at most
_BERNSTEIN = 64  # symbol samples per eigenvalue of T for its largest eigenvalue


@dataclass(frozen=True)
class BlockForm:
    """E(x) for m records: ``r`` (N, m, m) R(tau) in J/N^2 for tau = 0..N-1, ``b`` (m, N)
    in J/N, ``e0`` the uncontrolled energy in J."""

    r: np.ndarray
    b: np.ndarray
    e0: float

    def __post_init__(self) -> None:
        n, m, k = np.shape(self.r)
        if m != k or np.shape(self.b) != (m, n):
            raise ValueError(f"block form: r {np.shape(self.r)} must be (N, m, m) and b "
                             f"{np.shape(self.b)} (m, N)")

    @classmethod
    def of(cls, form: QuadraticForm) -> BlockForm:
        """The scalar form (summed over receivers) as one force (m = 1)."""
        if form.periodic:
            raise ValueError("block form: a periodic (circulant) form is not block Toeplitz")
        return cls(form.column[:, None, None], form.linear[None, :], float(np.sum(form.e0)))

    @property
    def forces(self) -> int:
        """Number of forces m."""
        return self.r.shape[1]

    @property
    def length(self) -> int:
        """Record length N (samples)."""
        return self.r.shape[0]

    @cached_property
    def operator(self) -> BlockToeplitz:
        """T as an operator."""
        return BlockToeplitz(self.r)

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """T x (m, N) in J/N."""
        return self.operator(np.asarray(x, dtype=float))

    def energy(self, x: np.ndarray) -> float:
        """E(x) in J of records (m, N) in N."""
        x = np.asarray(x, dtype=float)
        return float(self.e0 + np.sum(x * (2.0 * self.b + self.matvec(x))))

    def efforts(self, fraction: float) -> np.ndarray:
        """Effort weights (m,) in J/N^2: ``fraction`` of each force's own T_aa(0)."""
        return fraction * np.diagonal(self.r[0]).copy()

    def largest_eigenvalue(self) -> float:
        """An upper bound of lambda_max(T) in J/N^2: the largest eigenvalue of the symbol
        S(w) = sum_tau g(tau) e^(-i w tau) sampled every 2 pi / (64 N), over 1 - pi / 64
        (Bernstein's inequality, for u^H S(w) u and every unit u)."""
        size = scipy.fft.next_fast_len(_BERNSTEIN * self.length, real=True)
        r = self.r
        symbol = scipy.fft.rfft(r, size, axis=0)
        symbol = symbol + np.conj(symbol).transpose(0, 2, 1) - r[0]  # the lags tau < 0
        return float(np.max(np.abs(np.linalg.eigvalsh(symbol)))) / (1.0 - np.pi / _BERNSTEIN)

    def step_bound(self) -> float:
        """The LMS stability bound 2 / lambda_max(T) in N^2/J (from ``largest_eigenvalue``)."""
        return 2.0 / self.largest_eigenvalue()

    def restricted(self, first: int, effort: np.ndarray | float) -> BlockForm:
        """The form of the samples j >= ``first`` with ``effort`` (m,) or one weight in
        J/N^2 added to the diagonal: E + sum_a beta_a |x_a|^2 there."""
        if not 0 <= first < self.length:
            raise ValueError(f"first sample {first} must be in [0, {self.length})")
        beta = np.broadcast_to(np.asarray(effort, dtype=float), (self.forces,))
        if np.any(beta < 0.0) or not np.all(np.isfinite(beta)):
            raise ValueError(f"effort weights must be finite and >= 0 J/N^2, got {effort!r}")
        r = self.r[:self.length - first].copy()
        r[0] += np.diag(beta)
        return BlockForm(r, self.b[:, first:], self.e0)


def channel_form(primary: np.ndarray | ChannelRecords,
                 paths: Sequence[np.ndarray | ChannelRecords], weights: np.ndarray, length: int,
                 played: np.ndarray | None = None) -> BlockForm:
    """The block form of records of ``length`` (N) samples on C channels: ``primary``
    (C, M) Pa, one path (C, L) Pa/N per force, ``weights`` (C,) J/Pa^2, by FFT a chunk of
    channels at a time; with records ``played`` (m, N) N, on the primary less the paths'
    response to them (its e0 and b from the primary's: e0 - 2 b.x + x'Tx, b - T x)."""
    count, m = len(weights), len(paths)
    horizon = max(np.shape(primary)[1], max(np.shape(h)[1] for h in paths) + length - 1)
    size = scipy.fft.next_fast_len(horizon, real=True)
    r = np.zeros((length, m, m))
    b = np.zeros((m, length))
    e0 = 0.0
    for start in range(0, count, _CHUNK):
        rows = np.arange(start, min(start + _CHUNK, count))
        w = np.asarray(weights)[rows, None]
        d = _rows(primary, rows)
        e0 += float(np.sum(w[:, 0] * np.einsum("cn,cn->c", d, d)))
        spectra = [scipy.fft.rfft(_rows(h, rows), size) for h in paths]
        weighted = [w * np.conj(h) for h in spectra]
        primary_spectrum = scipy.fft.rfft(d, size)
        for a in range(m):
            b[a] += scipy.fft.irfft(np.sum(weighted[a] * primary_spectrum, axis=0), size)[:length]
            for c in range(m):
                r[:, a, c] += scipy.fft.irfft(np.sum(weighted[a] * spectra[c], axis=0),
                                              size)[:length]
    form = BlockForm(r, b, e0)
    if played is None:
        return form
    x = np.asarray(played, dtype=float)
    product = form.matvec(x)
    return BlockForm(r, b - product, float(e0 - np.sum(x * (2.0 * b - product))))


class BlockToeplitz:
    """T of blocks R(tau) (..., N, m, m), tau >= 0, as an operator on records (..., m, N):
    T x by FFT through a block-circulant embedding whose spectrum is computed once (the
    leading axes: a batch of forms, each on its own records)."""

    def __init__(self, r: np.ndarray) -> None:
        r = np.asarray(r, dtype=float)
        self.size = r.shape[-3]
        self._length = scipy.fft.next_fast_len(2 * self.size - 1, real=True)
        embedding = np.zeros((*r.shape[:-3], self._length, *r.shape[-2:]))
        embedding[..., :self.size, :, :] = r  # g(k) = R(k), k >= 0 (row i, column i - k)
        embedding[..., self._length - self.size + 1:, :, :] = np.swapaxes(
            r[..., :0:-1, :, :], -1, -2)  # g(-k) = R(k)'
        self._spectrum = scipy.fft.rfft(embedding, axis=-3)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        spectrum = scipy.fft.rfft(x, self._length, axis=-1)
        product = np.einsum("...fab,...bf->...af", self._spectrum, spectrum)
        return scipy.fft.irfft(product, self._length, axis=-1)[..., :self.size]


def levinson(r: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """T^-1 ``rhs`` for T of blocks ``r`` (..., N, m, m) and ``rhs`` (..., m, N): the block
    Levinson (Whittle) recursion, O(m^3 N^2), over a batch of forms at once (the leading
    axes). With T_n f = e_0 and T_n g = e_(n-1) (block columns, m x m), grown by one
    block a step through the errors of [f; 0] and [0; g]; the solution grows with g.
    Derivation: docs/physics/control.md ("Several forces")."""
    r = np.asarray(r, dtype=float)
    batch, (n, m) = r.shape[:-3], r.shape[-3:-1]
    r = r.reshape(-1, n, m, m)
    count = r.shape[0]
    ahead = np.ascontiguousarray(r[:, ::-1].transpose(0, 2, 1, 3))  # [., a, N-1-k, b] = R(k)ab
    behind = np.ascontiguousarray(r.transpose(0, 3, 1, 2))  # [., a, k, b] = R(k)[b, a]
    y = np.asarray(rhs, dtype=float).reshape(count, m, n).transpose(0, 2, 1)  # (B, N, m)
    f = np.zeros((count, n * m, m))  # block i of a batch item: rows i m .. i m + m - 1
    g = np.zeros((count, n * m, m))
    x = np.zeros((count, n * m))
    f[:, :m] = g[:, :m] = np.linalg.inv(r[:, 0])
    x[:, :m] = np.einsum("bij,bj->bi", f[:, :m], y[:, 0])
    identity = np.eye(m)
    for k in range(1, n):
        km = k * m
        rows = ahead[:, :, n - 1 - k:n - 1].reshape(count, m, km)  # R(k - i), i = 0..k-1
        forward = rows @ f[:, :km]  # row k of T on [f; 0]
        backward = behind[:, :, 1:k + 1].reshape(count, m, km) @ g[:, :km]  # row 0 on [0; g]
        miss = y[:, k] - np.einsum("bij,bj->bi", rows, x[:, :km])
        a = np.linalg.inv(identity - backward @ forward)
        d = np.linalg.inv(identity - forward @ backward)
        old_f, old_g = f[:, :km].copy(), g[:, :km].copy()
        f[:, :km] = old_f @ a
        f[:, m:km + m] -= old_g @ (forward @ a)
        g[:, m:km + m] = old_g @ d
        g[:, :m] = 0.0
        g[:, :km] -= old_f @ (backward @ d)
        x[:, :km + m] += np.einsum("bij,bj->bi", g[:, :km + m], miss)
    return x.reshape(count, n, m).transpose(0, 2, 1).reshape(*batch, m, n)


def solve(r: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """T^-1 ``rhs`` for blocks ``r`` (..., N, m, m) and ``rhs`` (..., m, N): block Levinson,
    then conjugate-gradient steps preconditioned by it (POLISH at most, while a step
    lowers y'Ty - 2 rhs'y by more than 1e-12 of it): where T is ill conditioned the
    recursion's round-off is far from the optimum in energy, and a step can only lower it."""
    operator = BlockToeplitz(r)
    right = np.asarray(rhs, dtype=float)
    axes = (-2, -1)
    y = levinson(r, right)
    residual = right - operator(y)
    z = levinson(r, residual)
    direction = z.copy()
    rz = np.sum(residual * z, axis=axes)
    for _ in range(POLISH):
        product = operator(direction)
        curvature = np.sum(direction * product, axis=axes)
        step = np.where((rz > 0.0) & (curvature > 0.0), rz / np.where(curvature > 0, curvature,
                                                                        1.0), 0.0)
        y += step[..., None, None] * direction
        residual -= step[..., None, None] * product
        cost = -np.sum(y * (right + residual), axis=axes)  # y'Ty - 2 rhs'y
        if np.all(step * rz <= 1e-12 * np.abs(cost)):
            break
        z = levinson(r, residual)
        following = np.sum(residual * z, axis=axes)
        direction = z + np.where(rz > 0, following / np.where(rz > 0, rz, 1.0),
                                 0.0)[..., None, None] * direction
        rz = following
    return y


def block_optimum(form: BlockForm, first: int = 0, effort: np.ndarray | float = 0.0,
                  peak: float | None = None) -> np.ndarray:
    """The records (m, N) in N minimising E(x) + sum_a beta_a |x_a|^2 (``effort`` beta in
    J/N^2, one or per force) with x_a(j) = 0 for j < ``first`` and, with ``peak`` (N),
    |x_a(j)| <= peak."""
    system = form.restricted(first, effort)
    y = solve(system.r, -system.b)
    if peak is not None:
        if not peak > 0.0:
            raise ValueError(f"peak force limit must be > 0 N, got {peak!r}")
        shape = y.shape

        def column_of(j: int) -> np.ndarray:
            return solve(system.r, np.eye(1, y.size, j).reshape(shape)).ravel()

        y = dual_active_set(y.ravel(), column_of, peak).reshape(shape)
    x = np.zeros((form.forces, form.length))
    x[:, first:] = y
    return x
