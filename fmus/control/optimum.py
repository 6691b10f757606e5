"""The best force record on the quadratic form: accelerated iteration and exact optimum.

All minimise E(x) + beta sum_j x_j^2 (``effort`` beta in J/N^2, 0 by default) over
records with x_j = 0 for j < ``first``. The restriction of T to j >= first is again
symmetric Toeplitz (also for a circulant T), so the exact optimum solves a Toeplitz
system by Levinson recursion (scipy.linalg.solve_toeplitz), refined by residual
correction. ``conjugate_gradient`` is the accelerated iteration on the same cost;
``peak_limited_optimum`` adds |x_j| <= peak (N) by L-BFGS-B.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_toeplitz
from scipy.optimize import minimize

from .lms import Iterates
from .quadratic import QuadraticForm, Toeplitz

_REFINEMENTS = 3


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
    records = np.array(records)
    per_receiver = form.receiver_energies(records)
    return Iterates(records, per_receiver.sum(axis=1), per_receiver, float("nan"), form.e0)


def peak_limited_optimum(form: QuadraticForm, peak: float, first: int = 1,
                         effort: float = 0.0) -> np.ndarray:
    """The best record with |x_j| <= ``peak`` (N), by L-BFGS-B on the exact cost."""
    if not peak > 0.0:
        raise ValueError(f"peak force limit must be > 0 N, got {peak!r}")
    column, b = _restricted(form, first, effort)
    scale = float(column[0])  # J/N^2: makes the cost of order one
    matrix = Toeplitz(column)

    def cost(y: np.ndarray) -> tuple[float, np.ndarray]:
        ty = matrix(y)
        return float(y @ ty + 2.0 * b @ y) / scale, 2.0 * (ty + b) / scale

    start = np.clip(exact_optimum(form, first, effort)[first:], -peak, peak)
    result = minimize(cost, start, jac=True, method="L-BFGS-B",
                      bounds=[(-peak, peak)] * b.size,
                      options={"maxiter": 2000, "ftol": 1e-15, "gtol": 1e-12})
    x = np.zeros(form.length)
    x[first:] = result.x
    return x
