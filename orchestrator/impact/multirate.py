"""The impact algorithm: fine sub-steps through a contact, macro steps otherwise.

The *contact* (SphereContact) and the *plate* (ModalPlate), coupled both ways, are
sub-stepped together at the fine step h [s] while the sphere is in contact or reaches the
plate within the coming macro step H [s], and take one exact step of H otherwise (rolled
back and redone finely if it ends in contact). A *follower* (SphereRadiator) steps right
after them; the slow slaves (radiator, controller) take H from their inputs at its start.
The scheme and why it loses nothing: docs/architecture.md, "The impact algorithm".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orchestrator.cosim.algorithms import Algorithm, SystemInstance, end_of_step, step_between
from orchestrator.cosim.errors import SystemStructureError
from orchestrator.cosim.ssp import split_name

PREDICTION = ("contact_free_displacement", "contact_free_velocity", "contact_compliance",
              "contact_velocity_compliance")
PLATE_INPUTS = ("plate_free_displacement", "plate_free_velocity", "plate_compliance",
                "plate_velocity_compliance")


@dataclass
class StepCounts:
    """How the run went: macro steps taken coarse and fine, sub-steps, rollbacks."""

    coarse: int = 0
    fine: int = 0
    sub_steps: int = 0
    rollbacks: int = 0


class ImpactAlgorithm(Algorithm):
    """Macro step H [s] for all, fine step h [s] for contact and plate near contact.

    ``always_fine`` sub-steps the contact and the plate at h for the whole run (the
    reference for the multi-rate scheme). ``lookahead`` is the time to contact [s]
    below which a coarse step saves the pair's FMU state for a possible rollback.
    ``predict=False`` ignores the free-flight prediction and finds every contact by
    rollback alone (the safety net, exercised in the tests). ``follower`` names the
    slave that steps with the pair, if the system has it.
    """

    def __init__(self, macro_step: float = 2e-4, fine_step: float = 1e-6,
                 contact: str = "contact", plate: str = "plate", always_fine: bool = False,
                 lookahead: float | None = None, predict: bool = True,
                 follower: str = "sphere_radiator") -> None:
        super().__init__()
        ratio = macro_step / fine_step
        if not (fine_step > 0 and macro_step > 0 and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError(f"macro_step {macro_step!r} s must be a positive whole multiple "
                             f"of fine_step {fine_step!r} s")
        self.macro_step = macro_step
        self.fine_step = fine_step
        self.sub_steps = round(ratio)
        self.contact_name = contact
        self.plate_name = plate
        self.always_fine = always_fine
        self.lookahead = 10 * macro_step if lookahead is None else lookahead
        self.predict = predict
        self.follower_name = follower
        self.counts = StepCounts()

    def setup(self, system: SystemInstance, start_time: float, stop_time: float) -> None:
        for name in (self.contact_name, self.plate_name):
            if name not in system.slaves:
                raise SystemStructureError(f"impact algorithm: the system has no component "
                                           f"{name!r} (components: {sorted(system.slaves)})")
        self.contact = system.slaves[self.contact_name]
        self.plate = system.slaves[self.plate_name]
        # the exchange's own handles where they match: the calls that change nothing skipped
        shared = system.handle
        self._prediction = shared(self.plate_name, PREDICTION)
        self._plate_inputs = shared(self.contact_name, PLATE_INPUTS)
        self._force_out = shared(self.contact_name, ["contact_force"])
        self._state = self.contact.handle(["time_to_contact"])
        self._touching = self.contact.handle(["in_contact"])
        self._pair = (self.contact_name, self.plate_name)
        self._follower = system.slaves.get(self.follower_name)
        self._follow = None
        if self._follower is not None:
            feeds = [c for c in system.system.connections
                     if c.end_component == self.follower_name]
            if any(c.start_component != self.contact_name for c in feeds):
                raise SystemStructureError(f"impact algorithm: the follower "
                                           f"{self.follower_name!r} must be fed by "
                                           f"{self.contact_name!r} alone")
            if feeds:
                self._follow = (shared(self.contact_name, [c.start_variable for c in feeds]),
                                shared(self.follower_name, [c.end_variable for c in feeds]))
        self._slow = [name for name in system.slaves
                      if name not in self._pair and name != self.follower_name]
        slow = {c.end_variable for c in system.system.connections
                if c.end_component == self.plate_name and c.start_component in self._slow}
        manipulated = {split_name(name)[1] for m in self._manipulators for name in m.targets
                       if split_name(name)[0] == self.plate_name}
        held = sorted(name for name in slow | manipulated
                      if self.plate.variable(name).type == "Real")
        self._held = self.plate.handle(held) if held else None
        self._held_start = self._held.get().copy() if self._held is not None else None
        self._force_in = self.plate.handle(["contact_force"])
        self._start = start_time
        self._stop = stop_time
        self._n = 0
        self._prediction_step: float | None = None
        self.counts = StepCounts()

    def step(self, system: SystemInstance, time: float) -> float:
        end = end_of_step(self._start + (self._n + 1) * self.macro_step, self._stop,
                          self.macro_step)
        h = step_between(time, end, self.macro_step)
        system.write_inputs()  # every input from the outputs at the start of the step
        self.manipulate(system, time, end)
        held_end = self._held.get().copy() if self._held is not None else None
        if self.always_fine or self._contact_ahead(h):
            self._fine(time, end, held_end)
        elif not self._coarse(time, h):
            self.counts.rollbacks += 1
            self._fine(time, end, held_end)
        self._held_start = held_end
        for name in self._slow:
            system.slaves[name].do_step(time, h)
        system.read_outputs()
        self._n += 1
        return end

    def _contact_ahead(self, h: float) -> bool:
        if self._touching.get()[0]:
            return True
        return self.predict and self._state.get()[0] <= h

    def _pair_step(self, time: float, h: float, may_roll_back: bool = False) -> None:
        """One Gauss-Seidel step of contact and plate over h, the contact implicit."""
        if h != self._prediction_step:
            self.plate.set("prediction_step", h)
            self._prediction_step = h
        self._plate_inputs.set(self._prediction.get())
        self.contact.do_step(time, h, may_roll_back)
        self._force_in.set(self._force_out.get())
        self.plate.do_step(time, h, may_roll_back)

    def _follow_step(self, time: float, h: float) -> None:
        """The follower's step over h, with the contact's outputs at its end."""
        if self._follower is None:
            return
        if self._follow is not None:
            self._follow[1].set(self._follow[0].get())
        self._follower.do_step(time, h)

    def _fine(self, time: float, end: float, held_end: np.ndarray | None) -> None:
        self.counts.fine += 1
        n = max(1, round((end - time) / self.fine_step))
        for k in range(n):
            t = time + k * self.fine_step
            t_next = end if k == n - 1 else time + (k + 1) * self.fine_step
            if held_end is not None:  # the slow inputs' first-order hold over the macro step
                fraction = (t_next - time) / (end - time)
                ramp = self._held_start + fraction * (held_end - self._held_start)
                assert self._held is not None, "held_end is read from it"
                self._held.set(ramp)
            h = step_between(t, t_next, self.fine_step)
            self._pair_step(t, h)
            self._follow_step(t, h)
            self.counts.sub_steps += 1
            if k < n - 1:
                self.notify(t_next)

    def _coarse(self, time: float, h: float) -> bool:
        """One exact step of h; False (and nothing done) if it would end in contact."""
        near = self._state.get()[0] < self.lookahead
        states = (self.contact.get_state(), self.plate.get_state()) if near else None
        try:
            self._pair_step(time, h, may_roll_back=states is not None)
            if not self._touching.get()[0]:
                self.counts.coarse += 1
                self._follow_step(time, h)
                return True
            if states is None:
                raise SystemStructureError(
                    f"impact algorithm: a contact began inside the coarse step at t = {time!r} s"
                    f" with no saved state; raise the lookahead ({self.lookahead!r} s)")
            self.contact.set_state(states[0])
            self.plate.set_state(states[1])
            self._prediction_step = None  # the restored plate has its old prediction_step
            return False
        finally:
            if states is not None:
                self.contact.free_state(states[0])
                self.plate.free_state(states[1])
