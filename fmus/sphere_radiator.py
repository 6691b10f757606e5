"""SphereRadiator FMU: the acceleration noise of the sphere, its deceleration in contact.

The sphere (radius, density) touches the baffled plate at the impact point; the
contact force decelerates it and it radiates as a rigid sphere with its image in the
baffle (docs/physics/acceleration-noise.md has the physics and its assumptions). The
input is the contact force at the END of each communication step, linear over it
(what the plate reads too), so the importer steps this FMU with the contact: at every
fine sub-step through a contact (orchestrator/impact/multirate.py does). Receivers are the
AcousticRadiator's hemisphere (same count, radius and centre: give both the same
values, as orchestrator/impact/scenario.py does), and the pressures add to its own.
Pressure is positive for compression.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fmus.acoustic_radiator import RECEIVER_SLOTS, declare_sound_outputs
from fmus.fmi_slave import POSITIVE, DefaultExperiment, PhysicsSlave
from fmus.physics.acceleration_noise import SphereSound
from fmus.physics.materials import Air, Plate, Sphere
from fmus.physics.receivers import hemisphere


class SphereRadiator(PhysicsSlave):
    description = ("Acceleration noise of a rigid sphere decelerated by a contact force, with "
                   "its image in the baffle, to receivers on a hemisphere (SI units)")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(0.0, 0.05, 1e-6)
        sphere, plate, air = Sphere(), Plate(), Air()
        p = self.parameter
        p("sphere_radius", sphere.radius, "m", "Sphere radius a", POSITIVE)
        p("sphere_density", sphere.density, "kg/m3", "Sphere density (its mass with the "
          "radius)", POSITIVE)
        p("impact_x", 0.4, "m", "Impact point x, where the sphere touches the plate", POSITIVE)
        p("impact_y", 0.35, "m", "Impact point y", POSITIVE)
        p("length_x", plate.length_x, "m", "Plate length along x (the receivers are centred "
          "on the plate)", POSITIVE)
        p("length_y", plate.length_y, "m", "Plate length along y", POSITIVE)
        self.integer("receiver_count", RECEIVER_SLOTS,
                     f"Number of receivers on the hemisphere (at most {RECEIVER_SLOTS})", low=1)
        p("receiver_radius", 10.0, "m", "Radius of the receiver hemisphere", POSITIVE)
        p("air_density", air.density, "kg/m3", "Air density rho0", POSITIVE)
        p("sound_speed", air.sound_speed, "m/s", "Speed of sound c0", POSITIVE)
        p("sample_period", 1e-6, "s", "Period of the source's internal time grid", POSITIVE)
        self.input("contact_force", 0.0, "N", "Contact force on the sphere, pushing it away "
                   "from the plate, at the end of the step")
        self.sound: SphereSound | None = None
        self._pressure = np.zeros(RECEIVER_SLOTS)
        self.output_block("pressure", RECEIVER_SLOTS, "Pa", "Sound pressure of the sphere's "
                          "acceleration at receiver", self._pressures)
        declare_sound_outputs(self, lambda: self.sound)

    def check(self) -> list[str]:
        problems = []
        if self.receiver_count > RECEIVER_SLOTS:
            problems.append(f"parameter receiver_count = {self.receiver_count!r} exceeds the "
                            f"{RECEIVER_SLOTS} receivers this FMU publishes")
        if not Plate(self.length_x, self.length_y).contains(self.impact_x, self.impact_y):
            problems.append(f"parameters impact_x, impact_y = ({self.impact_x!r}, "
                            f"{self.impact_y!r}) m must lie inside the plate")
        farthest = math.hypot(0.5 * self.length_x, 0.5 * self.length_y) + 2 * self.sphere_radius
        if self.receiver_radius <= farthest + 2 * self.sound_speed * self.sample_period:
            travel = 2 * self.sound_speed * self.sample_period
            problems.append(f"parameter receiver_radius = {self.receiver_radius!r} m must exceed "
                            f"{farthest + travel:.4g} m: the plate's half diagonal and the "
                            f"sphere's diameter, {farthest:.4g} m, plus 2 sample periods of "
                            f"sound travel, {travel:.4g} m")
        return problems

    def start(self) -> None:
        sphere = Sphere(self.sphere_radius, self.sphere_density)
        receivers = hemisphere(int(self.receiver_count), self.receiver_radius,
                               (0.5 * self.length_x, 0.5 * self.length_y, 0.0))
        self.sound = SphereSound(sphere.radius, sphere.mass, (self.impact_x, self.impact_y),
                                 receivers, Air(self.air_density, self.sound_speed),
                                 sample_period=self.sample_period, start_time=self._start_time)
        self.sound.start(self.contact_force)

    def _pressures(self) -> np.ndarray:
        if self.sound is not None:
            self._pressure[:self.sound.receivers.count] = self.sound.pressure
        return self._pressure

    def _model(self) -> SphereSound:
        """The source, built by ``start``: the FMU steps and saves states only after it."""
        assert self.sound is not None, "the source is built at initialisation"
        return self.sound

    def advance(self, time: float, step: float) -> None:
        self._model().step(step, self.contact_force)

    def model_state(self) -> dict:
        return {"sound": self._model().get_state()}

    def restore_model_state(self, state: dict) -> None:
        self._model().set_state(state["sound"])
