"""ModalPlate FMU: a simply supported Kirchhoff plate by modal superposition.

Forces (contact at the impact point, active at each of ``control_count`` control
points, at most CONTROL_SLOTS) are positive downward and are read as their values at
the END of each communication step; the plate interpolates each linearly from its
previous value and steps every mode exactly (fmus/physics/plate.py), so 1 us and
0.2 ms steps mix without loss.
Deflections and velocities are positive downward.

For an implicit contact step the plate also publishes, for a coming step of
length ``prediction_step``, the deflection and velocity the contact point would
reach with no contact force at the step's end (every active force at its end
value), and their compliances.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fmus.fmi_slave import POSITIVE, DefaultExperiment, FmuError, PhysicsSlave, Range
from fmus.physics.materials import Plate
from fmus.physics.plate import PlateDynamics, plate_modes

ACOUSTIC_MODE_SLOTS = 24  # modal outputs for the radiator, fixed when the FMU is built
CONTROL_SLOTS = 3  # control points (active forces), fixed when the FMU is built


def control_names(k: int) -> tuple[str, str, str]:
    """(x, y, force) names of control point k = 1..CONTROL_SLOTS: control_x, control_y,
    active_force for the first, control_x_k, control_y_k, active_force_k for the others."""
    suffix = "" if k == 1 else f"_{k}"
    return f"control_x{suffix}", f"control_y{suffix}", f"active_force{suffix}"


CONTROL_POINTS = tuple(control_names(k)[:2] for k in range(1, CONTROL_SLOTS + 1))
ACTIVE_FORCES = tuple(control_names(k)[2] for k in range(1, CONTROL_SLOTS + 1))
PREDICTION_INPUTS = ("prediction_step", *ACTIVE_FORCES)  # what the contact prediction reads
FORCE_INPUTS = ("contact_force", *ACTIVE_FORCES)  # read as their values at a step's end
# where control points 2.. stand unless set (inside the default plate, apart from the first)
SLOT_DEFAULTS = ((0.6, 0.2), (0.2, 0.5), (0.65, 0.55))


def declare_plate(slave: PhysicsSlave, thesis_literal: str) -> None:
    """Declare the plate's geometry and material as parameters of ``slave`` (ModalPlate,
    and AcousticRadiator, which rebuilds the same mode set); ``thesis_literal`` describes
    what that flag changes in this FMU."""
    d = Plate()
    p = slave.parameter
    p("length_x", d.length_x, "m", "Plate length along x", POSITIVE)
    p("length_y", d.length_y, "m", "Plate length along y", POSITIVE)
    p("thickness", d.thickness, "m", "Plate thickness h", POSITIVE)
    p("density", d.density, "kg/m3", "Plate density", POSITIVE)
    p("youngs_modulus", d.youngs_modulus, "Pa", "Plate Young's modulus", POSITIVE)
    p("poisson_ratio", d.poisson_ratio, "1", "Plate Poisson's ratio", Range(-1.0, 0.5))
    p("loss_factor", d.loss_factor, "1", "Structural loss factor eta", Range(0.0, 2.0))
    slave.flag("thesis_literal", False, thesis_literal)


def declared_plate(slave: PhysicsSlave) -> Plate:
    """The Plate of the parameters ``declare_plate`` declared on ``slave``."""
    return Plate(slave.length_x, slave.length_y, slave.thickness, slave.density,
                 slave.youngs_modulus, slave.poisson_ratio, slave.loss_factor,
                 bool(slave.thesis_literal))


def declare_control_points(slave: PhysicsSlave, note: str = "") -> None:
    """Declare the CONTROL_SLOTS control points' x and y (m) as parameters of ``slave``
    (ModalPlate, and LmsController, which must act where the plate is forced); ``note``
    ends each description."""
    for k, ((x_name, y_name), (x, y)) in enumerate(zip(CONTROL_POINTS, SLOT_DEFAULTS,
                                                       strict=True), start=1):
        used = "" if k == 1 else f" (used with control_count >= {k})"
        slave.parameter(x_name, x, "m", f"Active force point {k} x{used}{note}", POSITIVE)
        slave.parameter(y_name, y, "m", f"Active force point {k} y{used}{note}", POSITIVE)


def control_points(slave: PhysicsSlave, count: int) -> list[tuple[float, float]]:
    """The first ``count`` control points (x, y) in m declared on ``slave``."""
    return [(float(getattr(slave, x)), float(getattr(slave, y)))
            for x, y in CONTROL_POINTS[:count]]


class ModalPlate(PhysicsSlave):
    description = "Simply supported Kirchhoff plate by exact modal superposition (SI units)"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(0.0, 0.01, 1e-6)
        declare_plate(self, "Use the thesis's bending stiffness E h^3/(12 (1 - nu)) instead "
                            "of (1 - nu^2)")
        p = self.parameter
        p("impact_x", 0.4, "m", "Impact (contact) point x", POSITIVE)
        p("impact_y", 0.35, "m", "Impact (contact) point y", POSITIVE)
        self.integer("control_count", 1, f"Control points in use, 1 to {CONTROL_SLOTS}: "
                     f"active_force acts at (control_x, control_y), active_force_k at "
                     f"(control_x_k, control_y_k)", low=1, high=CONTROL_SLOTS)
        declare_control_points(self)
        p("mode_frequency_limit", 500e3, "Hz",
          "Keep modes below this frequency (default 1/(2 dt) for dt = 1 us)", POSITIVE)
        p("acoustic_frequency_limit", 2.5e3, "Hz",
          f"Publish the modes below this frequency to the radiator (at most "
          f"{ACOUSTIC_MODE_SLOTS})", POSITIVE)
        self.flag("forces_at_step_start", False,
                  "Read contact_force and active_force as their values at the start of the "
                  "step (what a parallel, Jacobi master hands over) and extrapolate them "
                  "linearly over it, instead of as their values at the step's end")
        self.input("contact_force", 0.0, "N",
                   "Contact force on the plate at the impact point, downward, at step end "
                   "(at step start with forces_at_step_start)")
        for k, force in enumerate(ACTIVE_FORCES, start=1):
            used = "" if k == 1 else f"; 0 unless control_count >= {k}"
            self.input(force, 0.0, "N",
                       f"Active force on the plate at control point {k}, downward, at step end "
                       f"(at step start with forces_at_step_start){used}")
        self.input("prediction_step", 1e-6, "s",
                   "Length of the coming step for the contact prediction outputs", POSITIVE)
        self.dynamics: PlateDynamics | None = None
        self._acoustic_modes: int | None = None
        self._prediction_key: tuple | None = None
        self._prediction = (0.0, 0.0, 0.0, 0.0)
        self._zeros = np.zeros(ACOUSTIC_MODE_SLOTS)
        o = self.output
        o("impact_displacement", "m", "Deflection at the impact point, downward",
          lambda: self._point(0, "q"))
        o("impact_velocity", "m/s", "Deflection velocity at the impact point, downward",
          lambda: self._point(0, "v"))
        o("control_displacement", "m", "Deflection at control point 1, downward",
          lambda: self._point(1, "q"))
        o("control_velocity", "m/s", "Deflection velocity at control point 1, downward",
          lambda: self._point(1, "v"))
        o("contact_free_displacement", "m",
          "Impact-point deflection at the end of the coming step if the contact force "
          "ends it at zero", lambda: self.prediction()[0], PREDICTION_INPUTS)
        o("contact_free_velocity", "m/s",
          "Impact-point velocity at the end of the coming step if the contact force "
          "ends it at zero", lambda: self.prediction()[1], PREDICTION_INPUTS)
        o("contact_compliance", "m/N",
          "Derivative of the end-of-step impact-point deflection by the end contact force",
          lambda: self.prediction()[2], PREDICTION_INPUTS)
        o("contact_velocity_compliance", "m/(N.s)",
          "Derivative of the end-of-step impact-point velocity by the end contact force",
          lambda: self.prediction()[3], PREDICTION_INPUTS)
        n = ACOUSTIC_MODE_SLOTS
        self.output_block("modal_displacement", n, "m",
                          "Modal displacement q_k of acoustic mode k", lambda: self._acoustic("q"))
        self.output_block("modal_velocity", n, "m/s",
                          "Modal velocity of acoustic mode k", lambda: self._acoustic("v"))
        self.output_block("modal_acceleration", n, "m/s2",
                          "Modal acceleration of acoustic mode k", lambda: self._acoustic("a"))
        self.output_block("acoustic_mode_frequency", n, "Hz",
                          "Undamped frequency of acoustic mode k (0 for an unused slot)",
                          lambda: self._acoustic("f"), causality="calculatedParameter")
        self.count("mode_count", "Number of plate modes kept",
                   lambda: self.dynamics.modes.count if self.dynamics else 0)
        self.count("acoustic_mode_count", "Number of acoustic modes published",
                   lambda: self._acoustic_count())

    # -- model --------------------------------------------------------------------
    def check(self) -> list[str]:
        problems = []
        for x_name, y_name in (("impact_x", "impact_y"), *CONTROL_POINTS[:self.control_count]):
            x, y = getattr(self, x_name), getattr(self, y_name)
            if not declared_plate(self).contains(x, y):
                problems.append(f"parameters {x_name}, {y_name} = ({x!r}, {y!r}) m must lie "
                                f"inside the plate (0, {self.length_x:g}) x (0, {self.length_y:g})")
        if self.acoustic_frequency_limit > self.mode_frequency_limit:
            problems.append(f"parameter acoustic_frequency_limit = "
                            f"{self.acoustic_frequency_limit!r} Hz must not exceed "
                            f"mode_frequency_limit = {self.mode_frequency_limit!r} Hz")
        plate = declared_plate(self)
        if plate_modes(plate, 2.0 * math.pi * self.mode_frequency_limit).count == 0:
            problems.append(f"parameter mode_frequency_limit = {self.mode_frequency_limit!r} Hz"
                            f" keeps no mode: the lowest is above it")
        count = plate_modes(plate, 2.0 * math.pi * self.acoustic_frequency_limit).count
        if count > ACOUSTIC_MODE_SLOTS:
            problems.append(f"parameter acoustic_frequency_limit = "
                            f"{self.acoustic_frequency_limit!r} Hz selects {count} modes; this "
                            f"FMU publishes at most {ACOUSTIC_MODE_SLOTS}")
        return problems

    def start(self) -> None:
        modes = plate_modes(declared_plate(self), 2.0 * math.pi * self.mode_frequency_limit)
        self.dynamics = PlateDynamics(modes, [(self.impact_x, self.impact_y),
                                              *control_points(self, self.control_count)])
        self.dynamics.forces = self._given()
        # (forces, step) read last
        self._last_start: tuple[np.ndarray, float | None] = (self.dynamics.forces.copy(), None)

    def _model(self) -> PlateDynamics:
        """The plate, built by ``start``: the FMU steps and saves states only after it."""
        assert self.dynamics is not None, "the plate is built at initialisation"
        return self.dynamics

    def _given(self) -> np.ndarray:
        """The force inputs (N) at the plate's points: contact, then the active forces in
        use; an active force set on a slot not in use is an error."""
        for name in ACTIVE_FORCES[self.control_count:]:
            if getattr(self, name) != 0.0:
                raise FmuError(f"input {name} = {getattr(self, name)!r} N is given, but "
                               f"control_count = {self.control_count} uses only "
                               f"{', '.join(ACTIVE_FORCES[:self.control_count])}")
        return np.array([self.contact_force,
                         *(getattr(self, name) for name in ACTIVE_FORCES[:self.control_count])])

    def advance(self, time: float, step: float) -> None:
        dynamics = self._model()
        given = self._given()
        if self.forces_at_step_start:  # F(t) given at t: linear through F(t - h') and F(t)
            previous, previous_step = self._last_start
            slope = (given - previous) / previous_step if previous_step else 0.0 * given
            dynamics.forces = given
            self._last_start = (given, step)
            given = given + slope * step
        dynamics.step(step, given)
        self._prediction_key = None

    def prediction(self) -> tuple[float, float, float, float]:
        """(w_free, v_free, compliance, velocity_compliance) for ``prediction_step``."""
        if self.dynamics is None:
            return (0.0, 0.0, 0.0, 0.0)
        active = tuple(getattr(self, name) for name in ACTIVE_FORCES[:self.control_count])
        key = (self.prediction_step, active)
        if key != self._prediction_key:  # prediction_step > 0: checked when it is set
            self._prediction = self.dynamics.prediction(
                self.prediction_step, 0, np.array([0.0, *active]))
            self._prediction_key = key
        return self._prediction

    def _point(self, point: int, which: str) -> float:
        if self.dynamics is None:
            return 0.0
        d = self.dynamics
        return d.displacement(point) if which == "q" else d.velocity(point)

    def _acoustic_count(self) -> int:
        if self.dynamics is None:
            return 0
        if self._acoustic_modes is None:
            limit = 2.0 * math.pi * self.acoustic_frequency_limit
            self._acoustic_modes = int(np.count_nonzero(self.dynamics.modes.omega < limit))
        return self._acoustic_modes

    def _acoustic(self, which: str) -> np.ndarray:
        out = self._zeros.copy()
        if self.dynamics is None:
            return out
        n = min(self._acoustic_count(), ACOUSTIC_MODE_SLOTS)
        if which == "f":
            out[:n] = self.dynamics.modes.frequency[:n]
        elif which == "a":
            out[:n] = self.dynamics.lowest_acceleration(n)
        else:
            out[:n] = self.dynamics.lowest(n)["qv".index(which)]
        return out

    def model_state(self) -> dict:
        d = self._model()  # z and forces are replaced, never changed in place, by a step
        return {"z": d.z, "forces": d.forces, "last_start": self._last_start}

    def restore_model_state(self, state: dict) -> None:
        d = self._model()
        d.z, d.forces = state["z"], state["forces"]
        self._last_start = state["last_start"]
        self._prediction_key = None
