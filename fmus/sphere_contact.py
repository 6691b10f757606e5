"""SphereContact FMU: a dropped sphere, its Hertz + viscous contact with the plate.

Positions, velocities and the plate's deflection are positive downward; the
sphere's position is that of its lowest point from the undeformed plate surface,
-drop_height at t = 0, moving at initial_velocity (0: dropped from rest). Each step
is solved implicitly against the plate's end-of-step deflection w_free + compliance * F
(inputs from the ModalPlate FMU for a step of the same length), by HHT-alpha and
Newton-Raphson (fmus/physics/contact.py). After ``max_impacts`` contacts have ended
the sphere is caught at the top of its rebound: it rises in free flight, stops at
its apex and stays there, never touching the plate again.
"""

from __future__ import annotations

import math

from pythonfmu import DefaultExperiment

from fmus.fmi_slave import NONNEGATIVE, POSITIVE, PhysicsSlave, Range
from fmus.physics.contact import ContactIntegrator, SphereState, contact_force
from fmus.physics.materials import GRAVITY, Plate, Sphere, contact_stiffness


class SphereContact(PhysicsSlave):
    description = "Steel sphere dropped on a plate: free flight and Hertz + viscous contact"

    def __init__(self, **kwargs):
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
        p("drop_height", 0.05, "m", "Height of the sphere's lowest point above the plate at t = 0",
          NONNEGATIVE)
        p("initial_velocity", 0.0, "m/s", "Downward velocity of the sphere at t = 0",
          Range(-100.0, 100.0, True))
        p("contact_damping", 12.0, "N.s/m", "Viscous contact damping c", NONNEGATIVE)
        p("hht_alpha", -1.0 / 3.0, "1", "HHT-alpha parameter", Range(-1.0 / 3.0, 0.0, True))
        p("newton_tolerance", 1e-10, "1", "Relative tolerance of the contact force iteration",
          Range(0.0, 1e-2))
        p("gravity", GRAVITY, "m/s2", "Acceleration of gravity", NONNEGATIVE)
        self.integer("max_impacts", 1,
                     "Impacts after which the sphere is caught and leaves the plate (0: never)")
        i = self.input
        i("plate_free_displacement", 0.0, "m",
          "Plate deflection at the contact point at step end with zero end contact force")
        i("plate_free_velocity", 0.0, "m/s",
          "Plate velocity at the contact point at step end with zero end contact force")
        i("plate_compliance", 0.0, "m/N", "Derivative of that deflection by the end force")
        i("plate_velocity_compliance", 0.0, "m/(N.s)",
          "Derivative of that velocity by the end force")
        self.integrator: ContactIntegrator | None = None
        self.state = SphereState(-self.drop_height, 0.0, self.gravity)
        self.force = contact_force(0.0, 0.0, 1.0, 0.0)
        self.indentation = -self.drop_height
        self.impacts = 0  # contacts begun so far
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
        o("time_to_contact", "s",
          "Free-flight time until the sphere reaches the plate (0 in contact)",
          lambda: math.inf if self.caught or not self.integrator
          else self.integrator.time_to_contact(self.state, self.plate_free_displacement),
          ("plate_free_displacement",))
        self.boolean_output("in_contact", "True while the contact force is positive",
                            lambda: self.force.total > 0.0)
        self.boolean_output("caught", "True once the sphere is caught after max_impacts impacts",
                            lambda: self.caught)
        self.integer_output("impact_count", "Number of contacts begun so far",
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

    def start(self) -> None:
        self.integrator = ContactIntegrator(
            self.sphere().mass, contact_stiffness(self.sphere(), self.plate()),
            self.contact_damping, self.hht_alpha, self.newton_tolerance, self.gravity)
        self.state = self.integrator.initial_state(-self.drop_height, self.initial_velocity)
        self.indentation = -self.drop_height

    def advance(self, time: float, step: float) -> None:
        if self.caught:
            self._rise_to_apex(step)
            return
        was_touching = self.force.total > 0.0
        self.state, self.force = self.integrator.step(
            self.state, step, self.plate_free_displacement, self.plate_free_velocity,
            self.plate_compliance, self.plate_velocity_compliance)
        self.indentation = self.state.position - (
            self.plate_free_displacement + self.plate_compliance * self.force.total)
        touching = self.force.total > 0.0
        self.impacts += touching and not was_touching
        if was_touching and not touching and self.impacts == self.max_impacts:
            self.caught = True
            self.force = contact_force(0.0, 0.0, 1.0, 0.0)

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
                "impacts": self.impacts, "caught": self.caught}

    def restore_model_state(self, state: dict) -> None:
        self.state, self.force = state["state"], state["force"]
        self.indentation, self.impacts = state["indentation"], state["impacts"]
        self.caught = state["caught"]
