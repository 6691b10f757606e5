"""The AcousticRadiator FMU through fmpy: radiation physics, rest, state, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.acoustic_radiator import read_pressure_record
from fmus.physics.materials import Plate
from fmus.physics.plate import PlateModes, plate_modes
from orchestrator.cosim.errors import SimulationError
from orchestrator.cosim.slave import Slave
from tests.physics.test_radiation import (
    MACRO,
    WALLACE_11,
    free_vibration_inputs,
    twice_kicked_inputs,
)

MODEL = "AcousticRadiator"
SLOTS = 24  # modal inputs modal_displacement[1..24], modal_velocity[1..24]
Q = [f"modal_displacement[{k}]" for k in range(1, SLOTS + 1)]
V = [f"modal_velocity[{k}]" for k in range(1, SLOTS + 1)]


@pytest.fixture(scope="module")
def shared(fmu):
    """One default radiator (24 modes, 513 receivers) for the module, and its initial state."""
    slave = Slave(fmu(MODEL), "radiator")
    slave.initialize(0.0)
    initial = slave.get_state()
    yield slave, initial
    slave.free_state(initial)
    slave.close()


@pytest.fixture
def radiator(shared) -> Slave:
    """The shared radiator, rolled back to t = 0 with the plate at rest."""
    slave, initial = shared
    slave.set_state(initial)
    return slave


@pytest.fixture(scope="module")
def modes() -> PlateModes:
    return plate_modes(Plate(), 2.0 * math.pi * 2500.0)


def receiver_names(slave: Slave, prefix: str) -> list[str]:
    return [f"{prefix}[{k}]" for k in range(1, slave.get("receiver_count") + 1)]


def feed(slave: Slave, inputs: list[tuple[float, np.ndarray, np.ndarray]], outputs: list[str],
         t: float = 0.0) -> tuple[np.ndarray, float]:
    """Set each (h, q, v) at the start of its step and step; the outputs after every
    step (one row each) and the end time."""
    q, v, out = slave.handle(Q), slave.handle(V), slave.handle(outputs)
    rows = []
    for h, qk, vk in inputs:
        q.set(qk)
        v.set(vk)
        slave.do_step(t, h)
        t += h
        rows.append(out.get().copy())
    return np.array(rows), t


# ------------------------------------------------------------------ radiation efficiency
@pytest.mark.parametrize("ka", sorted(WALLACE_11))
def test_radiation_efficiency_of_mode_11_matches_wallace(radiator, ka):
    """sigma = W / (rho0 c0 S <v^2>) from the FMU's 513 receiver pressures.

    Mode 1 is (1, 1); q_1 = A sin(omega t) is fed at the start of each step of T / 40
    (T the period), the other modes rest. W is the mean of sum_r dA_r p_r^2 / (rho0 c0),
    dA_r = 2 pi R^2 / 513, over whole periods once the sound from the whole plate has
    arrived (~31 ms); <v^2> = (A omega)^2 / 2 * 1/4 (the mean square of phi_11 is 1/4).
    """
    get = radiator.get
    rho0, c0, length_x, length_y = (get(n) for n in ("air_density", "sound_speed",
                                                     "length_x", "length_y"))
    names = receiver_names(radiator, "pressure")
    area = 2.0 * math.pi * get("receiver_radius") ** 2 / len(names)
    omega = ka * c0 / length_x
    period, per_period, amplitude = 2.0 * math.pi / omega, 40, 1e-6
    h = period / per_period
    settled = math.ceil(0.035 / period) * per_period  # steps before the average starts
    averaged = math.ceil(0.03 / period) * per_period  # whole periods, at least one
    drive = radiator.handle(["modal_displacement[1]", "modal_velocity[1]"])
    pressure, power = radiator.handle(names), radiator.handle(["power", "energy"])
    from_pressures, reported = [], []
    for i in range(settled + averaged):
        t = i * h
        drive.set([amplitude * math.sin(omega * t), amplitude * omega * math.cos(omega * t)])
        radiator.do_step(t, h)
        if i == settled - 1:
            energy_before = power.get()[1]
        if i >= settled:
            from_pressures.append(area * np.sum(pressure.get() ** 2) / (rho0 * c0))
            reported.append(power.get()[0])
    mean_power = float(np.mean(from_pressures))
    np.testing.assert_allclose(reported, from_pressures, rtol=2e-15)  # measured 4.8e-16
    # the energy integral against the mean of the sampled power: measured 4.6e-5 to 2.3e-4
    assert power.get()[1] - energy_before == pytest.approx(mean_power * averaged * h, rel=7e-4)
    mean_square_velocity = (amplitude * omega) ** 2 / 2.0 / 4.0
    sigma = mean_power / (rho0 * c0 * length_x * length_y * mean_square_velocity)
    # measured within 1.3 % (0.8 %, 0.6 %, 1.3 %); issue 2's acceptance bound is 3 %
    assert sigma == pytest.approx(WALLACE_11[ka], rel=0.03)


# --------------------------------------------------------------------- rest and energy
def test_plate_at_rest_radiates_exactly_zero(radiator):
    outputs = radiator.handle([*receiver_names(radiator, "pressure"), "power", "energy"])
    t = 0.0
    for h in [MACRO] * 100 + [1e-6] * 50 + [5e-3] * 8 + [37e-6] * 20 + [MACRO] * 10:
        radiator.do_step(t, h)
        t += h
    assert t > 0.06  # past the sound's travel time
    assert np.all(outputs.get() == 0.0)
    assert radiator.get("power_level") == radiator.get("energy_level") == -300.0


def test_energy_is_nonnegative_and_nondecreasing(radiator, modes):
    steps = [MACRO] * 150 + [1e-6] * 30 + [MACRO] * 100
    rows, _ = feed(radiator, list(free_vibration_inputs(modes, steps)), ["energy", "power"])
    energy, power = rows.T
    assert energy[-1] > 0.0 and power.max() > 0.0
    assert np.all(energy >= 0.0) and np.all(power >= 0.0)
    assert np.all(np.diff(energy) >= 0.0)


def test_state_restore_gives_bit_identical_steps(radiator, modes):
    """Save at 30 ms (the sound has arrived), step past, restore: the same outputs again."""
    steps = [MACRO] * 150 + [MACRO, 1e-6, 37e-6, MACRO, 2 * MACRO] * 2
    inputs = list(free_vibration_inputs(modes, steps))
    outputs = [*receiver_names(radiator, "pressure"), "power", "energy"]
    _, t = feed(radiator, inputs[:150], ["energy"])
    state = radiator.get_state()
    first, _ = feed(radiator, inputs[150:], outputs, t)
    radiator.set_state(state)
    second, _ = feed(radiator, inputs[150:], outputs, t)
    radiator.free_state(state)
    assert np.all(first[:, -1] > 0.0) and np.any(first[:, :-2] != 0.0)
    np.testing.assert_array_equal(first, second)


# ------------------------------------------------------------------ calculated parameters
def test_mode_frequencies_match_the_plate_fmu(radiator, open_slave):
    plate = open_slave("ModalPlate")
    names = [f"acoustic_mode_frequency[{k}]" for k in range(1, SLOTS + 1)]
    ours = radiator.handle(names).get().copy()
    assert np.array_equal(ours, plate.handle(names).get())
    assert ours[:6] == pytest.approx([135.84, 312.54, 366.64, 543.34, 607.05, 751.30],
                                     abs=0.01)  # measured 4.2e-3 Hz


def test_receivers_lie_on_the_hemisphere_above_the_plate_centre(radiator):
    x, y, z = (radiator.handle(receiver_names(radiator, f"receiver_{a}")).get().copy()
               for a in "xyz")
    assert x.size == 513 and np.all(z > 0.0)
    radius = np.sqrt((x - 0.4) ** 2 + (y - 0.35) ** 2 + z**2)
    np.testing.assert_allclose(radius, radiator.get("receiver_radius"), rtol=1e-15)  # 2.2e-16
    assert radiator.get("receiver_radius") == 10.0


# --------------------------------------------------------------------- bad input
@pytest.mark.parametrize("name, value", [
    ("receiver_count", 0),
    ("receiver_count", 600),
    ("receiver_radius", 0.0),
    ("sound_speed", -340.0),
    ("air_density", math.nan),
    ("element_size", 0.0),
    ("acoustic_frequency_limit", 1.0),
])
def test_bad_parameters_return_fmi2error_naming_the_parameter(open_slave, name, value):
    slave = open_slave(MODEL, initialize=False, **{name: value})
    with pytest.raises(SimulationError) as info:
        slave.initialize(0.0)
    assert info.value.status == 3  # fmi2Error, not fmi2Fatal
    assert name in str(info.value)


@pytest.mark.parametrize("h", [0.0, -2e-4, math.nan])
def test_bad_step_size_returns_fmi2error(open_slave, h):
    slave = open_slave(MODEL, acoustic_frequency_limit=200.0, receiver_count=4)  # 1 mode: fast
    with pytest.raises(SimulationError) as info:
        slave.do_step(0.0, h)
    assert info.value.status == 3
    assert "step size" in str(info.value)


# ------------------------------------------------------------------ interval pressures
def interval_reads(slave: Slave, modes: PlateModes, intervals: int
                   ) -> tuple[int, list[str], list[str], list]:
    """The quadrature node count, the pressure and interval_pressure names, and free
    vibration inputs over ``intervals`` sample intervals, intervals 170 and 171 in 1 us
    sub-steps (the sound arrives after about 150)."""
    count = slave.get("quadrature_count")
    receivers = receiver_names(slave, "pressure")
    nodes = [f"interval_pressure[{g},{r}]" for g in range(1, count + 1)
             for r in range(1, len(receivers) + 1)]
    steps: list[float] = []
    for n in range(intervals):
        steps += [MACRO / 20] * 20 if n in (170, 171) else [MACRO]
    return count, receivers, nodes, list(free_vibration_inputs(modes, steps))


def test_interval_pressures_are_right_whenever_read(shared, modes):
    """interval_pressure (computed when read) after random steps, two intervals split
    into 1 us sub-steps and a stretch rolled back through a saved state, equals a run that
    reads it after every step; the last interval's node quadrature is the energy the
    interval added (the nodes' agreement with the physics: tests/study/test_paths.py)."""
    slave, initial = shared
    slave.set_state(initial)
    count, receivers, nodes, inputs = interval_reads(slave, modes, 260)
    assert count == 9
    weights = slave.handle([f"quadrature_weight[{g}]" for g in range(1, count + 1)]).get()
    assert weights.sum() == pytest.approx(MACRO, rel=1e-14)
    every, _ = feed(slave, inputs, nodes + ["energy"])

    slave.set_state(initial)
    read_at = set(np.random.default_rng(3).choice(len(inputs), 40, replace=False).tolist())
    q, v, out = slave.handle(Q), slave.handle(V), slave.handle(nodes)
    saved = None
    t, i = 0.0, 0
    while i < len(inputs):
        if i == 200 and saved is None:
            saved = (slave.get_state(), t)
        h, qk, vk = inputs[i]
        q.set(qk)
        v.set(vk)
        slave.do_step(t, h)
        t += h
        i += 1
        if i - 1 in read_at or i == len(inputs):
            assert np.array_equal(out.get(), every[i - 1, :-1]), f"after step {i - 1}"
        if i == 230 and saved:
            state, t = saved
            slave.set_state(state)  # back to step 200, read there at once
            slave.free_state(state)
            saved, i = False, 200
            assert np.array_equal(out.get(), every[199, :-1])
    last = every[-1, :-1].reshape(count, -1)  # the last interval's nodes, (G, R)
    assert np.abs(last).max() > 0
    area = 2.0 * math.pi * slave.get("receiver_radius") ** 2 / len(receivers)
    impedance = slave.get("air_density") * slave.get("sound_speed")
    added = every[-1, -1] - every[-2, -1]
    # measured 1.8e-13: round-off of a difference of the cumulative energy (up to 6e-13
    # on the intervals before)
    assert area * weights @ np.sum(last**2, axis=1) / impedance == pytest.approx(added, rel=1e-12)


def test_pressures_power_and_energy_are_right_whenever_read(shared, modes):
    """All 513 pressures, power, energy and their levels (computed when read) read after
    random steps of a plate hit twice, and at once after a restore, equal a run that
    reads them after every step."""
    slave, initial = shared
    slave.set_state(initial)
    names = [*receiver_names(slave, "pressure"), "power", "energy", "power_level",
             "energy_level"]
    inputs = twice_kicked_inputs(modes, 260)
    every, _ = feed(slave, inputs, names)
    assert np.all(every[-1] != 0.0)

    slave.set_state(initial)
    read_at = set(np.random.default_rng(4).choice(len(inputs), 40, replace=False).tolist())
    q, v, out = slave.handle(Q), slave.handle(V), slave.handle(names)
    t, i, saved = 0.0, 0, None
    while i < len(inputs):
        if i == 300 and saved is None:
            saved = slave.get_state(), t
        h, qk, vk = inputs[i]
        q.set(qk)
        v.set(vk)
        slave.do_step(t, h)
        t += h
        if i in read_at or i == len(inputs) - 1:
            assert np.array_equal(out.get(), every[i]), f"after step {i}"
        i += 1
        if i == 450 and saved:
            state, t = saved
            slave.set_state(state)  # back to step 300, read there at once
            slave.free_state(state)
            saved, i = False, 300
            assert np.array_equal(out.get(), every[299])


# ------------------------------------------------------------------ pressure record
def test_pressure_record_holds_the_outputs_of_every_sample_point(open_slave, modes, tmp_path):
    """The .npz of pressure_record_file, written at fmi2Terminate, holds what pressure
    and interval_pressure give at every sample point, bit for bit, through 1 us
    sub-steps and a stretch rolled back through a saved state."""
    file = tmp_path / "pressures.npz"
    slave = open_slave(MODEL, pressure_record_file=str(file))
    count, receivers, nodes, inputs = interval_reads(slave, modes, 240)
    q, v, out = slave.handle(Q), slave.handle(V), slave.handle(receivers + nodes)
    grid, at_nodes, saved = [out.get()[:len(receivers)].copy()], [], None
    t, i, elapsed = 0.0, 0, 0
    while i < len(inputs):
        if i == 200 and saved is None:
            saved = (slave.get_state(), t, elapsed)
        h, qk, vk = inputs[i]
        q.set(qk)
        v.set(vk)
        slave.do_step(t, h)
        t, i = t + h, i + 1
        if abs(t / MACRO - round(t / MACRO)) < 1e-9:  # on a sample point
            values = out.get().copy()
            grid[elapsed + 1:] = [values[:len(receivers)]]
            at_nodes[elapsed:] = [values[len(receivers):].reshape(count, -1)]
            elapsed += 1
        if i == 220 and saved:
            state, t, elapsed = saved  # back to interval 200 of the record
            slave.set_state(state)
            slave.free_state(state)
            saved, i = False, 200
    slave.terminate()
    with np.load(file) as record:
        assert record["grid"].shape == (len(receivers), 241)
        assert np.array_equal(record["grid"], np.array(grid).T)
        assert np.array_equal(record["nodes"], np.array(at_nodes).transpose(2, 0, 1))
        assert np.abs(record["nodes"]).max() > 0
        weights = slave.handle([f"quadrature_weight[{g}]" for g in range(1, count + 1)]).get()
        assert np.array_equal(record["weights"], weights)
        assert float(record["sample_period"]) == MACRO
        loaded = {name: record[name] for name in record.files}
    mapped = read_pressure_record(file, mapped=True)  # the study's reader: maps, not copies
    assert sorted(mapped) == sorted(loaded)
    assert isinstance(mapped["nodes"], np.memmap) and not mapped["nodes"].flags.writeable
    assert all(np.array_equal(mapped[name], loaded[name]) for name in loaded)


def test_pressure_record_refuses_a_step_that_skips_a_sample_point(open_slave, tmp_path):
    slave = open_slave(MODEL, acoustic_frequency_limit=200.0, receiver_count=4,
                       pressure_record_file=str(tmp_path / "p.npz"))
    slave.do_step(0.0, 0.5 * MACRO)
    with pytest.raises(SimulationError) as info:
        slave.do_step(0.5 * MACRO, MACRO)  # ends between t_1 and t_2
    assert info.value.status == 3
    assert "pressure_record_file" in str(info.value) and "sample point" in str(info.value)


def test_pressure_record_that_cannot_be_written_fails_terminate(open_slave, tmp_path):
    file = tmp_path / "missing" / "p.npz"
    slave = open_slave(MODEL, acoustic_frequency_limit=200.0, receiver_count=4,
                       pressure_record_file=str(file))
    slave.do_step(0.0, MACRO)
    with pytest.raises(SimulationError) as info:
        slave.terminate()
    assert info.value.status == 3
    assert "pressure_record_file" in str(info.value) and str(file) in str(info.value)
