"""The ModalPlate FMU with several control points, through fmpy."""

import numpy as np
import pytest

from fmus.modal_plate import ACTIVE_FORCES, CONTROL_SLOTS
from orchestrator.cosim.errors import SimulationError

OUTPUTS = ["impact_displacement", "impact_velocity", "control_displacement",
           "contact_free_displacement", "contact_free_velocity", "contact_compliance",
           *(f"modal_{kind}[{k}]" for kind in ("displacement", "velocity", "acceleration")
             for k in range(1, 25))]
POINTS = {"control_x": 0.3, "control_y": 0.15, "control_x_2": 0.6, "control_y_2": 0.6,
          "control_x_3": 0.455, "control_y_3": 0.585}
STEPS = (1e-6, 2e-4, 3e-5, 2e-4, 1e-6)


def run(plate, forces: np.ndarray, contact: np.ndarray | None = None) -> np.ndarray:
    """The OUTPUTS after each of STEPS with end-of-step active ``forces`` (steps, A) N."""
    inputs = plate.handle(list(ACTIVE_FORCES[:forces.shape[1]]))
    read, t, rows = plate.handle(OUTPUTS), 0.0, []
    for n, h in enumerate(STEPS):
        inputs.set(forces[n])
        if contact is not None:
            plate.set("contact_force", contact[n])
        plate.do_step(t, h)
        t += h
        rows.append(read.get().copy())
    return np.array(rows)


def worst(a: np.ndarray, b: np.ndarray) -> float:
    """The largest difference of a and b relative to each output's largest |b|."""
    return float(np.max(np.abs(a - b) / np.abs(b).max(axis=0)))


def test_two_forces_at_one_point_are_one_force_of_their_sum(open_slave):
    """Forces f1, f2 both at (0.3, 0.15) move the plate as f1 + f2 alone there."""
    rng = np.random.default_rng(0)
    forces = rng.normal(size=(len(STEPS), 2)) * 50.0
    pair = open_slave("ModalPlate", name="pair", control_count=2, control_x=0.3,
                      control_y=0.15, control_x_2=0.3, control_y_2=0.15)
    one = open_slave("ModalPlate", name="one", control_x=0.3, control_y=0.15)
    a = run(pair, forces)
    b = run(one, forces.sum(axis=1, keepdims=True))
    assert np.any(a != 0.0)
    assert worst(a, b) < 1e-13, worst(a, b)


def test_three_forces_superpose(open_slave):
    """The plate is linear: forces at three points move it as the sum of each alone."""
    rng = np.random.default_rng(1)
    forces = rng.normal(size=(len(STEPS), CONTROL_SLOTS)) * 50.0
    together = run(open_slave("ModalPlate", name="all", control_count=3, **POINTS), forces)
    alone = sum(run(open_slave("ModalPlate", name=f"alone{k}", control_count=3, **POINTS),
                    forces * (np.arange(CONTROL_SLOTS) == k)) for k in range(CONTROL_SLOTS))
    compliance = OUTPUTS.index("contact_compliance")  # the same in every run, not summed
    alone[:, compliance] /= CONTROL_SLOTS
    assert np.abs(together[:, 3]).min() > 0
    assert worst(together, alone) < 1e-13, worst(together, alone)


def test_the_contact_prediction_holds_every_active_force(open_slave):
    """The prediction for the coming step with every active force at its end value:
    w_free + compliance F_end is the impact point's deflection after that step, exactly."""
    plate = open_slave("ModalPlate", control_count=3, **POINTS)
    run(plate, np.full((len(STEPS), 3), 20.0))  # a moving plate
    h, contact = 1e-6, 35.0
    plate.set("prediction_step", h)
    plate.set_values({"active_force": -40.0, "active_force_2": 25.0, "active_force_3": 60.0})
    free, compliance = plate.get("contact_free_displacement"), plate.get("contact_compliance")
    velocity = (plate.get("contact_free_velocity")
                + plate.get("contact_velocity_compliance") * contact)
    plate.set("contact_force", contact)
    plate.do_step(sum(STEPS), h)
    assert free + compliance * contact == pytest.approx(plate.get("impact_displacement"),
                                                        rel=1e-12)
    assert velocity == pytest.approx(plate.get("impact_velocity"), rel=1e-12)
    plate.set_values({"prediction_step": 2e-4, "active_force_3": 0.0})
    moved = plate.get("contact_free_displacement")
    plate.set("active_force_3", 60.0)
    assert plate.get("contact_free_displacement") != moved  # depends on active_force_3 directly


@pytest.mark.parametrize("parameters, named", [
    ({"control_count": 4}, "control_count"),
    ({"control_count": 0}, "control_count"),
    ({"control_count": 2, "control_x_2": 0.85}, "control_x_2, control_y_2 = (0.85, 0.5) m"),
    ({"control_count": 3, "control_y_3": 0.7}, "control_x_3, control_y_3 = (0.65, 0.7) m"),
])
def test_bad_control_points_are_an_fmi2error_naming_them(open_slave, parameters, named):
    plate = open_slave("ModalPlate", initialize=False, **parameters)
    with pytest.raises(SimulationError) as info:
        plate.initialize(0.0)
    assert info.value.status == 3
    assert named in str(info.value)


def test_a_force_on_a_control_point_not_in_use_is_refused(open_slave):
    plate = open_slave("ModalPlate", control_count=2)
    plate.set("active_force_3", 5.0)
    with pytest.raises(SimulationError) as info:
        plate.do_step(0.0, 1e-6)
    assert "active_force_3 = 5.0 N is given, but control_count = 2" in str(info.value)
