"""Scenario events, input files and stop conditions in runs of the impact system, each
against an independent computation: the plate's response to a force pulse in closed
form, the free fall of a second drop, the controller's own playback of a force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.physics.impact import summarize_contact
from fmus.physics.materials import GRAVITY, Plate, Sphere
from fmus.physics.plate import plate_modes
from fmus.physics.radiation import ENERGY_REFERENCE, level
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.impact.multirate import ImpactAlgorithm
from orchestrator.impact.result import CONTACT_VARIABLES
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import scenario_from_dict

H = 2e-4  # s, the macro step
QUIET = {"figures": False}
FEW = {"receiver_count": 8}


def ramp_response(tau: np.ndarray, omega: np.ndarray, decay: np.ndarray, damped: np.ndarray,
                  mass: float) -> np.ndarray:
    """q(tau) (m) of q'' + 2 decay q' + omega^2 q = r(tau) / mass from rest, r the unit ramp
    (N/s) starting at tau = 0: (tau - 2 decay / omega^2) / omega^2 plus the homogeneous
    part that starts it at rest. tau (T, 1), the modes (K,): (T, K)."""
    t = np.maximum(tau, 0.0)
    w2 = omega**2
    a, b = 2.0 * decay / w2**2, (2.0 * decay**2 - w2) / (w2**2 * damped)
    q = (t - 2.0 * decay / w2) / w2 + np.exp(-decay * t) * (a * np.cos(damped * t)
                                                           + b * np.sin(damped * t))
    return np.where(tau > 0.0, q / mass, 0.0)


@pytest.fixture(scope="module")
def pulse():
    """A 10 N pulse on the plate's control point from events at 2 and 4 ms, the sphere
    far above (no contact), the plate with its modes below 3 kHz; run coarse (as the
    algorithm chooses) and with the pair sub-stepped at 1 us throughout."""
    scenario = scenario_from_dict({
        "run": {**QUIET, "stop_time": 0.006}, "contact": {"drop_height": 1.0},
        "plate": {"mode_frequency_limit": 3000.0}, "radiator": FEW,
        "event": [{"time": 0.002, "plate": {"active_force": 10.0}},
                  {"time": 0.004, "plate": {"active_force": 0.0}}]})
    runs = []
    for always_fine in (False, True):
        observer = MemoryObserver(["plate.impact_displacement", "plate.active_force"], H)
        run_scenario(scenario, algorithm=ImpactAlgorithm(always_fine=always_fine),
                     observers=[observer])
        runs.append(observer)
    return runs


def test_a_force_pulse_event_gives_the_plate_response_in_closed_form(pulse):
    """The force equals 10 N at every communication point from 2 ms to 3.8 ms and is linear
    between them (the plate's first-order hold): ramps over the macro steps that end at
    2 and 4 ms. The impact point's deflection at each macro step, against the modal sum of
    the four ramp responses (measured 5e-15 of its peak)."""
    coarse, fine = pulse
    t = coarse.time
    force = np.where((t >= 0.002 - 1e-12) & (t < 0.004 - 1e-12), 10.0, 0.0)
    np.testing.assert_array_equal(coarse["plate.active_force"], force)
    modes = plate_modes(Plate(), 2.0 * math.pi * 3000.0)
    coupling = modes.shapes(0.4, 0.35) * modes.shapes(0.6, 0.2)  # impact x control point
    expected = np.zeros_like(t)
    for start, sign in ((0.002 - H, 1.0), (0.002, -1.0), (0.004 - H, -1.0), (0.004, 1.0)):
        q = ramp_response(t[:, None] - start, modes.omega, modes.decay, modes.damped_omega,
                          modes.modal_mass)
        expected += sign * 10.0 / H * q @ coupling
    w = coarse["plate.impact_displacement"]
    scale = np.abs(expected).max()
    assert scale > 1e-6  # m: the pulse does move the plate
    print(f"\nclosed form: max deviation {np.abs(w - expected).max() / scale:.1e} of the peak")
    assert np.abs(w - expected).max() < 1e-9 * scale
    np.testing.assert_array_equal(fine.time, t)  # the same force, ramped through sub-steps
    assert np.abs(fine["plate.impact_displacement"] - w).max() < 1e-9 * scale


def test_a_second_drop_from_an_event(tmp_path):
    """Dropped from 1 mm, caught after its rebound; at 40 ms an event releases it from
    2 mm. The second impact comes after the free fall sqrt(2 h / g), later by the time the
    sphere needs to cover the plate's deflection w there (8 um, 42 us), at sqrt(2 g (h + w))."""
    h = 0.002
    result = run_scenario(scenario_from_dict({
        "run": {**QUIET, "stop_time": 0.065}, "contact": {"drop_height": 0.001},
        "radiator": FEW,
        "event": [{"time": 0.04, "contact": {"drop_height": h, "release": 1}}]}))
    c = result.contact
    assert result.summary["impacts"] == 2
    first, second = result.summary["impact_list"]
    assert first["time_s"] < 0.02 and first["rebound_velocity_m_s"] > 0.0
    touch = np.flatnonzero(c.time >= second["time_s"])[0]  # the first sample in contact
    w = c["plate.impact_displacement"][touch - 1]
    fall = math.sqrt(2.0 * h / GRAVITY)
    print(f"\nsecond touch {second['time_s']!r} s, free fall predicts "
          f"{0.04 + fall + w / math.sqrt(2 * GRAVITY * h)!r} s")
    assert second["time_s"] == pytest.approx(0.04 + fall + w / math.sqrt(2 * GRAVITY * h),
                                             abs=2e-7)
    assert second["impact_velocity_m_s"] == pytest.approx(math.sqrt(2 * GRAVITY * (h + w)),
                                                          rel=1e-4)  # the last sample before


def test_an_active_force_replayed_from_a_file_is_the_controllers_playback(tmp_path):
    """The same force record, played by the LmsController (mode 0) and replayed from a CSV
    file into the plate's active_force (linear): the plate gets the same force at every
    communication point, so the whole run is the same, contact and sound (measured: bit
    for bit)."""
    n = 250  # samples of a 50 ms record: the sound reaches the receivers after 28 ms
    record = np.zeros(n)
    record[20:120] = 40.0 * np.sin(np.pi * np.arange(100) / 100) ** 2  # N, 4 to 24 ms
    np.save(tmp_path / "record.npy", record)
    grid = np.arange(n + 1) * H
    rows = "".join(f"{t!r},{f!r}\n" for t, f in zip(grid.tolist(), [*record.tolist(), 0.0],
                                                     strict=True))
    (tmp_path / "force.csv").write_text('"time","plate.active_force"\n' + rows)
    common = {"run": {**QUIET, "stop_time": n * H}, "contact": {"drop_height": 0.001},
              "radiator": FEW}
    played = scenario_from_dict({**common, "controller": {
        "mode": 0, "record_file": str(tmp_path / "record.npy"), "period": n * H}})
    replayed = scenario_from_dict({**common, "input": [
        {"file": str(tmp_path / "force.csv"), "interpolation": "linear"}]})
    runs = []
    for scenario in (played, replayed):
        force = MemoryObserver(["plate.active_force"], H)
        runs.append((run_scenario(scenario, observers=[force]), force))
    (a, force_a), (b, force_b) = runs
    np.testing.assert_array_equal(force_a["plate.active_force"], [*record, 0.0])
    np.testing.assert_array_equal(force_b["plate.active_force"], force_a["plate.active_force"])
    assert a.summary["impacts"] == b.summary["impacts"] == 1
    assert a.summary["radiated_energy_j"] > 0.0
    for ours, theirs in ((a.contact, b.contact), (a.acoustics, b.acoustics)):
        np.testing.assert_array_equal(ours.time, theirs.time)
        both = [name for name in theirs.names if name in ours.names]  # ours: the controller's too
        assert both == list(theirs.names)
        mine = ours.values[:, [list(ours.names).index(name) for name in both]]
        deviation = np.abs(mine - theirs.values).max(axis=0) / np.abs(
            theirs.values).max(axis=0)
        print(f"\nlargest deviation of {len(ours.names)} series: {deviation.max():.1e} of "
              f"their peaks")
        assert np.all(deviation <= 1e-12)
    assert a.summary["peak_contact_force_n"] == pytest.approx(b.summary["peak_contact_force_n"],
                                                              rel=1e-12)


def test_the_run_stops_once_the_sphere_s_energy_is_below_its_level():
    """Bouncing (never caught), dropped from 1 mm: its energy m g h out of contact; the
    level 1.5 dB below it is crossed when the first rebound leaves (restitution < 0.84),
    so the run ends at the first macro step after that contact, its results kept."""
    h = 0.001
    start = level(Sphere().mass * GRAVITY * h, ENERGY_REFERENCE)
    result = run_scenario(scenario_from_dict({
        "run": {**QUIET, "stop_time": 0.1}, "contact": {"drop_height": h, "max_impacts": 0},
        "radiator": FEW, "stop": {"sphere_energy_level": start - 1.5}}))
    c = result.contact
    first = summarize_contact(c.time, c["contact.contact_force"], c["contact.indentation"],
                              c["contact.sphere_velocity"])
    end = first.start + first.duration
    assert result.summary["impacts"] == 1
    assert end < c.time[-1] <= end + H
    assert c.time[-1] == pytest.approx(round(c.time[-1] / H) * H, abs=1e-12)  # a macro step
    assert result.summary["stopped_by"].startswith(f"sphere_energy_level = {start - 1.5!r} dB "
                                                   f"re 1 pJ")
    assert set(CONTACT_VARIABLES) <= set(c.names)


def test_the_run_stops_once_the_radiated_power_has_died_away():
    """A damped plate: the radiated power level rises above L as the sound of the impact
    arrives and decays below it later; the run ends at the first macro step where it is
    below L again (not before the sound arrives, when the power is still nil)."""
    given = {"run": {**QUIET, "stop_time": 0.15},
             "contact": {"drop_height": 1e-4, "initial_velocity": 0.99},
             "plate": {"loss_factor": 0.3}, "radiator": FEW}
    whole = run_scenario(scenario_from_dict(given)).acoustics
    power = whole["radiator.power_level"]
    threshold = float(power.max()) - 20.0  # dB re 1 pW
    heard = int(np.argmax(power >= threshold))
    quiet = heard + int(np.argmax(power[heard:] < threshold))
    assert 0 < heard < quiet < power.size - 1  # the level crossed L up, then down, in the run
    stopped = run_scenario(scenario_from_dict({**given, "stop": {"power_level": threshold}}))
    assert stopped.acoustics.time[-1] == pytest.approx(whole.time[quiet], abs=1e-12)
    assert stopped.summary["stopped_by"].startswith(f"power_level = {threshold!r} dB re 1 pW")
    np.testing.assert_array_equal(stopped.acoustics["radiator.power_level"], power[:quiet + 1])
