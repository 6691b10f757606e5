"""The best force record on the quadratic form: accelerated iteration and exact optimum.

All minimise E(x) + beta sum_j x_j^2 (``effort`` beta in J/N^2, 0 by default) over
records with x_j = 0 for j < ``first``. The restriction of T to j >= first is again
symmetric Toeplitz (also for a circulant T), so the exact optimum solves a Toeplitz
system by Levinson recursion (scipy.linalg.solve_toeplitz), refined by residual
correction. ``conjugate_gradient`` is the accelerated iteration on the same cost;
``peak_limited_optimum`` adds |x_j| <= peak (N) by a dual active set, its face
minimisers by the columns of T^-1 (Gohberg-Semencul: O(N log N) each).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.fft import next_fast_len
from scipy.linalg import solve_toeplitz

from .lms import Iterates
from .quadratic import QuadraticForm, Toeplitz

_REFINEMENTS = 1  # more stagnate at the round-off floor (full size: 1e-10 of the record)
_PASSES = 10000  # constraints taken in by the peak-limited active set, at most
_SLACK = 1e-12  # relative to the peak: beyond the bound


def _restricted(form: QuadraticForm, first: int, effort: float) -> tuple[np.ndarray, np.ndarray]:
    """First column of (T + beta I) on j >= first, and b there."""
    if not 0 <= first < form.length:
        raise ValueError(f"first sample {first} must be in [0, {form.length})")
    if effort < 0.0:
        raise ValueError(f"effort weight must be >= 0 J/N^2, got {effort!r}")
    column = form.column[:form.length - first].copy()
    column[0] += effort
    return column, form.linear[first:]


def exact_optimum(form: QuadraticForm, first: int = 1, effort: float = 0.0) -> np.ndarray:
    """The record (N,) in N that minimises the cost exactly."""
    column, b = _restricted(form, first, effort)
    product = Toeplitz(column)
    y = solve_toeplitz(column, -b)
    for _ in range(_REFINEMENTS):
        y += solve_toeplitz(column, -b - product(y))
    x = np.zeros(form.length)
    x[first:] = y
    return x


def conjugate_gradient(form: QuadraticForm, iterations: int, first: int = 1,
                       effort: float = 0.0) -> Iterates:
    """``iterations`` steps of conjugate gradient from x = 0; energies are E(x) in J."""
    column, b = _restricted(form, first, effort)
    matrix = Toeplitz(column)
    y = np.zeros(b.size)
    residual = -b.copy()
    direction = residual.copy()
    rr = residual @ residual
    records = []
    for k in range(iterations + 1):
        x = np.zeros(form.length)
        x[first:] = y
        records.append(x)
        if k == iterations or rr == 0.0:
            break
        product = matrix(direction)
        step = rr / (direction @ product)
        y = y + step * direction
        residual = residual - step * product
        rr_next = residual @ residual
        direction = residual + (rr_next / rr) * direction
        rr = rr_next
    stacked = np.array(records)
    per_receiver = form.receiver_energies(stacked)
    return Iterates(stacked, per_receiver.sum(axis=1), per_receiver, float("nan"), form.e0)


def peak_limited_optimum(form: QuadraticForm, peak: float, first: int = 1,
                         effort: float = 0.0, start: np.ndarray | None = None) -> np.ndarray:
    """The best record with |x_j| <= ``peak`` (N): the minimum of the convex problem, by
    ``dual_active_set`` from the unconstrained optimum (``start``, the ``exact_optimum``
    if known) with the columns of T^-1 by Gohberg-Semencul."""
    if not peak > 0.0:
        raise ValueError(f"peak force limit must be > 0 N, got {peak!r}")
    column, _ = _restricted(form, first, effort)
    n = column.size
    y_free = (exact_optimum(form, first, effort) if start is None
              else np.asarray(start, dtype=float))[first:]
    product, inverse = Toeplitz(column), ToeplitzInverse(column)
    x = np.zeros(form.length)
    x[first:] = dual_active_set(y_free, lambda j: inverse(np.eye(1, n, j)[0], product), peak)
    return x


def dual_active_set(y_free: np.ndarray, column_of: Callable[[int], np.ndarray],
                    peak: float) -> np.ndarray:
    """The minimiser y of (y - y*)' A (y - y*) with |y_j| <= ``peak``, from the free
    minimiser y* (``y_free``) and the columns of A^-1 (``column_of(j)``, each asked once).

    Dual active set (Goldfarb and Idnani): the constraints s_j y_j <= peak, s_j = +-1,
    are taken in one at a time, the farthest-violated first, and dropped when their
    multiplier u_j (>= 0) would turn negative; every y on the way is
    y* - sum_j u_j s_j w_j with w_j the column j of A^-1. It ends when no sample is
    beyond the bound: then the conditions of optimality (KKT) hold."""
    columns: dict[int, np.ndarray] = {}

    def cached(j: int) -> np.ndarray:
        if j not in columns:
            columns[j] = column_of(j)
        return columns[j]

    active: list[int] = []  # held samples
    sign: list[float] = []  # their bound's sign
    u: list[float] = []  # their multipliers
    y = y_free
    for _ in range(_PASSES):
        beyond = np.abs(y) - peak
        beyond[active] = 0.0
        q = int(np.argmax(beyond))
        if beyond[q] <= _SLACK * peak:
            y = y.copy()
            y[active] = peak * np.asarray(sign)
            return y
        s_q, u_q = float(np.sign(y[q])), 0.0
        while True:  # raise u_q until q is held, dropping what would turn negative
            samples, signs = np.array(active + [q], dtype=int), np.array(sign + [s_q])
            w = np.column_stack([cached(j) for j in samples])
            dual = signs[:, None] * w[samples] * signs[None, :]  # s_i (A^-1)_ij s_j
            r = np.linalg.solve(dual[:-1, :-1], dual[:-1, -1]) if active else np.zeros(0)
            kappa = dual[-1, -1] - dual[-1, :-1] @ r
            full = (s_q * y[q] - peak) / kappa
            ratios = np.where(r > 0.0, np.asarray(u) / np.where(r > 0.0, r, 1.0), np.inf)
            drop = int(np.argmin(ratios)) if active else -1
            step = min(full, ratios[drop]) if active else full
            u = list(np.asarray(u) - step * r)
            u_q += step
            y = y_free - w @ (signs * np.r_[u, u_q])
            if step == full:
                active, sign, u = active + [q], sign + [s_q], u + [u_q]
                break
            del active[drop], sign[drop], u[drop]
    raise ArithmeticError(f"peak-limited optimum: not found in {_PASSES} passes")


class ToeplitzInverse:
    """T^-1 of a symmetric positive definite Toeplitz matrix T of first ``column``, by the
    Gohberg-Semencul formula T^-1 = (L(u) L(u)' - L(v) L(v)') / u_0 from the first column
    u of T^-1 (Levinson, refined) and v = (0, u_(N-1), ..., u_1); L(a) is the lower
    triangular Toeplitz matrix of first column a, applied by FFT: O(N log N) a product."""

    def __init__(self, column: np.ndarray) -> None:
        column = np.asarray(column, dtype=float)
        self.size = column.size
        self._length = next_fast_len(2 * self.size, real=True)
        unit = np.eye(1, self.size)[0]
        u = solve_toeplitz(column, unit)
        self._set(u)
        u = u + self(unit - Toeplitz(column)(u))
        self._set(u)

    def _set(self, u: np.ndarray) -> None:
        self._first = u[0]
        self._spectra = [np.fft.rfft(a, self._length) for a in (u, np.r_[0.0, u[:0:-1]])]

    def _lower(self, spectrum: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.fft.irfft(spectrum * np.fft.rfft(x, self._length), self._length)[:self.size]

    def __call__(self, x: np.ndarray, product: Toeplitz | None = None) -> np.ndarray:
        """T^-1 x; with T's ``product`` given, refined once against it."""
        y = sum(sign * self._lower(spectrum, self._lower(spectrum, x[::-1])[::-1])
                for sign, spectrum in zip((1.0, -1.0), self._spectra, strict=True)) / self._first
        return y if product is None else y + self(x - product(y))
