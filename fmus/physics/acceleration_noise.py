"""Acceleration noise: the sound of the sphere's own deceleration in contact, by the baffle.

``SphereSound`` takes the contact force on the sphere (N, pushing it away from the plate,
linear over each step) and gives the pressure (Pa, positive for compression), power (W)
and energy (J) at the receivers, of a rigid sphere of radius a touching the rigid baffle
z = 0, with its mirror image. The source Y (m^4/s^2) of its exact dipole field obeys
tau^2 Y'' + 2 tau Y' + 2 Y = -a^3 F_c / m, tau = a / c0 (eq. (1) of
docs/physics/acceleration-noise.md, which has the derivation): stepped exactly on the grid
of ``sample_period`` and interpolated (cubic Hermite) at each receiver's retarded time.
"""

from __future__ import annotations

import math

import numpy as np

from .materials import Air
from .plate import oscillator_step
from .radiation import ReceiverSound
from .receivers import Receivers

_SNAP = 1e-6  # times this close (in sample periods) to a grid point are on it
_CHUNK = 1024  # grid samples advanced before the receivers are integrated
_BLOCK = 128  # receiver-grid samples evaluated at once
_QUIET = 1e-13  # source state below this fraction of its peak is set to zero


class SphereSound(ReceiverSound):
    """Pressures, power and energy of a sphere's acceleration noise (with its image).

    ``radius`` a (m) and ``mass`` m (kg) of the sphere, ``point`` (x, y) in m where it
    touches the plane z = 0, ``receivers`` in the plate frame with z >= 0. The input is
    the contact force on the sphere (N, pushing it away from the plate) at the end of
    each ``step``. ``image=False`` leaves the baffle out (the sphere in free air, for
    checks). Outputs at ``time``: ``pressure`` (R,) Pa, ``power`` W, ``energy`` J
    (since ``start_time``), ``power_level`` dB re 1 pW, ``energy_level`` dB re 1 pJ.
    """

    # state that _reset sets (with units) and set_state restores
    time: float  # s
    exposure: np.ndarray  # int p^2 dt (R,), Pa^2 s
    _y: float
    _yd: float
    _sample: int
    _peak: float
    _ring: np.ndarray
    _active: np.ndarray
    _pressure_time: float

    def __init__(self, radius: float, mass: float, point: tuple[float, float],
                 receivers: Receivers, air: Air | None = None, *,
                 sample_period: float = 1e-6, start_time: float = 0.0, image: bool = True):
        air = Air() if air is None else air
        for name, value, unit in (("radius", radius, "m"), ("mass", mass, "kg"),
                                  ("sample_period", sample_period, "s"),
                                  ("air density", air.density, "kg/m^3"),
                                  ("sound speed", air.sound_speed, "m/s")):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0 {unit}, got {value!r}")
        if not isinstance(receivers, Receivers) or np.any(receivers.positions[:, 2] < 0.0):
            raise ValueError("receivers must be a Receivers instance in the half space z >= 0 m")
        self.radius, self.mass, self.air = float(radius), float(mass), air
        self.receivers = receivers
        self.sample_period = T = float(sample_period)
        self.start_time = float(start_time)
        c, rho = air.sound_speed, air.density
        self._tau = tau = radius / c
        self._oscillator = (np.array([math.sqrt(2.0) / tau]), np.array([1.0 / tau]),
                            np.array([1.0 / tau]))  # omega, delta, damped omega (1/s)
        self._drive = -radius * c * c / mass  # (1) divided by tau^2: Y'' + ... = drive F_c
        self._grid_step = oscillator_step(*self._oscillator, 1.0, T)
        # sources (sphere, image): centre height, direction of motion (z component)
        sources = [(radius, 1.0), (-radius, -1.0)] if image else [(radius, 1.0)]
        rows = []
        for height, direction in sources:
            offset = receivers.positions - np.array([point[0], point[1], height])
            distance = np.linalg.norm(offset, axis=1)
            cosine = direction * offset[:, 2] / distance
            rows.append((-rho * cosine / (c * distance), -rho * cosine / distance**2,
                         (distance - radius) / c))
        self._alpha, self._beta, delay = (np.stack(q, axis=1) for q in zip(*rows, strict=True))
        self._delay = delay  # (R, S) s
        samples = delay / T
        if samples.min() < 2.0:
            raise ValueError(f"every receiver must be at least 2 sample periods of sound travel "
                             f"({2 * c * T:g} m) from the sphere's surface")
        whole = np.floor(samples).astype(np.int64)
        self._lag = whole + 1  # receiver-grid sample j reads source samples j - lag (+ 1)
        self._lag_min, self._lag_max = int(self._lag.min()), int(self._lag.max())
        self._weights = self._weights_at(1.0 - (samples - whole))  # (R, S, 2, 3)
        self._length = self._lag_max + _CHUNK + 4
        self._impedance = rho * c
        self._reset()

    # ----------------------------------------------------------------- outputs
    @property
    def pressure(self) -> np.ndarray:
        """Pressure (R,) in Pa at ``time`` (evaluated once per time; zero while no sound
        passes any receiver)."""
        if self._pressure_time != self.time:
            now = (self.time - self.start_time) / self.sample_period
            oldest = max(math.floor(now - self._lag_max) - 1, 0)
            window = np.arange(oldest, math.floor(now - self._lag_min) + 3) % self._length
            if self._active[window].any():
                x = (self.time - self._delay - self.start_time) / self.sample_period
                nearest = np.round(x)
                x = np.where(np.abs(x - nearest) <= _SNAP, nearest, x)
                k = np.floor(x).astype(np.int64)
                self._pressure = self._combine(k, self._weights_at(x - k))
            else:
                self._pressure = np.zeros(self.receivers.count)
            self._pressure_time = self.time
        return self._pressure

    # --------------------------------------------------------------- stepping
    def start(self, force: float) -> None:
        """Take the contact force (N) at start_time (before the first step)."""
        self.force = self._state_force = float(force)
        self._ring[0] = (0.0, 0.0, self._drive * self.force)
        self._active[0] = self.force != 0.0

    def step(self, h: float, force: float) -> None:
        """Advance by ``h`` s to the contact force ``force`` (N) at its end, linear over it."""
        if not (math.isfinite(h) and h > 0.0):
            raise ValueError(f"step size h must be a finite number > 0 s, got {h!r}")
        if not math.isfinite(force):
            raise ValueError(f"force must be finite (N), got {force!r}")
        t0, f0, end = self.time, self.force, self.time + h
        last = math.floor(self._position(end))
        while self._sample < last:
            upto = min(last, self._sample + _CHUNK)
            self._advance_grid(upto, t0, h, f0, force)
            self._integrate(upto)
        if self._position(end) > self._sample:  # off the grid: the state at the end
            self._advance_to(end, self._force_at(end, t0, h, f0, force))
        self.time, self.force = end, float(force)
        if f0 == 0.0 and force == 0.0 and abs(self._y) + self._tau * abs(self._yd) <= \
                _QUIET * self._peak:
            self._y = self._yd = 0.0

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """The complete internal state (copies)."""
        return {"time": self.time, "force": self.force, "y": self._y, "yd": self._yd,
                "state_time": self._state_time, "state_force": self._state_force,
                "sample": self._sample, "integrated": self._integrated, "peak": self._peak,
                "ring": self._ring.copy(), "active": self._active.copy(),
                "exposure": self.exposure.copy(), "last_pressure": self._last_pressure.copy()}

    def set_state(self, state: dict) -> None:
        """Restore a state from get_state (later steps repeat exactly)."""
        if np.shape(state["ring"]) != self._ring.shape:
            raise ValueError(f"state['ring'] must have shape {self._ring.shape}")
        self.time, self.force = float(state["time"]), float(state["force"])
        self._y, self._yd = float(state["y"]), float(state["yd"])
        self._state_time, self._state_force = state["state_time"], state["state_force"]
        self._sample, self._integrated = int(state["sample"]), int(state["integrated"])
        self._peak = float(state["peak"])
        self._ring, self._active = state["ring"].copy(), state["active"].copy()
        self.exposure = state["exposure"].copy()
        self._last_pressure = state["last_pressure"].copy()
        self._pressure_time = math.nan

    # ---------------------------------------------------------------- private
    def _reset(self) -> None:
        self.time = self.start_time
        self.force = 0.0  # N, the input at ``time``
        self._y = self._yd = 0.0  # Y (m^4/s^2) and Y' at _state_time
        self._state_time, self._state_force = self.start_time, 0.0
        self._sample = 0  # last grid sample stored (sample 0: rest at start_time)
        self._integrated = 0  # last receiver-grid sample in the exposure
        self._peak = 0.0
        self._ring = np.zeros((self._length, 3))  # Y, Y', Y'' at grid samples
        self._active = np.zeros(self._length, dtype=bool)  # sample not all zero
        self.exposure = np.zeros(self.receivers.count)  # int p^2 dt, Pa^2 s
        self._last_pressure = np.zeros(self.receivers.count)  # at sample _integrated
        self._pressure_time = math.nan  # when _pressure was evaluated
        self._pressure = np.zeros(self.receivers.count)

    def _position(self, t: float) -> float:
        x = (t - self.start_time) / self.sample_period
        return float(round(x)) if abs(x - round(x)) <= _SNAP else x

    @staticmethod
    def _force_at(t: float, t0: float, h: float, f0: float, f1: float) -> float:
        return f0 + (f1 - f0) * (t - t0) / h

    def _advance_to(self, t: float, force: float) -> None:
        """The source state from _state_time to t with the force linear in between."""
        s = t - self._state_time
        if s <= _SNAP * self.sample_period:
            return
        grid = abs(s - self.sample_period) <= _SNAP * self.sample_period
        c = self._grid_step if grid else oscillator_step(*self._oscillator, 1.0, s)
        f0, f1 = self._drive * self._state_force, self._drive * force
        y, yd = self._y, self._yd
        self._y = float(c.qq[0] * y + c.qv[0] * yd + c.q0[0] * f0 + c.q1[0] * f1)
        self._yd = float(c.vq[0] * y + c.vv[0] * yd + c.v0[0] * f0 + c.v1[0] * f1)
        self._state_time, self._state_force = t, force

    def _advance_grid(self, upto: int, t0: float, h: float, f0: float, f1: float) -> None:
        """Store grid samples _sample + 1 .. upto, the force linear from f0 at t0 over h."""
        first = self._sample + 1
        slots = np.arange(first, upto + 1) % self._length
        if self._y == 0.0 and self._yd == 0.0 and f0 == 0.0 and f1 == 0.0:  # silence
            self._ring[slots] = 0.0
            self._active[slots] = False
            self._state_time = self.start_time + upto * self.sample_period
        else:
            omega, delta, _ = self._oscillator
            for n, slot in zip(range(first, upto + 1), slots, strict=True):
                t = self.start_time + n * self.sample_period
                force = self._force_at(t, t0, h, f0, f1)
                self._advance_to(t, force)
                acceleration = (self._drive * force - 2.0 * delta[0] * self._yd
                                - omega[0] ** 2 * self._y)
                self._ring[slot] = (self._y, self._yd, acceleration)
                self._active[slot] = True
                self._peak = max(self._peak, abs(self._y) + self._tau * abs(self._yd))
        self._sample = upto

    def _integrate(self, upto: int) -> None:
        """Add receiver-grid samples _integrated + 1 .. upto to the exposure (trapezoid)."""
        first = self._integrated + 1
        oldest = first - 1 - self._lag_max
        window = np.arange(max(oldest, 0), upto - self._lag_min + 2) % self._length
        if not self._active[window].any():  # no sound passes any receiver
            self._last_pressure[:] = 0.0
        else:
            T = self.sample_period
            for start in range(first, upto + 1, _BLOCK):
                j = np.arange(start, min(start + _BLOCK, upto + 1))
                k = j[:, None, None] - self._lag[None]  # (J, R, S)
                p = self._combine(k, self._weights[None])  # (J, R)
                both = np.vstack([self._last_pressure[None], p])
                self.exposure += 0.5 * T * np.sum(both[:-1] ** 2 + both[1:] ** 2, axis=0)
                self._last_pressure = p[-1].copy()
        self._integrated = upto

    def _weights_at(self, u: np.ndarray) -> np.ndarray:
        """Weights (R, S, 2, 3) of (Y, Y', Y'') at source samples k and k + 1 that give
        alpha Y' + beta Y at k + u (u (R, S) in [0, 1]): cubic Hermite interpolation of Y
        from (Y, Y') and of Y' from (Y', Y'')."""
        T, a, b = self.sample_period, self._alpha, self._beta
        u2, u3 = u * u, u * u * u
        h00, h10 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u
        h01, h11 = -2 * u3 + 3 * u2, u3 - u2
        at_k = np.stack([b * h00, b * h10 * T + a * h00, a * h10 * T], axis=-1)
        at_next = np.stack([b * h01, b * h11 * T + a * h01, a * h11 * T], axis=-1)
        return np.stack([at_k, at_next], axis=-2)

    def _combine(self, k: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Pressures (..., R): the sum over sources and both samples of ``weights`` (...,
        R, S, 2, 3) times (Y, Y', Y'') at source grid samples k (..., R, S) and k + 1
        (zero before start_time)."""
        index = k[..., None] + np.arange(2)  # (..., R, S, 2)
        values = np.take(self._ring, index, axis=0, mode="wrap")
        if index.min() < 0:
            values *= (index >= 0)[..., None]
        return np.einsum("...rsmq,...rsmq->...r", np.broadcast_to(weights, values.shape),
                         values)
