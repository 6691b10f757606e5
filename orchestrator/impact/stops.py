"""Stop conditions of an impact run: a number of impacts, a sphere at rest, silence."""

from __future__ import annotations

from fmus.physics.radiation import ENERGY_REFERENCE, level
from orchestrator.cosim.protocols import Manipulator, RunningSystem


class StopConditions(Manipulator):
    """The run ends at the first communication point out of contact at which ``impacts``
    contacts have ended, at which the sphere's energy (SphereContact.sphere_energy) is
    below ``sphere_energy_level`` dB re 1 pJ, or at which the radiated power
    (AcousticRadiator.power_level) has fallen below ``power_level`` dB re 1 pW after
    rising above it (the sound of the impacts so far has died away)."""

    def __init__(self, impacts: int | None = None, sphere_energy_level: float | None = None,
                 power_level: float | None = None, contact: str = "contact",
                 radiator: str = "radiator") -> None:
        self.impacts = impacts
        self.sphere_energy_level = sphere_energy_level
        self.power_level = power_level
        self.contact = contact
        self.radiator = radiator

    def start(self, system: RunningSystem, time: float) -> None:
        slave = system.slaves[self.contact]
        self._count = slave.handle(["impact_count"])
        self._touching = slave.handle(["in_contact"])
        self._energy = slave.handle(["sphere_energy"])
        if self.power_level is not None:
            self._power = system.slaves[self.radiator].handle(["power_level"])
            self._heard = False  # the power has been at or above power_level

    def stop(self, system: RunningSystem, time: float) -> str | None:
        if self.power_level is not None:
            power = float(self._power.get()[0])  # dB re 1 pW
            self._heard = self._heard or power >= self.power_level
        if self._touching.get()[0]:
            return None
        if self.impacts is not None and self._count.get()[0] >= self.impacts:
            return f"impacts = {self.impacts}: {self.impacts} contact(s) have ended"
        if self.sphere_energy_level is not None:
            energy = level(float(self._energy.get()[0]), ENERGY_REFERENCE)
            if energy < self.sphere_energy_level:
                return (f"sphere_energy_level = {self.sphere_energy_level!r} dB re 1 pJ: the "
                        f"sphere's energy is down to {energy:.1f} dB re 1 pJ")
        if self.power_level is not None and self._heard and power < self.power_level:
            return (f"power_level = {self.power_level!r} dB re 1 pW: the radiated power has "
                    f"fallen to {power:.1f} dB re 1 pW")
        return None
