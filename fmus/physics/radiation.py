"""Sound radiation of the baffled plate: the Rayleigh integral with retarded time, modal form.

``Radiator.step(h, q, v)`` takes the acoustic modes' displacements q_k (m) and velocities
(m/s) at the start of the step and advances to its end the pressure at each receiver (Pa,
positive for compression), the radiated power (W) and energy (J). The deflection is
positive downward (fmus/physics/__init__.py), so the normal acceleration toward the
receivers (z > 0) is -w''. Within each interval of the sample grid (``sample_period`` T) a
mode's acceleration is one damped exponential, heard through the modal kernel C with exact
fractional delays; outputs at t + h read inputs up to t + h - D T only (D the bulk delay,
in samples), so any step up to ``max_step`` = (D - 1) T is exact. The derivation and the
symbols of the code (A, I, P, C, Y, N_f, N_b, S, H, Q): docs/physics/radiation.md.
"""

from __future__ import annotations

import hashlib
import math
from functools import cache, lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .cache import cached
from .materials import Air
from .plate import PlateModes, step_coefficients
from .receivers import Receivers

POWER_REFERENCE = 1e-12  # W
ENERGY_REFERENCE = 1e-12  # J
LEVEL_FLOOR = -300.0  # dB, the level given to a zero power or energy
_SNAP = 1e-5  # times closer than this (in sample periods) to a grid point are on it
_FREE_PHASE = 1.5 * math.pi  # Theta h above which a step is propagated freely
_QUADRATURE_TOLERANCE = 1e-12
_RECEIVER_CHUNK = 32
# the energy takes its modal form this many intervals after a forced one (setup: ~3 node sums)
_MODAL_AFTER = 4
_BLOCK = 16  # intervals evaluated together (16 to 32 cost the same; 16 holds less memory)
# this module's source (also in an FMU's bundle) keys the kernel cache: never an older kernel
_SOURCE = hashlib.sha256(__loader__.get_source(  # type: ignore[name-defined]  # set on import
    __name__).encode()).hexdigest()


def level(value: float, reference: float) -> float:
    """10 log10(value / reference) in dB, LEVEL_FLOOR for value <= 0."""
    if value <= 0.0:
        return LEVEL_FLOOR
    return max(10.0 * math.log10(value / reference), LEVEL_FLOOR)


def plate_elements(length_x: float, length_y: float,
                   element_size: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Midpoint-rule grid: element centres x (I,), y (I,) in m and the element area in m^2.

    Each side is cut into ceil(L / element_size) equal elements.
    """
    _check_positive("element_size", element_size, "m")
    nx = max(1, math.ceil(length_x / element_size - 1e-9))
    ny = max(1, math.ceil(length_y / element_size - 1e-9))
    dx, dy = length_x / nx, length_y / ny
    x, y = np.meshgrid((np.arange(nx) + 0.5) * dx, (np.arange(ny) + 0.5) * dy, indexing="ij")
    return x.ravel(), y.ravel(), dx * dy


class ReceiverSound:
    """Power, energy and their levels of a sound known at receivers: the base of the
    plate's Radiator and the sphere's SphereSound. A subclass sets ``receivers``,
    ``_impedance`` rho0 c0 (Pa s/m) and ``exposure`` int p_r^2 dt (R,) in Pa^2 s, and
    gives ``pressure`` (R,) in Pa at the present time."""

    receivers: Receivers
    _impedance: float

    if TYPE_CHECKING:  # a subclass's attributes or properties
        @property
        def exposure(self) -> np.ndarray: ...

        @property
        def pressure(self) -> np.ndarray: ...

    @property
    def receiver_energy(self) -> np.ndarray:
        """Energy through each receiver's area since start_time, in J.

        dA_r int p_r^2 dt / (rho0 c0); the sum over receivers is ``energy``.
        """
        return self.receivers.weights * self.exposure / self._impedance

    @property
    def power(self) -> float:
        """Instantaneous radiated power sum_r dA_r p_r^2 / (rho0 c0) in W."""
        pressure = self.pressure
        return float(self.receivers.weights @ (pressure * pressure)) / self._impedance

    @property
    def energy(self) -> float:
        """Radiated energy since start_time in J (the sum of receiver_energy)."""
        return float(np.sum(self.receiver_energy))

    @property
    def power_level(self) -> float:
        """Power level in dB re 1 pW (LEVEL_FLOOR for zero power)."""
        return level(self.power, POWER_REFERENCE)

    @property
    def energy_level(self) -> float:
        """Energy level in dB re 1 pJ (LEVEL_FLOOR for zero energy)."""
        return level(self.energy, ENERGY_REFERENCE)


class Radiator(ReceiverSound):
    """Pressures, power and energy radiated by the acoustic modes of a baffled plate.

    ``modes``: the acoustic modes (their q_k are the inputs); ``receivers``: points
    in the plate frame (m) with z >= 0 and their area weights. Outputs, at ``time``:
    ``pressure`` (R,) Pa, ``power`` W, ``energy`` J (since ``start_time``),
    ``receiver_energy`` (R,) J, ``exposure`` (R,) int p^2 dt in Pa^2 s, and the
    levels ``power_level`` dB re 1 pW and ``energy_level`` dB re 1 pJ.
    """

    # state that _reset sets (with units) and set_state restores
    time: float  # s
    _coefficient_interval: int
    _offset: float
    _reference_interval: int
    _reference: np.ndarray
    _settled_exposure: np.ndarray
    _completed_nodes: np.ndarray | None
    # outputs, computed when read (None until then)
    _pressure: np.ndarray | None
    _exposure: np.ndarray | None
    _power: float | None
    _carried: np.ndarray | None
    # a block's derived arrays (None while cleared)
    _block_p: np.ndarray | None
    _block_nodes: np.ndarray | None
    _block_ends: np.ndarray | None
    _block_exposure: np.ndarray | None
    _block_energy: np.ndarray | None

    def __init__(self, modes: PlateModes, receivers: Receivers, air: Air | None = None, *,
                 element_size: float = 0.02, sample_period: float = 2e-4,
                 start_time: float = 0.0, retarded_time: bool = True):
        air = Air() if air is None else air
        _check_positive("air density rho0", air.density, "kg/m^3")
        _check_positive("air sound speed c0", air.sound_speed, "m/s")
        _check_positive("sample_period", sample_period, "s")
        if not math.isfinite(start_time):
            raise ValueError(f"start_time must be a finite number of s, got {start_time!r}")
        if modes.count < 1:
            raise ValueError("modes must hold at least 1 mode")
        if not np.all(modes.damped_omega > 0.0):
            raise ValueError("every mode's damped angular frequency must be > 0 rad/s")
        if not isinstance(receivers, Receivers):
            raise ValueError("receivers must be a Receivers instance (count >= 1)")
        if np.any(receivers.positions[:, 2] < 0.0):
            raise ValueError("receivers must lie in the half space z >= 0 m")
        self.modes = modes
        self.receivers = receivers
        self.air = air
        self.sample_period = float(sample_period)
        self.start_time = float(start_time)
        self.retarded_time = bool(retarded_time)
        self._lam = -modes.decay + 1j * modes.damped_omega
        self._lam_key = self._lam.tobytes()
        self._impedance = air.density * air.sound_speed
        self._delay, kernel = self._kernel_of(float(element_size))
        self._bins = kernel.shape[2]
        # [C^T; P(N_b)^T] (K, J + 1, R): row J holds a block's base reference
        self._block_kernel = np.zeros((modes.count, self._bins + 1, receivers.count),
                                      dtype=complex)
        self._block_kernel[:, :self._bins] = kernel.transpose(0, 2, 1)
        self._kernel = self._block_kernel[:, :self._bins].transpose(0, 2, 1)  # C (K, R, J)
        self._history_length = self._delay + self._bins + _BLOCK
        self._amplitude_map = self._interval_amplitude_map()
        self._free_step = np.exp(self._lam * self.sample_period)
        self._free_step.setflags(write=False)
        # _powers' last call: (count, exp(lambda T count))
        self._kept_powers: tuple[int | None, np.ndarray | None] = (None, None)
        phase = np.minimum(modes.damped_omega * self.sample_period, 1.0)
        # innovations below 1e4 eps / phase^3 of the largest amplitude are round-off
        self._inverse_tolerance = phase**3 / (1e4 * np.finfo(float).eps)
        self._quadrature_frequency = 2.0 * float(np.max(np.abs(self._lam)))
        self._history_window = np.arange(self._bins)
        lag = np.subtract.outer(np.arange(_BLOCK), np.arange(_BLOCK))  # b - b'
        self._block_carry = np.where(lag >= 0, np.exp(np.multiply.outer(
            self._lam, np.maximum(lag, 0) * self.sample_period)), 0.0)  # (K, B, B)
        self._reset()

    # ----------------------------------------------------------------- outputs
    @property
    def max_step(self) -> float:
        """Longest communication step (s) for which the outputs need no future input."""
        return (self._delay - 1) * self.sample_period

    @property
    def completed_interval(self) -> int:
        """Index n of the last grid interval [t_n, t_n+1] the outputs have passed (-1: none)."""
        return self._completed

    @property
    def pressure(self) -> np.ndarray:
        """Pressures (R,) in Pa at ``time`` (read-only; computed once per step when read)."""
        if self._pressure is None:
            samples = self._coefficient_interval - self._reference_interval
            if samples == 0 and self._offset == self.sample_period:  # a forced interval's end
                assert self._block_ends is not None, "a forced interval's block is evaluated"
                self._pressure = self._block_ends[self._block_columns[self._reference_interval]]
            else:
                self._pressure = (self._factor() @ self._reference).real
                self._pressure.setflags(write=False)
        return self._pressure

    @property
    def power(self) -> float:
        """Instantaneous radiated power sum_r dA_r p_r^2 / (rho0 c0) in W (once per step)."""
        if self._power is None:
            self._power = super().power
        return self._power

    @property
    def exposure(self) -> np.ndarray:
        """int_start^time p_r^2 dt (R,) in Pa^2 s (read-only; computed when read)."""
        if self._exposure is None:
            self._exposure = self._settled_exposure + self._pending_exposure()
            self._exposure.setflags(write=False)
        return self._exposure

    @property
    def energy(self) -> float:
        """Radiated energy since start_time in J (the sum of receiver_energy to round-off)."""
        return self._energy + self._pending_energy

    def quadrature_rule(self) -> tuple[np.ndarray, np.ndarray]:
        """Offsets u_g (G,) in s within a grid interval and weights w_g (G,) in s of the
        Gauss-Legendre rule the energy integral uses over one whole interval."""
        return interval_rule(self._quadrature_frequency, 0.0, self.sample_period)

    def interval_pressure(self) -> np.ndarray:
        """Pressures (G, R) in Pa at t_n + u_g, the ``quadrature_rule`` nodes of the last
        completed interval n (zeros before the first): their weighted sum of squares over
        the receivers is the energy the interval added, to round-off."""
        if self._completed < 0:
            return np.zeros((self.quadrature_rule()[0].size, self.receivers.count))
        if self._completed_nodes is not None:  # summed by the energy rule when stepped whole
            return self._completed_nodes
        nodes = self._quadrature(0.0, self.sample_period)[0]
        factor = self._powers(self._completed_samples)[:, None]
        return ((nodes * factor).T @ self._completed_reference).real

    # --------------------------------------------------------------- stepping
    def step(self, h: float, q: np.ndarray, v: np.ndarray) -> None:
        """Take q_k (m) and q_k' (m/s) of the acoustic modes at ``time``; advance to time + h s."""
        _check_positive("step size h", h, "s")
        if h < _SNAP * self.sample_period:
            raise ValueError(f"step size h must be >= {_SNAP * self.sample_period:g} s, got {h!r}")
        q = self._modal_input("q", q)
        v = self._modal_input("v", v)
        x0 = self._position(self.time)
        x1 = self._position(self.time + h)
        n = math.floor(x0)
        n_last = math.ceil(x1) - 1
        if n_last - self._delay > math.floor(x0) - 1:
            raise ValueError(f"step size h = {h!r} s needs inputs after the current time; "
                             f"it must be <= max_step = {self.max_step:g} s")
        self._ingest(q, v)
        T = self.sample_period
        self._pressure = self._exposure = self._power = self._carried = None
        while True:
            u0, u1 = max(x0 - n, 0.0) * T, min(x1 - n, 1.0) * T
            self._advance_to(n)
            at_nodes = self._integrate(n - self._reference_interval, u0, u1)
            if x1 - n >= 1.0:  # interval n is complete
                self._completed = n
                self._completed_reference = self._reference
                self._completed_samples = n - self._reference_interval
                self._completed_nodes = at_nodes if u0 == 0.0 else None
            if n == n_last:
                self._offset = u1
                break
            n += 1
        self.time = self.time + h

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """The complete internal state: copies of numpy arrays and floats/ints."""
        return {
            "time": self.time,
            "input_time": self._input_time,
            "input_q": self._input_q.copy(),
            "input_v": self._input_v.copy(),
            "grid_index": self._grid_index,
            "grid_q": self._grid_q.copy(),
            "grid_v": self._grid_v.copy(),
            "amplitude": self._amplitude.copy(),
            "history": self._history.copy(),
            "last_forced": self._last_forced,
            "coefficient_interval": self._coefficient_interval,
            "offset": self._offset,
            "reference_interval": self._reference_interval,
            "reference": self._reference.copy(),
            "has_gram": int(self._gram is not None),
            "gram": np.zeros((0, 0), dtype=complex) if self._gram is None else self._gram.copy(),
            "moments": self._moments.copy(),
            "energy": self._energy,
            "pending_energy": self._pending_energy,
            "exposure": self._settled_exposure.copy(),
            "completed_interval": self._completed,
            "completed_samples": self._completed_samples,
            "completed_reference": self._completed_reference.copy(),
            "has_completed_nodes": int(self._completed_nodes is not None),
            "completed_nodes": (np.zeros((0, 0)) if self._completed_nodes is None
                                else self._completed_nodes.copy()),
            "block_start": self._block_start,
            "block_end": self._block_end,
            "block_base_interval": self._block_base_interval,
            "block_base": self._block_base.copy(),
        }

    def set_state(self, state: dict) -> None:
        """Restore a state from get_state (bit-exact: later steps repeat exactly)."""
        k, r = self.modes.count, self.receivers.count
        shapes = {"input_q": (k,), "input_v": (k,), "grid_q": (k,), "grid_v": (k,),
                  "amplitude": (k,), "history": (self._history_length, k),
                  "reference": (k, r), "gram": (k, 2 * k) if state["has_gram"] else (0, 0),
                  "moments": (k, 2 * k), "exposure": (r,), "completed_reference": (k, r),
                  "completed_nodes": ((self.quadrature_rule()[0].size, r)
                                      if state["has_completed_nodes"] else (0, 0)),
                  "block_base": (k, r)}
        for name, shape in shapes.items():
            if np.shape(state[name]) != shape:
                raise ValueError(f"state[{name!r}] must have shape {shape}, "
                                 f"got {np.shape(state[name])}")
        self.time = float(state["time"])
        self._input_time = float(state["input_time"])
        self._input_q = np.array(state["input_q"], dtype=float)
        self._input_v = np.array(state["input_v"], dtype=float)
        self._grid_index = int(state["grid_index"])
        self._grid_q = np.array(state["grid_q"], dtype=float)
        self._grid_v = np.array(state["grid_v"], dtype=float)
        self._amplitude = np.array(state["amplitude"], dtype=complex)
        self._history = np.array(state["history"], dtype=complex)
        self._last_forced = int(state["last_forced"])
        self._coefficient_interval = int(state["coefficient_interval"])
        self._offset = float(state["offset"])
        self._reference_interval = int(state["reference_interval"])
        self._reference = np.array(state["reference"], dtype=complex)
        self._gram = np.array(state["gram"], dtype=complex) if state["has_gram"] else None
        self._moments = np.array(state["moments"], dtype=complex)
        self._energy = float(state["energy"])
        self._pending_energy = float(state["pending_energy"])
        self._settled_exposure = np.array(state["exposure"], dtype=float)
        self._completed = int(state["completed_interval"])
        self._completed_samples = int(state["completed_samples"])
        self._completed_reference = np.array(state["completed_reference"], dtype=complex)
        self._completed_nodes = None
        if state["has_completed_nodes"]:
            self._completed_nodes = np.array(state["completed_nodes"], dtype=float)
            self._completed_nodes.setflags(write=False)
        self._block_start = int(state["block_start"])
        self._block_end = int(state["block_end"])
        self._block_base_interval = int(state["block_base_interval"])
        self._block_base = np.array(state["block_base"], dtype=complex)
        self._clear_block()
        if self._block_start <= self._coefficient_interval <= self._block_end:
            # a block still in use: the same rows and base give the same bits
            self._evaluate_block()
        self._pressure = self._exposure = self._power = self._carried = None

    # ---------------------------------------------------------------- private
    def _reset(self) -> None:
        k, r = self.modes.count, self.receivers.count
        self.time = self.start_time
        self._input_time = self.start_time
        self._input_q = np.zeros(k)
        self._input_v = np.zeros(k)
        self._grid_index = 0  # last grid point at or before the input time
        self._grid_q = np.zeros(k)  # modal state at that grid point
        self._grid_v = np.zeros(k)
        self._amplitude = np.zeros(k, dtype=complex)  # A_k of the interval ending there
        self._history = np.zeros((self._history_length, k), dtype=complex)  # I_k(n) at row n
        self._last_forced = -self._history_length  # the last interval n with I(n) != 0
        self._coefficient_interval = -1  # N of P(N): the interval of the present time
        self._offset = 0.0  # s, the present time t_N + offset
        # N_f and P(N_f) as (K, R): P is zero before the first sample
        self._reference_interval = -1
        self._reference = np.zeros((k, r), dtype=complex)
        self._gram = None  # [S | H] (K, 2K) of the reference, once a moment is taken
        self._moments = np.zeros((k, 2 * k), dtype=complex)  # sum F (F, F*) [Q | Q']
        self._energy = 0.0  # J, settled: up to the reference interval
        self._pending_energy = 0.0  # J, from the moments
        self._settled_exposure = np.zeros(r)  # Pa^2 s, up to the reference interval
        # the last grid interval passed whole: P there is its reference carried this many samples
        self._completed = -1
        self._completed_samples = 0
        self._completed_reference = self._reference
        self._completed_nodes = None  # its node pressures, if summed
        # the block evaluated together and its base reference (the rest derives from them)
        self._block_start, self._block_end = 0, -1
        self._block_base_interval = self._reference_interval
        self._block_base = self._reference
        self._clear_block()
        # outputs, computed when read
        self._pressure = self._exposure = self._power = self._carried = None

    def _clear_block(self) -> None:
        """Drop the block's derived arrays (its start, end and base are kept)."""
        self._block_columns: dict[int, int] = {}  # its forced intervals N: their column
        self._block_p = self._block_nodes = None  # P (K, s, R), node pressures (G, s, R)
        self._block_ends = None  # pressures at the intervals' ends (s, R)
        self._block_exposure = self._block_energy = None  # exposures (s, R), energies (s,)

    def _modal_input(self, name: str, value: np.ndarray) -> np.ndarray:
        array = np.array(value, dtype=float)  # a copy: the caller may reuse its buffer
        if array.shape != (self.modes.count,) or not np.isfinite(array).all():
            raise ValueError(f"{name} must be {self.modes.count} finite modal values, "
                             f"got shape {array.shape}")
        return array

    def _position(self, t: float) -> float:
        """Time t in sample periods from start_time, snapped to a grid point within _SNAP."""
        x = (t - self.start_time) / self.sample_period
        nearest = round(x)
        return float(nearest) if abs(x - nearest) <= _SNAP else x

    def _ingest(self, q: np.ndarray, v: np.ndarray) -> None:
        """Add the input state at ``time``, joined to the previous one by a linear modal force."""
        xa, xb = self._position(self._input_time), self._position(self.time)
        if xb - xa <= _SNAP:  # the first input, at start_time: it replaces the rest state
            if xb == self._grid_index:
                self._grid_q, self._grid_v = q.copy(), v.copy()
        else:
            h = (xb - xa) * self.sample_period
            for n in range(self._grid_index + 1, math.floor(xb) + 1):
                if n == xb:
                    qn, vn = q, v
                else:
                    qn, vn = self._interpolate(h, (n - xa) * self.sample_period, q, v)
                amplitude = self._amplitude_map @ np.concatenate([self._grid_q, self._grid_v,
                                                                  qn, vn])
                free = self._amplitude * self._free_step
                innovation = amplitude - free
                # the largest mode sets the pressure scale
                scale = np.maximum.reduce(np.abs(amplitude))
                relative = np.abs(innovation) * self._inverse_tolerance
                row = self._history[(n - 1) % self._history_length]
                if np.maximum.reduce(relative) <= scale:  # every innovation negligible
                    row[:] = 0.0
                    self._amplitude = free
                else:
                    negligible = relative <= scale
                    row[:] = np.where(negligible, 0.0, innovation)
                    self._amplitude = np.where(negligible, free, amplitude)
                    self._last_forced = n - 1
                self._grid_index, self._grid_q, self._grid_v = n, qn, vn
        self._input_time, self._input_q, self._input_v = self.time, q, v

    def _interpolate(self, h: float, s: float, qb: np.ndarray,
                     vb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Modal state at s (0 < s < h) into the input step of length h ending in (qb, vb)."""
        qa, va = self._input_q, self._input_v
        f0, f1 = _hold_forces(self.modes, h, qa, va, qb, vb)
        fs = f0 + (f1 - f0) * (s / h)
        c = step_coefficients(self.modes, s)
        return (c.qq * qa + c.qv * va + c.q0 * f0 + c.q1 * fs,
                c.vq * qa + c.vv * va + c.v0 * f0 + c.v1 * fs)

    def _interval_amplitude_map(self) -> np.ndarray:
        """(K, 4K) complex map from (q, q') at t_n and t_n+1, stacked as (q_n, q'_n, q_n+1,
        q'_n+1), to the interval's amplitudes A_k(n).

        With the equivalent linear force f(s) the acceleration is
        a = f/M - 2 delta q' - omega^2 q, and A = a(t_n) - i (a'(t_n) + delta a(t_n)) / Theta.
        """
        m, T = self.modes, self.sample_period
        columns = []
        for unit in np.eye(4):
            qa, va, qb, vb = (np.full(m.count, u) for u in unit)
            f0, f1 = _hold_forces(m, T, qa, va, qb, vb)
            a0 = f0 / m.modal_mass - 2.0 * m.decay * va - m.omega**2 * qa
            jerk = (f1 - f0) / (T * m.modal_mass) - 2.0 * m.decay * a0 - m.omega**2 * va
            columns.append(np.diag(a0 - 1j * (jerk + m.decay * a0) / m.damped_omega))
        return np.concatenate(columns, axis=1)

    def _factor(self) -> np.ndarray:
        """exp(lambda_k (time - t_Nf)) (K,): P(N_f) carried to the present time (once a step)."""
        if self._carried is None:
            samples = self._coefficient_interval - self._reference_interval
            within = (self._free_step if self._offset == self.sample_period  # on the grid
                      else np.exp(self._lam * self._offset))
            self._carried = within * self._powers(samples)
        return self._carried

    def _powers(self, samples: int) -> np.ndarray:
        """exp(lambda_k T samples) (K,), read-only: the free evolution over whole sample
        periods (the last count's is kept: a step's energy and pressures ask for it)."""
        if samples == 1:
            return self._free_step
        count, powers = self._kept_powers
        if count != samples or powers is None:  # powers is None only while count is
            powers = np.exp(self._lam * (samples * self.sample_period))
            powers.setflags(write=False)
            self._kept_powers = (samples, powers)
        return powers

    def _advance_to(self, n: int) -> None:
        """Carry P to interval n; a forced interval becomes the reference, the moments
        taken against the previous one settled into energy and exposure first. The
        first forced interval past the block starts the next block."""
        while self._coefficient_interval < n:
            interval = self._coefficient_interval = self._coefficient_interval + 1
            if interval > self._block_end:
                if interval - self._delay - self._bins + 1 > self._last_forced:
                    continue  # no innovation within the kernel's reach: free
                rows = (interval - self._delay - self._history_window) % self._history_length
                if not self._history[rows].any():
                    continue
                self._block_start = interval  # to _BLOCK on, as far as the ingested rows reach
                self._block_end = min(interval + _BLOCK, self._grid_index + self._delay) - 1
                self._block_base_interval = self._reference_interval
                self._block_base = self._reference
                self._evaluate_block()
            column = self._block_columns.get(interval)
            if column is None:
                continue
            self._settle()
            assert self._block_p is not None, "a forced interval's block is evaluated"
            self._reference, self._reference_interval = self._block_p[:, column], interval

    def _evaluate_block(self) -> None:
        """P (K, s, R) of the block's s forced intervals (docs/physics/radiation.md: Y by one
        small product per mode, then P by one with [C^T; P(N_b)^T]), their pressures at the
        nodes (G, s, R) and ends (s, R) in Pa, and the whole intervals' exposures (s, R)
        Pa^2 s and energies (s,) J."""
        start, count = self._block_start, self._block_end - self._block_start + 1
        lags = start - self._delay - self._history_window  # (J,)
        rows = np.add.outer(np.arange(count), lags) % self._history_length
        innovations = self._history[rows].transpose(2, 0, 1)  # (K, n, J): I(start + b - D - j)
        forced = np.flatnonzero(innovations.any(axis=(0, 2)))
        carried = np.matmul(self._block_carry[:, :count, :count], innovations)
        left = np.empty((self.modes.count, forced.size, self._bins + 1), dtype=complex)
        left[:, :, :self._bins] = carried[:, forced]
        left[:, :, self._bins] = np.exp(np.multiply.outer(
            self._lam, (start + forced - self._block_base_interval) * self.sample_period))
        self._block_kernel[:, self._bins] = self._block_base
        active = np.flatnonzero(innovations.any(axis=(1, 2)))  # the modes forced here
        if 2 * active.size > self.modes.count:  # one product (Y zero where not forced)
            self._block_p = np.matmul(left, self._block_kernel)  # (K, s, R)
        else:  # the others carried freely
            self._block_p = left[:, :, self._bins, None] * self._block_base[:, None, :]
            for k in active:
                self._block_p[k] = left[k] @ self._block_kernel[k]
        nodes, weights, _ = self._quadrature(0.0, self.sample_period)
        ends = np.concatenate([nodes, self._free_step[:, None]], axis=1)  # u_g and T
        pressure = (ends.T @ self._block_p.reshape(self.modes.count, -1)).real
        pressure = pressure.reshape(weights.size + 1, forced.size, self.receivers.count)
        pressure.setflags(write=False)
        self._block_nodes, self._block_ends = pressure[:-1], pressure[-1]
        exposure = np.tensordot(weights, self._block_nodes * self._block_nodes, 1)  # (s, R)
        self._block_columns = {start + int(b): column for column, b in enumerate(forced)}
        self._block_exposure = exposure
        self._block_energy = exposure @ self.receivers.weights / self._impedance

    def _settle(self) -> None:
        """Add the moments' energy and exposure to the settled ones; clear the moments."""
        if self._gram is None:
            return
        self._settled_exposure = self._settled_exposure + self._pending_exposure()
        self._energy, self._pending_energy = self._energy + self._pending_energy, 0.0
        self._gram = None
        self._moments = np.zeros_like(self._moments)

    def _pending_exposure(self) -> np.ndarray:
        """int p_r^2 dt (R,) in Pa^2 s over the moments taken against the reference."""
        if self._gram is None:
            return np.zeros(self.receivers.count)
        transposed = self._reference.T  # (R, K)
        both = np.concatenate([transposed, transposed.conj()], axis=1)  # (R, 2K)
        return 0.5 * np.einsum("rk,rk->r", transposed @ self._moments, both).real

    def _integrate(self, samples: int, u0: float, u1: float) -> np.ndarray | None:
        """Add int_u0^u1 p^2 dt of the interval ``samples`` after the reference's: by the
        pressures at the nodes up to _MODAL_AFTER intervals on (returned, (G, R) Pa,
        read-only), by the moments later (None)."""
        nodes, weights, moments = self._quadrature(u0, u1)
        if samples < _MODAL_AFTER:
            if samples == 0 and u0 == 0.0 and u1 == self.sample_period:  # whole and forced
                column = self._block_columns[self._reference_interval]  # evaluated with its block
                assert self._block_nodes is not None and self._block_exposure is not None \
                    and self._block_energy is not None, "a forced interval's block is evaluated"
                p, exposure = self._block_nodes[:, column], self._block_exposure[column]
                energy = float(self._block_energy[column])
            else:
                at_nodes = nodes * self._powers(samples)[:, None] if samples else nodes
                p = (at_nodes.T @ self._reference).real  # (G, R)
                exposure = weights @ (p * p)
                energy = float(self.receivers.weights @ exposure) / self._impedance
                p.setflags(write=False)
            self._settled_exposure = self._settled_exposure + exposure
            self._energy += energy
            return p
        if self._gram is None:
            weighted = self._reference * self.receivers.weights
            self._gram = weighted @ np.concatenate([self._reference.T,
                                                    self._reference.T.conj()], axis=1)
        carried = self._powers(samples)
        taken = np.multiply.outer(carried, np.concatenate([carried, carried.conj()])) * moments
        self._moments = self._moments + taken
        gained = np.dot(self._gram.ravel(), taken.ravel()).real
        self._pending_energy += 0.5 * gained / self._impedance
        return None

    def _quadrature(self, u0: float, u1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """exp(lambda u) at the Gauss nodes u in [u0, u1] (K, G), their weights (G,) and
        the moments [Q | Q'] (K, 2K)."""
        return _exponentials(self._lam_key, self._quadrature_frequency, u0, u1)

    def _kernel_of(self, element_size: float) -> tuple[int, np.ndarray]:
        """``_build_kernel``, from the on-disk cache when it holds the same inputs."""
        m, r = self.modes, self.receivers
        parts = [_SOURCE, m.n, m.m, m.omega, m.decay, m.damped_omega, m.length_x,
                 m.length_y, r.positions, self.air.density, self.air.sound_speed,
                 element_size, self.sample_period, self.retarded_time]

        def build() -> dict[str, np.ndarray]:
            delay, kernel = self._build_kernel(element_size)
            return {"delay": np.array(delay), "kernel": kernel}

        arrays = cached("radiation-kernel", parts, build)
        return int(arrays["delay"]), arrays["kernel"]

    def _build_kernel(self, element_size: float) -> tuple[int, np.ndarray]:
        """Bulk delay D (samples) and the kernel C as (K, R, J) complex, Pa per m/s^2."""
        m, T = self.modes, self.sample_period
        x, y, area = plate_elements(m.length_x, m.length_y, element_size)
        elements = np.column_stack([x, y, np.zeros_like(x)])
        positions = self.receivers.positions
        distance = np.linalg.norm(positions[:, None, :] - elements[None, :, :], axis=2)
        if not np.all(distance > 0.0):
            raise ValueError("receivers must not coincide with a plate element centre")
        if self.retarded_time:
            delay = distance / self.air.sound_speed
        else:
            centre = np.array([0.5 * m.length_x, 0.5 * m.length_y, 0.0])
            to_centre = np.linalg.norm(positions - centre, axis=1)
            delay = np.repeat(to_centre[:, None] / self.air.sound_speed, x.size, axis=1)
        samples = delay / T
        whole = np.floor(samples)
        bulk = int(whole.min())
        if bulk < 2:
            raise ValueError(f"every receiver must be at least 2 sample periods of sound travel "
                             f"(2 c0 T = {2 * self.air.sound_speed * T:g} m) from the plate; "
                             f"reduce sample_period or move the receivers")
        bins = (whole - bulk).astype(np.int64)
        fraction = samples - whole
        count_j = int(bins.max()) + 1
        shapes = m.shapes(x, y)  # (I, K)
        scale = -self.air.density / (2.0 * math.pi) * area / distance  # (R, I)
        k_count, r_count = m.count, self.receivers.count
        kernel = np.zeros((r_count, k_count, count_j), dtype=complex)
        mode_index = np.arange(k_count)
        for start in range(0, r_count, _RECEIVER_CHUNK):
            rows = slice(start, min(start + _RECEIVER_CHUNK, r_count))
            tau = fraction[rows, :, None] * T  # (c, I, 1)
            # scale * phi * exp(-lambda tau), lambda = -delta + i Theta, in real arithmetic
            magnitude = scale[rows, :, None] * shapes[None] * np.exp(m.decay * tau)  # (c, I, K)
            phase = m.damped_omega * tau
            local = np.arange(magnitude.shape[0])[:, None, None]
            index = ((local * k_count + mode_index) * count_j + bins[rows, :, None]).ravel()
            size = magnitude.shape[0] * k_count * count_j
            flat = (np.bincount(index, (magnitude * np.cos(phase)).ravel(), size)
                    - 1j * np.bincount(index, (magnitude * np.sin(phase)).ravel(), size))
            kernel[rows] = flat.reshape(magnitude.shape[0], k_count, count_j)
        return bulk, np.ascontiguousarray(kernel.transpose(1, 0, 2))


def _hold_forces(modes: PlateModes, h: float, qa: np.ndarray, va: np.ndarray,
                 qb: np.ndarray, vb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Modal forces (N) at both ends of the linear force that takes (qa, va) to (qb, vb) in h s.

    Zero (free motion from the earlier state) for modes with Theta h > 1.5 pi.
    """
    c = step_coefficients(modes, h)
    dq = qb - c.qq * qa - c.qv * va
    dv = vb - c.vq * qa - c.vv * va
    determinant = c.q0 * c.v1 - c.q1 * c.v0
    held = modes.damped_omega * h <= _FREE_PHASE
    safe = np.where(held, determinant, 1.0)
    f0 = np.where(held, (c.v1 * dq - c.q1 * dv) / safe, 0.0)
    f1 = np.where(held, (c.q0 * dv - c.v0 * dq) / safe, 0.0)
    return f0, f1


@lru_cache(maxsize=64)
def _exponentials(lam_bytes: bytes, frequency: float, u0: float,
                  u1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lam = np.frombuffer(lam_bytes, dtype=complex)
    offsets, weights = interval_rule(frequency, u0, u1)
    nodes = np.exp(np.multiply.outer(lam, offsets))
    moments = (nodes * weights) @ np.concatenate([nodes.T, nodes.T.conj()], axis=1)
    for array in (nodes, moments):
        array.setflags(write=False)
    return nodes, weights, moments


def interval_rule(frequency: float, u0: float, u1: float) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes (G,) and weights (G,) on [u0, u1] (s) that integrate
    exp(i ``frequency`` u) (rad/s) to _QUADRATURE_TOLERANCE."""
    length = u1 - u0
    x, w = _legendre(gauss_count(frequency * length))
    offsets, weights = u0 + 0.5 * length * (x + 1.0), 0.5 * length * w
    offsets.setflags(write=False)
    weights.setflags(write=False)
    return offsets, weights


@cache
def _legendre(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights (count,) on [-1, 1]."""
    return np.polynomial.legendre.leggauss(count)


def gauss_count(phase: float) -> int:
    """Gauss-Legendre nodes that integrate exp(i phase x) on [0, 1] to _QUADRATURE_TOLERANCE.

    Error bound phase^(2G) (G!)^4 / ((2G + 1) ((2G)!)^3) for the 2G-th derivative.
    """
    if phase <= 0.0:
        return 1
    log_phase = math.log(phase)
    for count in range(1, 64):
        log_error = (2 * count * log_phase + 4 * math.lgamma(count + 1)
                     - math.log(2 * count + 1) - 3 * math.lgamma(2 * count + 1))
        if log_error < math.log(_QUADRATURE_TOLERANCE):
            return count
    return 64


def _check_positive(name: str, value: float, unit: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating) \
            or not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0 {unit}, got {value!r}")
