"""Simply supported Kirchhoff plate by modal superposition, stepped exactly.

Deflection w(x, y, t) = sum_k phi_k(x, y) q_k(t), positive downward, with
phi_k = sin(n pi x / Lx) sin(m pi y / Ly). Each modal coordinate obeys

    q_k'' + 2 delta_k q_k' + omega_k^2 q_k = f_k(t) / M,   delta_k = eta omega_k / 2,

where M = rho h Lx Ly / 4 and f_k = sum_j phi_k(x_j) F_j for point forces F_j
(positive downward). Over a step of length h each force is linear in time between
its value at the start and its value at the end (first-order hold); the step is the
exact solution of that linear ODE, stable and exact for any h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .materials import Plate


@dataclass(frozen=True)
class PlateModes:
    """The modes of a plate kept below a frequency limit, sorted by frequency."""

    n: np.ndarray  # mode index along x, >= 1
    m: np.ndarray  # mode index along y, >= 1
    omega: np.ndarray  # undamped angular frequency, rad/s
    decay: np.ndarray  # delta = eta omega / 2, 1/s
    damped_omega: np.ndarray  # Theta = omega sqrt(1 - eta^2/4), rad/s
    modal_mass: float  # kg
    length_x: float  # m
    length_y: float  # m

    @property
    def count(self) -> int:
        return int(self.n.size)

    @property
    def frequency(self) -> np.ndarray:
        """Undamped frequencies in Hz."""
        return self.omega / (2.0 * math.pi)

    def shapes(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Mode shapes at points: array of shape (points, modes) (a 1-D point gives (modes,))."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        sx = np.sin(np.multiply.outer(x, self.n * (math.pi / self.length_x)))
        sy = np.sin(np.multiply.outer(y, self.m * (math.pi / self.length_y)))
        return sx * sy

    def subset(self, count: int) -> PlateModes:
        """The ``count`` lowest modes."""
        return PlateModes(
            self.n[:count], self.m[:count], self.omega[:count], self.decay[:count],
            self.damped_omega[:count], self.modal_mass, self.length_x, self.length_y,
        )


def plate_modes(plate: Plate, omega_max: float) -> PlateModes:
    """All modes with omega_nm < ``omega_max`` (rad/s), sorted by frequency.

    omega_nm = sqrt(B / (rho h)) [(n pi / Lx)^2 + (m pi / Ly)^2].
    """
    if not omega_max > 0.0:
        raise ValueError(f"omega_max must be > 0 rad/s, got {omega_max}")
    wave_speed = math.sqrt(plate.bending_stiffness / plate.mass_per_area)
    kx = math.pi / plate.length_x
    ky = math.pi / plate.length_y
    n_max = int(math.sqrt(omega_max / wave_speed) / kx) + 1
    n = np.arange(1, n_max + 1)
    m_max = int(math.sqrt(omega_max / wave_speed) / ky) + 1
    m = np.arange(1, m_max + 1)
    nn, mm = np.meshgrid(n, m, indexing="ij")
    omega = wave_speed * ((nn * kx) ** 2 + (mm * ky) ** 2)
    keep = omega < omega_max
    order = np.argsort(omega[keep], kind="stable")
    omega = omega[keep][order]
    eta = plate.loss_factor
    return PlateModes(
        n=nn[keep][order],
        m=mm[keep][order],
        omega=omega,
        decay=0.5 * eta * omega,
        damped_omega=omega * math.sqrt(1.0 - 0.25 * eta * eta),
        modal_mass=plate.modal_mass,
        length_x=plate.length_x,
        length_y=plate.length_y,
    )


@dataclass(frozen=True)
class StepCoefficients:
    """Exact one-step map of every mode for a step h, with first-order-hold forcing.

    q+ = qq q + qv v + q0 f0 + q1 f1,  v+ = vq q + vv v + v0 f0 + v1 f1,
    where f0, f1 are the modal forces (N) at the start and at the end of the step.
    """

    qq: np.ndarray
    qv: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    vq: np.ndarray
    vv: np.ndarray
    v0: np.ndarray
    v1: np.ndarray


def step_coefficients(modes: PlateModes, h: float) -> StepCoefficients:
    """The exact first-order-hold step of length ``h`` seconds for all ``modes``."""
    return oscillator_step(modes.omega, modes.decay, modes.damped_omega, modes.modal_mass, h)


def oscillator_step(omega: np.ndarray, decay: np.ndarray, damped_omega: np.ndarray,
                    mass: float, h: float) -> StepCoefficients:
    """The same exact step of length ``h`` (s) for underdamped oscillators q'' + 2 delta q'
    + omega^2 q = f / mass: ``omega``, ``decay`` delta, ``damped_omega`` (1/s) as arrays."""
    return _step_coefficients(np.asarray(omega, float).tobytes(),
                              np.asarray(decay, float).tobytes(),
                              np.asarray(damped_omega, float).tobytes(), float(mass), float(h))


@lru_cache(maxsize=16)
def _step_coefficients(omega_b: bytes, decay_b: bytes, theta_b: bytes,
                       mass: float, h: float) -> StepCoefficients:
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"step size must be a finite number > 0 s, got {h}")
    w = np.frombuffer(omega_b)
    d = np.frombuffer(decay_b)
    th = np.frombuffer(theta_b)
    e = np.exp(-d * h)
    c = np.cos(th * h)
    s = np.sin(th * h)
    qq = e * (c + d / th * s)
    qv = e * s / th
    vq = -e * w * w / th * s
    vv = e * (c - d / th * s)
    # Forced response: q = Im(int_0^h e^{lam u} f(h - u) du) / (M Theta), lam = -d + i Theta;
    # with z = lam h, unit f1 (f = t/h) gives h phi2(z), unit f0 (f = 1 - t/h) h (phi1 - phi2).
    lam = -d + 1j * th
    phi1, phi2 = _phi_functions(lam * h)
    scale = h / (mass * th)
    q1 = scale * np.imag(phi2)
    q0 = scale * np.imag(phi1 - phi2)
    v1 = scale * np.imag(lam * phi2)
    v0 = scale * np.imag(lam * (phi1 - phi2))
    coefficients = StepCoefficients(qq, qv, q0, q1, vq, vv, v0, v1)
    for array in vars(coefficients).values():
        array.setflags(write=False)
    return coefficients


class PlateDynamics:
    """The modal state of a plate loaded by point forces at fixed points.

    ``points`` are (x, y) in m; forces are given in that order, positive downward.

    Each mode is held as one complex number z_k = q_k' + delta_k q_k + i Theta_k q_k
    (m/s), which obeys the first-order equation z_k' = lambda_k z_k + f_k / M with
    lambda_k = -delta_k + i Theta_k: a step is one complex product per mode plus the
    forces' terms, and every output is a real linear functional of (Re z, Im z).
    """

    def __init__(self, modes: PlateModes, points: list[tuple[float, float]]):
        self.modes = modes
        self.point_shapes = np.array([modes.shapes(x, y) for x, y in points])  # (P, K)
        # z and forces are replaced, never changed in place: outputs are kept per state
        self.z = np.zeros(modes.count, dtype=complex)  # the modal state (m/s)
        self.forces = np.zeros(len(points))  # forces at the end of the last step, N
        self._steps: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._predictors: dict[tuple[float, int], tuple[np.ndarray, ...]] = {}
        self._work = np.empty(modes.count, dtype=complex)  # scratch of a step
        # deflection and velocity at each point as rows over z viewed as floats: (2P, 2K)
        shapes = self.point_shapes
        self._point_rows = np.concatenate([np.stack([self._row(0.0, phi), self._row(phi, 0.0)])
                                           for phi in shapes])
        self._point_values: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # point: (z, values)
        self._lowest: tuple | None = None  # (z, (q, v) of the lowest modes) last read
        self._free: tuple = (None,) * 5  # (z, forces, h, point, the prediction's state part)
        self._lowest_rows: dict[int, np.ndarray] = {}  # count: rows giving (q, v)

    # -------------------------------------------------------------- the state
    @property
    def q(self) -> np.ndarray:
        """Modal displacements q_k (m), a new read-only array."""
        return self._freeze(self.z.imag / self.modes.damped_omega)

    @property
    def v(self) -> np.ndarray:
        """Modal velocities q_k' (m/s), a new read-only array."""
        m = self.modes
        return self._freeze(self.z.real - m.decay * (self.z.imag / m.damped_omega))

    def set_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Set the modal displacements q_k (m) and velocities q_k' (m/s)."""
        m = self.modes
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        self.z = (v + m.decay * q) + 1j * (m.damped_omega * q)

    def lowest(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """q_k (m) and q_k' (m/s) of the ``count`` lowest modes, read-only, once per state."""
        kept = self._lowest
        if kept is None or kept[0] is not self.z or kept[1].shape[1] != count:
            rows = self._lowest_rows.get(count)
            if rows is None:  # (q, v) = rows (2 count, 2 count) @ z[:count] viewed as floats
                m, index = self.modes, np.arange(count)
                rows = np.zeros((2, count, count, 2))
                rows[0, index, index, 1] = 1.0 / m.damped_omega[:count]
                rows[1, index, index, 0] = 1.0
                rows[1, index, index, 1] = -m.decay[:count] / m.damped_omega[:count]
                rows = self._lowest_rows[count] = rows.reshape(2 * count, 2 * count)
            values = (rows @ self.z[:count].view(float)).reshape(2, count)
            values.setflags(write=False)
            kept = self._lowest = (self.z, values)
        return kept[1][0], kept[1][1]

    def lowest_acceleration(self, count: int) -> np.ndarray:
        """q_k'' (m/s^2) of the ``count`` lowest modes, from the state and the current forces."""
        m = self.modes
        q, v = self.lowest(count)
        force = self.forces @ self.point_shapes[:, :count] / m.modal_mass
        return force - 2.0 * m.decay[:count] * v - m.omega[:count] ** 2 * q

    def modal_force(self, forces: np.ndarray) -> np.ndarray:
        """Modal forces f_k (N) of point forces (N)."""
        return np.asarray(forces, dtype=float) @ self.point_shapes

    def modal_acceleration(self) -> np.ndarray:
        """q_k'' (m/s^2) at the current time, from the state and the current forces."""
        return self.lowest_acceleration(self.modes.count)

    # ---------------------------------------------------------------- stepping
    def step(self, h: float, forces_end: np.ndarray) -> None:
        """Advance by ``h`` s with forces linear from their last values to ``forces_end``.

        The new state is a new array (states read before stay as they were).
        """
        free, from_f0, from_f1 = self._step(h)
        z = np.multiply(free, self.z)
        work = self._work
        for point, force in enumerate(self.forces.tolist()):
            if force:
                z += np.multiply(from_f0[point], force, out=work)
        self.forces = np.array(forces_end, dtype=float)
        for point, force in enumerate(self.forces.tolist()):
            if force:
                z += np.multiply(from_f1[point], force, out=work)
        self.z = z

    def displacement(self, point: int) -> float:
        """Deflection (m, downward) at the ``point``-th force point."""
        return float(self._point(point)[0])

    def velocity(self, point: int) -> float:
        """Deflection velocity (m/s, downward) at the ``point``-th force point."""
        return float(self._point(point)[1])

    def prediction(self, h: float, point: int,
                   forces_end: np.ndarray) -> tuple[float, float, float, float]:
        """What a contact at ``point`` needs to solve the coming step of ``h`` s implicitly.

        Returns (w_free, v_free, compliance, velocity_compliance): the deflection (m)
        and velocity (m/s) at ``point`` at the end of the step if the force there
        ended the step at zero (all other forces at ``forces_end``), and their
        derivatives with respect to that end force (m/N, m/(s*N)). The true end
        deflection is w_free + compliance * F_end, which is exact for this step.
        """
        rows, from_f0, from_f1 = self._predictor(h, point)
        kept = self._free
        if not (kept[0] is self.z and kept[1] is self.forces and kept[2:4] == (h, point)):
            # the state's part, once per state
            free = rows @ self.z.view(float)
            if any(self.forces.tolist()):
                free += from_f0 @ self.forces
            kept = self._free = (self.z, self.forces, h, point, free)
        free = kept[4]
        end = [float(f) for f in forces_end]
        end[point] = 0.0
        if any(end):  # the other points' end forces: a new force there costs only this
            free = free + from_f1 @ np.array(end)
        return float(free[0]), float(free[1]), float(from_f1[0, point]), float(from_f1[1, point])

    # ----------------------------------------------------------------- private
    def _step(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The step of ``h`` s: exp(lambda h) (K,) and the terms (P, K) of unit start and
        end point forces, computed once per step size."""
        step = self._steps.get(h)
        if step is None:
            if len(self._steps) >= 16:
                self._steps.clear()
                self._predictors.clear()
            free, start, end = complex_step(self.modes, h)
            step = self._steps[h] = (free, start * self.point_shapes, end * self.point_shapes)
        return step

    def _predictor(self, h: float, point: int) -> tuple[np.ndarray, ...]:
        """Rows mapping z (as floats) to the end-of-step deflection and velocity at
        ``point`` with no force, (2, 2K), and the point forces' terms in them, (2, P)
        for the start forces and (2, P) for the end ones."""
        key = (h, point)
        if key not in self._predictors:
            free, from_f0, from_f1 = self._step(h)
            rows = self._point_rows[2 * point:2 * point + 2]
            forced = [(rows @ np.ascontiguousarray(terms).view(float).reshape(len(terms), -1).T)
                      for terms in (from_f0, from_f1)]
            phi = self.point_shapes[point]
            self._predictors[key] = (np.stack([self._row(0.0, phi, free),
                                               self._row(phi, 0.0, free)]), *forced)
        return self._predictors[key]

    def _row(self, along_v: np.ndarray | float, along_q: np.ndarray | float,
             factor: np.ndarray | None = None) -> np.ndarray:
        """The row (2K,) over z viewed as (Re z_k, Im z_k) pairs giving
        sum_k along_v_k v_k + along_q_k q_k of the state ``factor`` * z (default z)."""
        m = self.modes
        a = np.broadcast_to(along_v, (m.count,))
        b = (np.broadcast_to(along_q, (m.count,)) - a * m.decay) / m.damped_omega
        # a Re(g z) + b Im(g z) = (a Re g + b Im g) Re z + (b Re g - a Im g) Im z
        g = np.ones(m.count, dtype=complex) if factor is None else factor
        row = np.empty(2 * m.count)
        row[0::2] = a * g.real + b * g.imag
        row[1::2] = b * g.real - a * g.imag
        return row

    def _point(self, point: int) -> np.ndarray:
        """Deflection and velocity at the ``point``-th force point, (2,), once per state."""
        kept = self._point_values.get(point)
        if kept is None or kept[0] is not self.z:
            rows = self._point_rows[2 * point:2 * point + 2]
            kept = self._point_values[point] = (self.z, rows @ self.z.view(float))
        return kept[1]

    @staticmethod
    def _freeze(array: np.ndarray) -> np.ndarray:
        array.setflags(write=False)
        return array


def complex_step(modes: PlateModes, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact first-order-hold step of ``h`` s of z_k = q_k' + delta_k q_k + i Theta_k
    q_k: z+ = e^{lambda h} z + s_k f0 + e_k f1 for modal forces f0 at the start and f1 at
    the end (N), as (e^{lambda h}, s, e), each (K,) complex (s and e in m/(s N))."""
    return _complex_step(modes.decay.tobytes(), modes.damped_omega.tobytes(),
                         float(modes.modal_mass), float(h))


@lru_cache(maxsize=16)
def _complex_step(decay_b: bytes, theta_b: bytes, mass: float,
                  h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"step size must be a finite number > 0 s, got {h}")
    lam = -np.frombuffer(decay_b) + 1j * np.frombuffer(theta_b)
    phi1, phi2 = _phi_functions(lam * h)
    scale = h / mass
    arrays = (np.exp(lam * h), scale * (phi1 - phi2), scale * phi2)
    for array in arrays:
        array.setflags(write=False)
    return arrays


def _phi_functions(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """phi1(z) = (e^z - 1) / z and phi2(z) = (e^z - 1 - z) / z^2, accurate for small |z|."""
    phi1 = np.empty_like(z)
    phi2 = np.empty_like(z)
    small = np.abs(z) < 1.0
    zs = z[small]
    term1 = np.ones_like(zs)  # z^k / (k+1)!
    term2 = np.full_like(zs, 0.5)  # z^k / (k+2)!
    sum1, sum2 = term1.copy(), term2.copy()
    for k in range(1, 24):
        term1 = term1 * zs / (k + 1)
        term2 = term2 * zs / (k + 2)
        sum1 += term1
        sum2 += term2
    phi1[small], phi2[small] = sum1, sum2
    zl = z[~small]
    ez = np.exp(zl)
    phi1[~small] = (ez - 1.0) / zl
    phi2[~small] = (ez - 1.0 - zl) / (zl * zl)
    return phi1, phi2
