"""SphereContact FMU: a dropped sphere, its Hertz + viscous contact with the plate.

Positions, velocities and the plate's deflection are positive downward; the sphere's
position is that of its lowest point from the undeformed plate surface, -drop_height at
t = 0. Each step is one HHT-alpha step, solved by Newton-Raphson against the plate's
end-of-step deflection w_free + compliance * F (the ModalPlate FMU's prediction for a step
of the same length; fmus/physics/contact.py). The sphere is caught after ``max_impacts``
contacts, and released again every ``drop_period`` or when the input ``release`` grows:
docs/fmus/SphereContact.md, docs/physics/contact.md.
"""

from __future__ import annotations

import math
from typing import Any

from fmus.fmi_slave import NONNEGATIVE, POSITIVE, DefaultExperiment, FmuError, PhysicsSlave, Range
from fmus.physics.contact import ContactIntegrator, SphereState, contact_force
from fmus.physics.materials import GRAVITY, Plate, Sphere, contact_stiffness

NEVER = 1e30  # s, time_to_contact when no contact lies ahead (every output stays finite)
MAX_CONTACT_STEP = 1e-5  # s: the impact co-simulation steps the contact at 1 us


class SphereContact(PhysicsSlave):
    description = "Steel sphere dropped on a plate: free flight and Hertz + viscous contact"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(0.0, 0.2, 1e-6)
        s, pl = Sphere(), Plate()
        p = self.parameter
        p("sphere_radius", s.radius, "m", "Sphere radius", POSITIVE)
        p("sphere_density", s.density, "kg/m3", "Sphere density", POSITIVE)
        p("sphere_youngs_modulus", s.youngs_modulus, "Pa", "Sphere Young's modulus", POSITIVE)
        p("sphere_poisson_ratio", s.poisson_ratio, "1", "Sphere Poisson's ratio",
          Range(-1.0, 0.5))
        p("plate_youngs_modulus", pl.youngs_modulus, "Pa", "Plate Young's modulus (for E*)",
          POSITIVE)
        p("plate_poisson_ratio", pl.poisson_ratio, "1", "Plate Poisson's ratio (for E*)",
          Range(-1.0, 0.5))
        p("drop_height", 0.05, "m", "Height of the sphere's lowest point above the plate at t = 0 "
          "and at every release", NONNEGATIVE, tunable=True)
        p("initial_velocity", 0.0, "m/s", "Downward velocity of the sphere at t = 0 and at every "
          "release", Range(-100.0, 100.0, True), tunable=True)
        p("contact_damping", 12.0, "N.s/m", "Viscous contact damping c", NONNEGATIVE)
        p("hht_alpha", -1.0 / 3.0, "1", "HHT-alpha parameter", Range(-1.0 / 3.0, 0.0, True))
        p("newton_tolerance", 1e-10, "1", "Relative tolerance of the contact force iteration",
          Range(0.0, 1e-2))
        p("gravity", GRAVITY, "m/s2", "Acceleration of gravity", NONNEGATIVE)
        p("max_contact_step", MAX_CONTACT_STEP, "s", "Longest communication step taken in "
          "contact: a longer one is refused (the contact, about 0.5 ms long, would be "
          "integrated against a plate held for the whole step)", POSITIVE)
        self.integer("max_impacts", 1, "Impacts after which the sphere is caught and leaves "
                     "the plate, in each drop period (0: never)")
        p("drop_period", 0.0, "s", "Period of the drops: the sphere is released again from "
          "its state at t = 0 at every multiple of it (0: dropped once)", NONNEGATIVE)
        i = self.input
        i("plate_free_displacement", 0.0, "m",
          "Plate deflection at the contact point at step end with zero end contact force")
        i("plate_free_velocity", 0.0, "m/s",
          "Plate velocity at the contact point at step end with zero end contact force")
        i("plate_compliance", 0.0, "m/N", "Derivative of that deflection by the end force")
        i("plate_velocity_compliance", 0.0, "m/(N.s)",
          "Derivative of that velocity by the end force")
        self.integer_input("release", 0, "Releases asked for: each time it grows, the sphere is "
                           "released again from drop_height at initial_velocity at the start "
                           "of the next step")
        self.integrator: ContactIntegrator | None = None
        self.state = SphereState(-self.drop_height, 0.0, self.gravity)
        self.force = contact_force(0.0, 0.0, 1.0, 0.0)
        self.indentation = -self.drop_height
        self.impacts = 0  # contacts begun since t = 0
        self.period_impacts = 0  # contacts begun since the last release
        self.releases = 0  # k of the last release at t = k * drop_period (0: the drop at t = 0)
        self.requested = 0  # the value of the input release last acted on
        self.time = 0.0  # s, end of the last step (the start time before the first)
        self.caught = False
        o = self.output
        o("contact_force", "N", "Total contact force, pushing the plate down",
          lambda: self.force.total)
        o("hertz_force", "N", "Hertz part s*delta^1.5 of the contact force",
          lambda: self.force.hertz)
        o("viscous_force", "N", "Viscous part of the contact force (total - Hertz)",
          lambda: self.force.viscous)
        o("indentation", "m", "Sphere position minus plate deflection (> 0 in contact)",
          lambda: self.indentation)
        o("sphere_position", "m", "Downward position of the sphere's lowest point",
          lambda: self.state.position)
        o("sphere_velocity", "m/s", "Downward velocity of the sphere",
          lambda: self.state.velocity)
        o("sphere_energy", "J", "Kinetic plus potential energy of the sphere, "
          "m v^2 / 2 - m g x: zero at rest on the undeformed plate (elastic energy in contact "
          "not counted)", self._energy)
        o("time_to_contact", "s", "Free-flight time until the sphere reaches the plate, "
          f"counting the next release (0 in contact, {NEVER:g} if it does not)",
          self._time_to_contact,
          ("plate_free_displacement", "release"))
        self.boolean_output("in_contact", "True while the contact force is positive",
                            lambda: self.force.total > 0.0)
        self.boolean_output("caught", "True once the sphere is caught after max_impacts "
                            "impacts, until the next release", lambda: self.caught)
        self.integer_output("impact_count", "Number of contacts begun since t = 0",
                            lambda: self.impacts)
        self.calculated_parameter("sphere_mass", "kg", "Sphere mass",
                                  lambda: self.sphere().mass)
        self.calculated_parameter("contact_stiffness", "N/m1.5", "Hertz stiffness s",
                                  lambda: contact_stiffness(self.sphere(), self.plate()))

    def sphere(self) -> Sphere:
        return Sphere(self.sphere_radius, self.sphere_density, self.sphere_youngs_modulus,
                      self.sphere_poisson_ratio)

    def plate(self) -> Plate:
        return Plate(youngs_modulus=self.plate_youngs_modulus,
                     poisson_ratio=self.plate_poisson_ratio)

    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        """Record the start time (s): releases are at multiples of drop_period from t = 0."""
        self.time = start_time

    def start(self) -> None:
        self.integrator = ContactIntegrator(
            self.sphere().mass, contact_stiffness(self.sphere(), self.plate()),
            self.contact_damping, self.hht_alpha, self.newton_tolerance, self.gravity)
        self.state = self._dropped()
        self.indentation = -self.drop_height
        self.requested = self.release

    def _model(self) -> ContactIntegrator:
        """The integrator, built by ``start``: the FMU steps only after it."""
        assert self.integrator is not None, "the integrator is built at initialisation"
        return self.integrator

    def _dropped(self) -> SphereState:
        """The sphere's state at t = 0 and at every release."""
        return self._model().initial_state(-self.drop_height, self.initial_velocity)

    def advance(self, time: float, step: float) -> None:
        self._release_if_due(time, step)
        if self.release > self.requested:
            self._release(time, f"input release = {self.release}")
        self.requested = self.release
        if self.caught:
            self._rise_to_apex(step)
        else:
            self._check_contact_step(step)
            self._step_sphere(step)
        self.time = time + step

    def _release_if_due(self, time: float, step: float) -> None:
        """Release the sphere if a release time k * drop_period is due at ``time`` (to 1e-9
        of the period); FmuError if it touches the plate then or the step passes one."""
        period = self.drop_period
        if period == 0.0:
            return
        slack = 1e-9 * period
        k = math.floor((time + slack) / period)  # the last release time at or before ``time``
        if time + step > (k + 1) * period + slack:
            raise FmuError(f"the step to t = {time + step!r} s passes the release at "
                           f"t = {(k + 1) * period!r} s (drop_period = {period!r} s): every "
                           f"multiple of drop_period must be a communication point")
        if k <= self.releases:
            return
        self._release(time, f"drop_period = {period!r} s")
        self.releases = k

    def _release(self, time: float, why: str) -> None:
        """Put the sphere back in its initial state, no longer caught; FmuError naming
        ``why`` if it touches the plate at ``time`` (s)."""
        if self.force.total > 0.0:
            raise FmuError(f"{why}: the sphere still touches the plate at the release at "
                           f"t = {time!r} s; it must have left the plate by then (a later "
                           f"release, or max_impacts that catches it)")
        self.period_impacts, self.caught = 0, False
        self.state = self._dropped()

    def _check_contact_step(self, step: float) -> None:
        """FmuError if a step longer than max_contact_step starts in contact (the step
        into contact is taken: an importer that can roll back redoes it finer)."""
        if step > self.max_contact_step * (1.0 + 1e-9) and self.force.total > 0.0:
            raise FmuError(
                f"communication step {step!r} s in contact is longer than max_contact_step = "
                f"{self.max_contact_step!r} s: the contact would be integrated against a plate "
                f"held for the whole step (a short, wrong impact). Step at most "
                f"max_contact_step while time_to_contact < the step and in contact "
                f"(impactnoise's master steps the contact at 1 us), or import the system "
                f"written by `impactnoise export-ssp --fixed-step`")

    def _step_sphere(self, step: float) -> None:
        """One HHT step against the plate; caught when the max_impacts-th contact ends."""
        was_touching = self.force.total > 0.0
        self.state, self.force = self._model().step(
            self.state, step, self.plate_free_displacement, self.plate_free_velocity,
            self.plate_compliance, self.plate_velocity_compliance)
        self.indentation = self.state.position - (
            self.plate_free_displacement + self.plate_compliance * self.force.total)
        touching = self.force.total > 0.0
        onset = touching and not was_touching
        self.impacts += onset
        self.period_impacts += onset
        if was_touching and not touching and self.period_impacts == self.max_impacts:
            self.caught = True
            self.force = contact_force(0.0, 0.0, 1.0, 0.0)

    def _time_to_contact(self) -> float:
        """Time (s) until free flight reaches the plate held at its present deflection, the
        next release included: 0 in contact, NEVER if it does not (or before
        initialisation)."""
        if not self.integrator:
            return NEVER
        w = self.plate_free_displacement
        if self.release > self.requested:  # released at the start of the next step
            return min(self.integrator.time_to_contact(self._dropped(), w), NEVER)
        flight = math.inf if self.caught else self.integrator.time_to_contact(self.state, w)
        if self.drop_period > 0.0:
            wait = max(0.0, (self.releases + 1) * self.drop_period - self.time)  # to release
            if flight > wait:
                flight = wait + self.integrator.time_to_contact(self._dropped(), w)
        return min(flight, NEVER)

    def _energy(self) -> float:
        """m v^2 / 2 - m g x (J) of the sphere; 0 before initialisation."""
        if not self.integrator:
            return 0.0
        s = self.state
        return self.integrator.mass * (0.5 * s.velocity**2 - self.gravity * s.position)

    def _rise_to_apex(self, step: float) -> None:
        """Free flight of a caught sphere until its apex, then at rest there."""
        s, g = self.state, self.gravity
        if s.velocity < 0.0:
            rise = min(step, -s.velocity / g) if g > 0.0 else step
            apex = rise < step
            self.state = SphereState(s.position + s.velocity * rise + 0.5 * g * rise * rise,
                                     0.0 if apex else s.velocity + g * rise, 0.0)
        else:
            self.state = SphereState(s.position, 0.0, 0.0)
        self.indentation = self.state.position - self.plate_free_displacement

    def model_state(self) -> dict:
        return {"state": self.state, "force": self.force, "indentation": self.indentation,
                "impacts": self.impacts, "period_impacts": self.period_impacts,
                "releases": self.releases, "requested": self.requested, "time": self.time,
                "caught": self.caught}

    def restore_model_state(self, state: dict) -> None:
        self.state, self.force = state["state"], state["force"]
        self.indentation, self.impacts = state["indentation"], state["impacts"]
        self.period_impacts, self.releases = state["period_impacts"], state["releases"]
        self.requested, self.time, self.caught = state["requested"], state["time"], state["caught"]
