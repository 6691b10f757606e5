"""Paths of the control problem identified through the FMUs, checked independently."""

import dataclasses
import math
import pickle

import numpy as np
import pytest

from fmus.acoustic_radiator import read_pressure_record
from fmus.control.optimum import exact_optimum
from fmus.control.quadratic import QuadraticForm
from fmus.physics.materials import Plate
from fmus.physics.plate import PlateDynamics, plate_modes
from fmus.physics.radiation import Radiator, plate_elements
from fmus.physics.receivers import hemisphere
from orchestrator.impact.scenario import scenario_from_dict
from orchestrator.study import paths

CONTROL = (0.3, 0.15)  # m


@pytest.fixture(scope="module")
def scenario():
    """A short impact that starts at once (60 ms, 4 receivers), controlled at CONTROL."""
    return scenario_from_dict({
        "run": {"stop_time": 0.06, "figures": False},
        "contact": {"drop_height": 0.001, "initial_velocity": 0.98},
        "plate": {"control_x": CONTROL[0], "control_y": CONTROL[1]},
        "radiator": {"receiver_count": 4}})


def direct_hat_pressure(times: np.ndarray, point: tuple[float, float]) -> np.ndarray:
    """Pressure (R, times) Pa of a unit hat force centred at T = 0.2 ms at ``point``, by the
    closed-form modal response and the Rayleigh sum with retarded time over 2 cm elements."""
    T, rho, c0 = 2e-4, 1.2, 340.0
    plate = Plate()
    modes = plate_modes(plate, 2 * math.pi * 2500.0)
    lam = -modes.decay + 1j * modes.damped_omega
    w, mass = modes.omega, plate.modal_mass
    # unit modal ramp force t/T: q = (t - 2 delta/w^2)/(w^2 M T) + Re(C e^(lam t)), q(0) = q'(0) = 0
    a = 2 * modes.decay / (w**4 * mass * T)
    b = (modes.decay * a - 1 / (w**2 * mass * T)) / modes.damped_omega
    ramp_coefficient = (a - 1j * b) * lam**2  # q'' of the ramp response: Re(coef e^(lam t))

    def acceleration(t: np.ndarray) -> np.ndarray:  # (..., K) for a unit hat at T
        out = np.zeros(t.shape + (modes.count,))
        for shift, sign in ((0.0, 1.0), (T, -2.0), (2 * T, 1.0)):
            s = t - shift
            on = s >= 0
            out[on] += sign * np.real(ramp_coefficient * np.exp(np.multiply.outer(s[on], lam)))
        return out * modes.shapes(*point)

    x, y, area = plate_elements(plate.length_x, plate.length_y, 0.02)
    shapes = modes.shapes(x, y)  # (I, K)
    receivers = hemisphere(4, 10.0, (0.4, 0.35, 0.0))
    out = np.zeros((receivers.count, times.size))
    for r, position in enumerate(receivers.positions):
        distance = np.linalg.norm(position - np.column_stack([x, y, 0 * x]), axis=1)
        for chunk in np.array_split(np.arange(times.size), 20):
            retarded = times[chunk, None] - distance[None, :] / c0  # (t, I)
            accel = acceleration(retarded)  # (t, I, K)
            out[r, chunk] = -rho / (2 * math.pi) * area * np.einsum(
                "tik,ik,i->t", accel, shapes, 1.0 / distance)
    return out


def test_secondary_path_matches_direct_plate_and_radiation_physics(scenario):
    """At the grid points: the closed-form continuous Rayleigh pressure. At the Gauss
    nodes: the plate and radiator physics stepped in this process, with no FMI."""
    secondary = paths.radiate(scenario, paths.secondary_history(scenario))
    n = secondary.nodes.shape[1]
    grid = direct_hat_pressure(np.arange(n + 1) * 2e-4, CONTROL)
    scale = np.abs(grid).max()
    assert scale > 0
    assert np.max(np.abs(secondary.grid - grid)) < 7e-14 * scale  # measured 2.1e-14
    modes = plate_modes(Plate(), 2 * math.pi * 2500.0)
    plate = PlateDynamics(modes, [(0.4, 0.35), CONTROL])
    radiator = Radiator(modes, hemisphere(4, 10.0, (0.4, 0.35, 0.0)))
    nodes = np.empty_like(secondary.nodes)
    for k in range(n):
        q, v = plate.q.copy(), plate.v.copy()
        t = 0.0
        for g, u in enumerate(secondary.offsets):
            radiator.step(u - t, q, v)
            t = u
            nodes[:, k, g] = radiator.pressure
        radiator.step(2e-4 - t, q, v)
        plate.step(2e-4, np.array([0.0, 1.0 if k == 0 else 0.0]))
    assert np.max(np.abs(secondary.nodes - nodes)) < 1e-11 * scale  # measured 3.2e-12


def test_primary_radiated_through_the_fmu_keeps_the_cosimulation_energy(scenario):
    run = paths.cosimulate(scenario, pressures=True)
    primary = paths.radiate(scenario, run.history)
    energy = run.result.summary["radiated_energy_j"]
    assert primary.grid == pytest.approx(run.pressure, rel=1e-12, abs=1e-15)
    scale = np.abs(primary.nodes).max()  # recorded in the co-simulation = radiated offline
    assert np.max(np.abs(run.pressures.nodes - primary.nodes)) < 1e-12 * scale
    assert run.pressures.offsets == pytest.approx(primary.offsets, rel=1e-15)
    assert energy > 0
    assert primary.energy == pytest.approx(energy, rel=1e-12)  # measured 0
    assert primary.quadrature_energy() == pytest.approx(energy, rel=1e-15)  # measured 2.2e-16


def test_resampled_pressures_are_the_radiator_stepped_to_every_point(scenario):
    """Listening records: within each interval, the interpolant through the quadrature
    nodes is the FMU's own pressure stepped to T / k, k = 2, 3, 4, 8 (impact included)."""
    run = paths.cosimulate(scenario, pressures=True)
    for k in (2, 3, 4, 8):
        stepped = paths.radiate(scenario, run.history, k).samples()
        assert np.abs(stepped).max() > 0
        error = np.abs(run.pressures.resampled(k) - stepped).max() / np.abs(stepped).max()
        assert error < 3e-8, k  # measured 3.8e-14, 5.6e-10, 6.8e-9, 9.1e-9


def test_collocated_linear_hold_primary_is_cancelled(scenario):
    """A primary force held linear between 0.2 ms points at the control point itself:
    the exact optimum is its negative and removes it to round-off (>= 60 dB). The plate
    is damped (loss factor 0.5) so that the sound has died away within the 60 ms records."""
    steps = round(0.06 / 2e-4)
    force = np.zeros(steps)
    force[:4] = [300.0, 900.0, 400.0, 50.0]  # N at t_1..t_4: a 1 ms pulse
    collocated = scenario_from_dict({
        "run": {"stop_time": 0.06, "figures": False},
        "plate": {"control_x": 0.4, "control_y": 0.35, "loss_factor": 0.5},  # at the impact
        "radiator": {"receiver_count": 4}})
    primary = paths.radiate(collocated, paths.forced_history(collocated, contact_force=force))
    secondary = paths.radiate(collocated, paths.secondary_history(collocated))
    form = QuadraticForm.from_channels(paths.channels(primary, secondary), steps)
    x = exact_optimum(form, first=1)  # sample j is the force at t_j: the pulse is x_1..x_4
    reduction = 10 * math.log10(form.energy(x) / form.energy(np.zeros(steps)))
    print(f"collocated linear-hold primary: {reduction:.1f} dB")
    assert reduction < -60.0  # issue 6's bound; measured -82.1 dB
    assert x[1:5] == pytest.approx(-force[:4], rel=3e-5)  # measured 1.0e-5


def test_exact_optimum_energy_is_the_time_domain_sum_over_all_513_receivers():
    """Co-simulated paths, every receiver: the optimum's energy from the quadratic form is the
    explicit sum of squared Gauss-node pressures, and random changes of the optimum raise it."""
    scenario = scenario_from_dict({
        "run": {"stop_time": 0.04, "figures": False},
        "contact": {"drop_height": 0.001, "initial_velocity": 0.98},
        "plate": {"control_x": CONTROL[0], "control_y": CONTROL[1], "loss_factor": 0.5}})
    primary = paths.radiate(scenario, paths.cosimulate(scenario).history)
    secondary = paths.radiate(scenario, paths.secondary_history(scenario))
    channels = paths.channels(primary, secondary)
    assert channels.receivers == 513
    form = QuadraticForm.from_channels(channels, 150)
    x = exact_optimum(form, first=0)
    assert form.energy(x) == pytest.approx(channels.energy(x), rel=1e-15)  # measured 2.2e-16
    assert form.energy(x) < form.energy(np.zeros(150))
    rng = np.random.default_rng(7)
    for _ in range(5):
        assert form.energy(x + rng.normal(size=150) * 1e-2 * np.abs(x).max()) > form.energy(x)


@pytest.mark.parametrize("always_fine", [False, True])
def test_played_record_sounds_as_its_secondary_path_response(tmp_path, always_fine):
    """No contact within the run: a record played by the controller in the impact
    co-simulation, stepped coarse or through 1 us sub-steps (the active force ramped across
    each macro step), leaves no sound once the secondary paths' response to it is
    subtracted: the controller's timing, the ramp, the paths and the learning's
    verification.contact_form agree; the form gives the run's own energy for the record."""
    from orchestrator.impact.multirate import ImpactAlgorithm
    from orchestrator.study import verification

    case = scenario_from_dict({"run": {"stop_time": 0.1, "figures": False},  # the sound
                               "contact": {"drop_height": 0.1},  # dies away; touches later
                               "plate": {"control_x": CONTROL[0], "control_y": CONTROL[1],
                                         "loss_factor": 0.5},
                               "radiator": {"receiver_count": 4}})
    record = np.random.default_rng(0).normal(size=30) * 100.0  # N, from grid point 5 on
    scenario = verification.controlled_scenario(case, record, 5, tmp_path / "record.npy")
    run = paths.cosimulate(scenario, True, ImpactAlgorithm(always_fine=always_fine)).pressures
    secondary = paths.radiate(case, paths.secondary_history(case))
    form = verification.contact_form(run, secondary, record, 5)
    energy = run.quadrature_energy()
    assert energy > 0
    assert form.energy(record) == pytest.approx(energy, rel=1e-15)  # measured 2.2e-16
    assert abs(form.energy(np.zeros(record.size))) < 4e-14 * energy  # measured 1.1e-14


def _random_pressures(count: int = 30, intervals: int = 50, nodes: int = 9) -> paths.Pressures:
    rng = np.random.default_rng(4)
    return paths.Pressures(rng.normal(size=(count, intervals, nodes)), np.arange(nodes) * 1.0,
                           np.ones(nodes), rng.normal(size=(count, intervals + 1)),
                           np.ones(count), np.zeros((count, 3)), 413.0, 1.0)


def test_node_records_a_chunk_at_a_time_equal_the_whole_records():
    pressures = _random_pressures()
    count, intervals, nodes = pressures.nodes.shape
    whole = pressures.nodes[:, 3:, :].transpose(0, 2, 1).reshape(count * nodes, -1)
    chunked = paths.NodeRecords(pressures, 3)
    assert chunked.shape == whole.shape == (count * nodes, intervals - 3)
    for channels in (np.arange(0, 128), np.arange(128, 256), np.arange(256, 270), np.array([7])):
        assert np.array_equal(chunked.rows(channels), whole[channels])
    assert np.array_equal(np.asarray(chunked), whole)


def test_pressures_kept_on_file_read_by_blocks_and_pickled_by_their_file_name(tmp_path):
    held = _random_pressures()
    file = tmp_path / "record.npz"
    np.savez(file, grid=held.grid, nodes=held.nodes, offsets=held.offsets,
             weights=held.node_weights)  # as the radiator FMU writes its record
    kept = _kept(held, file)
    assert isinstance(kept.nodes, np.memmap)
    for first, last in ((0, 30), (3, 4), (29, 30), (7, 19)):
        assert np.array_equal(kept.node_block(first, last), held.nodes[first:last])
    assert np.array_equal(kept.resampled(4), held.resampled(4))
    pickled = pickle.dumps(kept)
    assert len(pickled) < held.nodes.nbytes / 10  # the file's name, not its pressures
    again = pickle.loads(pickled)
    assert again.file == file and np.array_equal(again.nodes, held.nodes)
    kept.discard()
    assert not file.exists()
    assert np.array_equal(kept.nodes[2:5], held.nodes[2:5])  # the maps open stay valid


def _kept(held: paths.Pressures, file) -> paths.Pressures:
    record = read_pressure_record(file, mapped=True)
    return dataclasses.replace(held, nodes=record["nodes"], grid=record["grid"], file=file)
