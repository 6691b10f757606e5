"""Rayleigh radiation with retarded time: physical facts a wrong implementation breaks."""

import math
from functools import cache

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from fmus.physics.impact import ImpactSetup, simulate_contact
from fmus.physics.materials import Air, Plate
from fmus.physics.plate import PlateDynamics, PlateModes, plate_modes
from fmus.physics.radiation import LEVEL_FLOOR, Radiator, level, plate_elements
from fmus.physics.receivers import Receivers, hemisphere

AIR = Air()
IMPACT = (0.4, 0.35)  # m, impact position 1 (plate centre)
MACRO = 2e-4  # s, communication step
SUB = 1e-6  # s, contact sub-step
RECORD = 1.0  # s


@pytest.fixture(scope="module")
def modes() -> PlateModes:
    return plate_modes(Plate(), 2.0 * math.pi * 2500.0)


def tuned_mode(n: int, m: int, omega: float) -> PlateModes:
    """Mode shape (n, m) of the 0.8 x 0.7 m plate as an undamped mode of angular frequency
    omega: q = cos(omega t) is then its free vibration, radiated exactly at any step."""
    one = np.ones(1)
    return PlateModes(n * one.astype(int), m * one.astype(int), omega * one, 0.0 * one,
                      omega * one, Plate().modal_mass, 0.8, 0.7)


def drive_harmonic(radiator: Radiator, omega: float, until: float, h: float) -> None:
    while radiator.time < until - 1e-12:
        t = radiator.time
        radiator.step(h, np.array([math.cos(omega * t)]), np.array([-omega * math.sin(omega * t)]))


# --------------------------------------------------------------------------- basics
def test_plate_at_rest_radiates_exactly_zero(modes):
    radiator = Radiator(modes, hemisphere(64))
    zeros = np.zeros(modes.count)
    for h in [MACRO, SUB, 37e-6, 3 * MACRO, MACRO]:
        radiator.step(h, zeros, zeros)
    assert np.all(radiator.pressure == 0.0)
    assert radiator.energy == 0.0 and radiator.power == 0.0
    assert radiator.power_level == LEVEL_FLOOR and radiator.energy_level == LEVEL_FLOOR


def kicked_plate_inputs(modes: PlateModes, steps: int, kicks: tuple[int, ...] = (2,),
                        fine: tuple[int, ...] = ()) -> list[tuple[float, np.ndarray, ...]]:
    """(h, q, v) inputs of a plate hit by 20 us pulses of 500 N at (0.3, 0.15) in the
    steps ``kicks``, fed at 0.2 ms, and at 1 us through the steps ``fine``."""
    plate = PlateDynamics(modes, [(0.3, 0.15)])
    inputs = []
    for i in range(steps):
        if i in fine:
            for _ in range(round(MACRO / SUB)):
                inputs.append((SUB, plate.q.copy(), plate.v.copy()))
                plate.step(SUB, [0.0])
            continue
        inputs.append((MACRO, plate.q.copy(), plate.v.copy()))
        if i in kicks:
            for force in [500.0] * 20 + [0.0] * 180:
                plate.step(SUB, [force])
        else:
            plate.step(MACRO, [0.0])
    return inputs


def test_energy_is_nonnegative_nondecreasing_and_additive_over_receivers(modes):
    receivers = hemisphere(96)
    halves = [Receivers(receivers.positions[s], receivers.weights[s])
              for s in (slice(0, 40), slice(40, None))]
    radiators = [Radiator(modes, r) for r in [receivers, *halves]]
    energy = []
    for h, q, v in kicked_plate_inputs(modes, 250):
        for radiator in radiators:
            radiator.step(h, q, v)
        energy.append(radiators[0].energy)
    whole, first, second = radiators
    assert whole.energy > 0.0 and np.all(np.diff(energy) >= 0.0)
    assert np.all(whole.receiver_energy >= 0.0)
    # measured 0 (bit-equal) here and below, the tolerances allowing for summation order
    assert whole.receiver_energy.sum() == pytest.approx(whole.energy, rel=1e-14)
    assert first.energy + second.energy == pytest.approx(whole.energy, rel=1e-14)
    both = np.concatenate([first.pressure, second.pressure])
    assert np.allclose(both, whole.pressure, rtol=1e-12, atol=1e-12 * np.abs(both).max())
    assert whole.power == pytest.approx(
        receivers.weights @ whole.pressure**2 / AIR.impedance, rel=1e-14)
    assert whole.power_level == pytest.approx(10.0 * math.log10(whole.power / 1e-12))
    assert whole.energy_level == pytest.approx(10.0 * math.log10(whole.energy / 1e-12))


def test_levels_floor_at_zero():
    assert level(0.0, 1e-12) == LEVEL_FLOOR
    assert level(1e-12, 1e-12) == 0.0
    assert level(1.0, 1e-12) == pytest.approx(120.0)


# ---------------------------------------------------------------------- retarded time
def test_a_pulse_arrives_after_the_travel_time_from_the_nearest_element(modes):
    """A 20 us downward push on mode (1, 1) at t_p: silence until t_p + d_min / c0
    (to within the smear of two samples), then first a rarefaction (the plate moves
    away from the receivers)."""
    mode = modes.subset(1)
    T = 5e-5
    receivers = hemisphere(513)
    top = int(np.argmax(receivers.positions[:, 2]))
    rim = int(np.argmin(receivers.positions[:, 2]))
    x, y, _ = plate_elements(0.8, 0.7, 0.02)
    elements = np.column_stack([x, y, 0.0 * x])
    picked = Receivers(receivers.positions[[top, rim]], receivers.weights[[top, rim]])
    d_min = np.linalg.norm(picked.positions[:, None] - elements[None], axis=2).min(axis=1)
    radiator = Radiator(mode, picked, sample_period=T)
    plate = PlateDynamics(mode, [IMPACT])
    t_pulse = 1.234e-3
    h = 1e-5
    times, pressures = [], []
    while radiator.time < 0.036:
        t = radiator.time
        radiator.step(h, plate.q, plate.v)
        force = 1000.0 if t_pulse <= t < t_pulse + 2e-5 else 0.0
        plate.step(h, [force])
        times.append(radiator.time)
        pressures.append(radiator.pressure.copy())
    times, pressures = np.array(times), np.array(pressures)
    arrival = t_pulse + d_min / AIR.sound_speed  # about 29.4 ms on top, 28.3 ms at the rim
    assert arrival[1] < arrival[0] - 1e-3
    for r in range(2):
        assert np.all(pressures[times < arrival[r] - 2 * T, r] == 0.0)
        after = (times > arrival[r] + T) & (times < arrival[r] + 3 * T)
        assert np.abs(pressures[after, r]).max() > 0.0
    on_top = pressures[:, 0]
    onset = (times > arrival[0] - 2 * T) & (times < arrival[0] + 1e-3)
    assert np.sum(on_top[onset]) * h < 0.0


def test_an_even_mode_radiates_off_axis_only_with_retarded_time(modes):
    """Mode (2, 1) at its own frequency (312.5 Hz) has zero net volume acceleration:
    without retarded time every far receiver hears almost nothing (only the 1/d
    spread, ~1/(k R) of the true field); with it, a dipole-like field ~ |x - 0.4 m|,
    near silent only by the plane of symmetry."""
    x, y, area = plate_elements(0.8, 0.7, 0.02)
    omega = float(modes.omega[(modes.n == 2) & (modes.m == 1)][0])
    mode = tuned_mode(2, 1, omega)
    shape = mode.shapes(x, y)[:, 0]
    assert abs(shape.sum() * area) < 1e-14 * np.abs(shape).sum() * area
    receivers = hemisphere(200)
    period = 2.0 * math.pi / omega
    rms = {}
    for retarded in (True, False):
        radiator = Radiator(mode, receivers, retarded_time=retarded)
        drive_harmonic(radiator, omega, 0.04, period / 8)
        start = radiator.exposure.copy()
        drive_harmonic(radiator, omega, 0.04 + 20 * period, period / 8)
        rms[retarded] = np.sqrt((radiator.exposure - start) / (20 * period))
    sideways = np.abs(receivers.positions[:, 0] - 0.4) / 10.0
    assert rms[True][sideways > 0.5].min() > 10.0 * rms[False].max()
    assert rms[True][sideways < 0.05].max() < 0.1 * rms[True].max()
    assert np.corrcoef(rms[True], sideways)[0, 1] > 0.98


# ------------------------------------------------------------------ radiation efficiency
WALLACE_11 = {0.5: 0.02272, 1.0: 0.08899, 3.0: 0.6427}  # a 0.8 m, b 0.7 m (Wallace 1972)


@pytest.mark.parametrize("ka", sorted(WALLACE_11))
def test_radiation_efficiency_of_mode_11_matches_wallace(ka):
    """sigma = W / (rho0 c0 S <v^2>), W from the radiator's own receiver pressures.

    For w = phi_11(x, y) cos(omega t) the normal velocity is phi_11 * omega sin(omega t);
    the mean of phi_11^2 over the plate is 1/4 and of sin^2 over time 1/2, so
    <v^2> = omega^2 / 8. k = omega / c0 and a = Lx = 0.8 m, so omega = ka c0 / a.
    R = 10 m is far field enough here (R = 30 m and 100 m change sigma by < 1e-5).
    """
    omega = ka * AIR.sound_speed / 0.8
    radiator = Radiator(tuned_mode(1, 1, omega), hemisphere(513, 10.0), AIR)
    period = 2.0 * math.pi / omega
    drive_harmonic(radiator, omega, 0.04, radiator.max_step / 2)
    energy, time = radiator.energy, radiator.time
    periods = math.ceil(0.2 / period)
    drive_harmonic(radiator, omega, time + periods * period, period / 16)
    power = (radiator.energy - energy) / (radiator.time - time)
    sigma = power / (AIR.impedance * 0.8 * 0.7 * omega**2 / 8.0)
    assert sigma == pytest.approx(WALLACE_11[ka], rel=3e-3)  # measured 9.6e-4 to 1.1e-3


# --------------------------------------------------------------- steps and state
def free_vibration_inputs(modes: PlateModes, steps: list[float]):
    """(h, q, v) of a freely vibrating plate (all 24 modes) at the start of each step."""
    rng = np.random.default_rng(7)
    q0 = rng.standard_normal(modes.count) * 1e-6
    v0 = rng.standard_normal(modes.count) * 1e-3
    lam = -modes.decay + 1j * modes.damped_omega
    amplitude = q0 - 1j * (v0 + modes.decay * q0) / modes.damped_omega
    t = 0.0
    for h in steps:
        z = amplitude * np.exp(lam * t)
        yield h, z.real, (lam * z).real
        t += h


def test_free_vibration_is_independent_of_the_step_pattern(modes):
    """Exact for free vibration: 0.2 ms steps on the grid, and 1 us, 37 us and 0.5 ms
    steps that miss it, give the same pressures and energy."""
    receivers = hemisphere(64)
    regular = Radiator(modes, receivers)
    for step in free_vibration_inputs(modes, [MACRO] * 200):
        regular.step(*step)
    mixed_steps = [MACRO] * 5 + [SUB] * 50 + [37e-6] * 30 + [5e-4] * 20 + [SUB] * 40
    mixed_steps.append(0.04 - sum(mixed_steps))
    mixed = Radiator(modes, receivers)
    for step in free_vibration_inputs(modes, mixed_steps):
        mixed.step(*step)
    assert mixed.time == pytest.approx(regular.time, abs=4e-16)  # measured 1.3e-16 s
    scale = np.abs(regular.pressure).max()
    assert scale > 0.0
    assert np.allclose(mixed.pressure, regular.pressure, rtol=0.0, atol=2e-15 * scale)  # 6.3e-16
    assert mixed.energy == pytest.approx(regular.energy, rel=1e-14)  # measured 0


def restored_runs(modes: PlateModes, receivers: Receivers, before: list, after: list
                  ) -> tuple[dict, list[list[np.ndarray]]]:
    """Steps (h, q, v) ``before``, the state saved, steps ``after``; the same again after a
    restore, and into a fresh radiator: the saved state and the outputs (pressure,
    exposure, interval pressures, energy, power, time) after every step of the three."""
    radiator = Radiator(modes, receivers)
    for step in before:
        radiator.step(*step)
    saved = radiator.get_state()

    def run(target: Radiator) -> list[np.ndarray]:
        out = []
        for step in after:
            target.step(*step)
            out.append(np.concatenate([target.pressure, target.exposure,
                                       target.interval_pressure().ravel(),
                                       [target.energy, target.power, target.time]]))
        return out

    first = run(radiator)
    radiator.set_state(saved)
    again = run(radiator)
    fresh = Radiator(modes, receivers)
    fresh.set_state(saved)
    return saved, [first, again, run(fresh)]


def test_state_restores_bit_exactly(modes):
    inputs = kicked_plate_inputs(modes, 60)
    pattern = [MACRO, SUB, 37e-6, MACRO]
    before = [(pattern[i % 4], q, v) for i, (_, q, v) in enumerate(inputs[:40])]
    after = [(pattern[i % 3], q, v) for i, (_, q, v) in enumerate(inputs[40:])]
    saved, (first, again, third) = restored_runs(modes, hemisphere(32), before, after)
    assert all(np.array_equal(a, b) and np.array_equal(a, c)
               for a, b, c in zip(first, again, third, strict=True))
    assert all(isinstance(value, np.ndarray | float | int) for value in saved.values())


@pytest.mark.parametrize("saved_after", [3, 9, 16])
def test_state_restores_bit_exactly_inside_a_forced_stretch(modes, saved_after):
    """A plate forced at every step (an active force, as in a coupled run: the radiator
    evaluates such intervals in blocks) saved at steps that fall inside a block, with
    1 us and off-grid steps among them: the run repeats bit for bit after a restore,
    into the same radiator and into a fresh one."""
    plate = PlateDynamics(modes, [(0.3, 0.15)])
    forces = np.random.default_rng(7).normal(0.0, 50.0, 230)
    heard = 150  # 0.2 ms steps past the bulk delay (139 samples): the forcing is heard
    pattern = [MACRO, MACRO, SUB, MACRO - SUB, 37e-6, MACRO - 37e-6]
    inputs = []
    for i, force in enumerate(forces):
        h = MACRO if i < heard else pattern[i % len(pattern)]
        inputs.append((h, plate.q.copy(), plate.v.copy()))
        plate.step(h, [force])
    saved, (first, again, third) = restored_runs(
        modes, hemisphere(32), inputs[:heard + saved_after], inputs[heard + saved_after:])
    assert saved["block_start"] < saved["coefficient_interval"] <= saved["block_end"]
    assert np.abs(first[-1]).max() > 0.0
    assert all(np.array_equal(a, b) and np.array_equal(a, c)
               for a, b, c in zip(first, again, third, strict=True))


def twice_kicked_inputs(modes: PlateModes, steps: int) -> list[tuple[float, np.ndarray, ...]]:
    """Pulses in steps 2 and 60 and 1 us steps through steps 180 and 181: the second
    pulse is heard (forced intervals) while the first one's sound rings (free intervals)."""
    return kicked_plate_inputs(modes, steps, kicks=(2, 60), fine=(180, 181))


def test_power_is_the_receivers_sum_at_every_step(modes):
    """``power`` (kept once computed, until the next step) equals sum_r dA_r p_r^2 /
    (rho0 c0) of the pressures read at the same step, forced or ringing, on and off the
    sample grid."""
    receivers = hemisphere(48)
    radiator = Radiator(modes, receivers)
    errors = []
    for step in twice_kicked_inputs(modes, 260):
        radiator.step(*step)
        p = radiator.pressure
        summed = float(receivers.weights @ (p * p)) / (AIR.density * AIR.sound_speed)
        errors.append(abs(radiator.power - summed) / max(summed, 1e-300))
    print(f"largest relative difference {max(errors):.2g}")
    assert max(errors) < 1e-12  # measured 0
    assert summed > 0.0


def test_outputs_are_the_same_whenever_read(modes):
    """Pressures, power, energy, exposure and receiver energies (computed when read) read
    at random steps, and after a restore, equal those of a run that reads them all after
    every step."""
    receivers = hemisphere(48)
    inputs = twice_kicked_inputs(modes, 260)

    def outputs(radiator: Radiator) -> np.ndarray:
        return np.concatenate([radiator.pressure, radiator.exposure, radiator.receiver_energy,
                               [radiator.power, radiator.energy, radiator.time]])

    every = Radiator(modes, receivers)
    rows = []
    for step in inputs:
        every.step(*step)
        rows.append(outputs(every))
    assert np.abs(rows[-1]).min() > 0.0
    read_at = set(np.random.default_rng(5).choice(len(inputs), 30, replace=False).tolist())
    radiator = Radiator(modes, receivers)
    for i, step in enumerate(inputs[:300]):
        radiator.step(*step)
        if i in read_at:
            assert np.array_equal(outputs(radiator), rows[i]), f"after step {i}"
    saved = radiator.get_state()
    for step in inputs[300:450]:
        radiator.step(*step)
    radiator.set_state(saved)
    assert np.array_equal(outputs(radiator), rows[299])
    for i, step in enumerate(inputs[300:], start=300):
        radiator.step(*step)
        if i in read_at:
            assert np.array_equal(outputs(radiator), rows[i]), f"after step {i}"
    assert np.array_equal(outputs(radiator), rows[-1])


# --------------------------------------------------------------------- validation
@pytest.mark.parametrize(("kwargs", "message"), [
    ({"element_size": 0.0}, "element_size must be a finite number > 0 m"),
    ({"element_size": math.nan}, "element_size"),
    ({"sample_period": -1e-4}, "sample_period must be a finite number > 0 s"),
    ({"sample_period": math.inf}, "sample_period"),
    ({"air": Air(density=0.0)}, "rho0 must be a finite number > 0 kg/m"),
    ({"air": Air(sound_speed=math.nan)}, "c0 must be a finite number > 0 m/s"),
    ({"start_time": math.nan}, "start_time"),
    ({"sample_period": 0.02}, "at least 2 sample periods"),
])
def test_parameters_are_validated(modes, kwargs, message):
    with pytest.raises(ValueError, match=message):
        Radiator(modes.subset(2), hemisphere(4), **kwargs)


def test_receivers_and_inputs_are_validated(modes):
    with pytest.raises(ValueError, match="z >= 0"):
        Radiator(modes, Receivers([[0.4, 0.35, -10.0]], [1.0]))
    with pytest.raises(ValueError, match="Receivers"):
        Radiator(modes, np.zeros((4, 3)))
    radiator = Radiator(modes, hemisphere(4))
    zeros = np.zeros(modes.count)
    with pytest.raises(ValueError, match="q must be 24 finite"):
        radiator.step(MACRO, zeros[:3], zeros)
    with pytest.raises(ValueError, match="v must be 24 finite"):
        radiator.step(MACRO, zeros, zeros + math.nan)
    with pytest.raises(ValueError, match="step size h must be a finite number > 0 s"):
        radiator.step(0.0, zeros, zeros)
    with pytest.raises(ValueError, match="max_step"):
        radiator.step(radiator.max_step + 2 * MACRO, zeros, zeros)
    radiator.step(radiator.max_step, zeros, zeros)  # the longest step is fine


# ------------------------------------------------------ impact energy: 0.2 ms vs fine
@cache
def contact_force_history() -> tuple[np.ndarray, np.ndarray]:
    """Contact force (N, downward) at the impact point on a 1 us grid covering the contact.

    The monolithic reference's centre impact (Hertz + viscous, c = 12 N s/m, plate modes
    up to 500 kHz; peak ~1710 N, ~461 us), its first touch placed 73.3 us into a 0.2 ms
    step. Zero before the first and after the last sample.
    """
    start = 5 * MACRO + 73.3e-6
    contact = simulate_contact(ImpactSetup(), 1e-3)
    last = int(np.flatnonzero(contact.force > 0.0)[-1]) + 1  # the first zero after separation
    times = np.arange(math.floor(start / SUB), math.ceil((start + contact.time[last]) / SUB)
                      + 1) * SUB
    return times, np.interp(times - start, contact.time[:last + 1], contact.force[:last + 1],
                            left=0.0, right=0.0)


def plate_run(modes: PlateModes, duration: float, fine_until: float = 0.0):
    """Step the plate in 0.2 ms macro steps, at 1 us inside those that meet the contact
    or start before ``fine_until``. Returns q, v, q'' at the macro points (n + 1, K),
    q'' at every 1 us point before fine_until (from t = 1 us), and (h, q, v) at the
    start of every plate step (the inputs of a radiator stepped with the plate)."""
    times, forces = contact_force_history()
    plate = PlateDynamics(modes, [IMPACT])
    steps = round(duration / MACRO)
    q, v, a = (np.zeros((steps + 1, modes.count)) for _ in range(3))
    fine, every_step = [], []
    for i in range(steps):
        t0 = i * MACRO
        if t0 < fine_until or (t0 < times[-1] and t0 + MACRO > times[0]):
            for j in range(1, round(MACRO / SUB) + 1):
                every_step.append((SUB, plate.q, plate.v))
                plate.step(SUB, [np.interp(t0 + j * SUB, times, forces, left=0.0, right=0.0)])
                if t0 < fine_until:
                    fine.append(plate.modal_acceleration())
        else:
            every_step.append((MACRO, plate.q, plate.v))
            plate.step(MACRO, [0.0])
        q[i + 1], v[i + 1], a[i + 1] = plate.q, plate.v, plate.modal_acceleration()
    return q, v, a, np.array(fine), every_step


def delay_kernel(tau: np.ndarray, weight: np.ndarray, dt: float, hold: bool):
    """Bulk delay B and kernel L (K, R, J) of p_r[n] = sum_kj L[k, r, j] a_k[n - B - j]:
    fractional delays by linear interpolation, or held at the nearest sample."""
    samples = tau / dt
    whole = np.floor(samples)
    frac = samples - whole
    bulk = int(whole.min())
    j = (whole - bulk).astype(int)
    parts = [(np.where(frac < 0.5, j, j + 1), np.ones_like(frac))] if hold else \
        [(j, 1.0 - frac), (j + 1, frac)]
    count_r, count_j = tau.shape[0], int(j.max()) + 2
    rows = np.broadcast_to(np.arange(count_r)[:, None], tau.shape)
    kernel = np.zeros((weight.shape[2], count_r, count_j))
    for k in range(weight.shape[2]):
        for bins, fraction in parts:
            kernel[k] += np.bincount((rows * count_j + bins).ravel(),
                                     (weight[:, :, k] * fraction).ravel(),
                                     count_r * count_j).reshape(count_r, count_j)
    return bulk, kernel


def delayed_sum(kernel: np.ndarray, bulk: int, acc: np.ndarray, n0: int, n1: int):
    """p (R, n1 - n0) at samples n0..n1-1 from acceleration samples acc (M, K), zero outside."""
    count_k, count_r, count_j = kernel.shape
    width = n1 - n0
    p = np.zeros((count_r, width))
    for k in range(count_k):
        padded = np.concatenate([np.zeros(count_j), acc[:, k], np.zeros(max(0, n1 - len(acc)))])
        windows = sliding_window_view(padded, width)
        p += kernel[k] @ windows[count_j + n0 - bulk - np.arange(count_j)]
    return p


@pytest.fixture(scope="module")
def impact(modes):
    """Energies (J) over 1 s of a centre impact: the radiator at 0.2 ms, naive 0.2 ms
    sampling, and a fine reference: the Rayleigh sum with 5 us acceleration samples
    (exact plate at 1 us) while the contact is heard, the exact free-decay tail after."""
    receivers = hemisphere()
    q, v, a, _, every_step = plate_run(modes, RECORD)
    radiator = Radiator(modes, receivers, AIR)
    for i in range(round(RECORD / MACRO)):
        radiator.step(MACRO, q[i], v[i])
    # stepped with the plate (1 us during the contact), on a sample grid 53.7 us off
    offset = Radiator(modes, receivers, AIR, start_time=-53.7e-6)
    offset.step(53.7e-6, q[0], v[0])
    for step in every_step:
        offset.step(*step)

    x, y, area = plate_elements(modes.length_x, modes.length_y, 0.02)
    elements = np.column_stack([x, y, 0.0 * x])
    distance = np.linalg.norm(receivers.positions[:, None] - elements[None], axis=2)
    tau = distance / AIR.sound_speed
    weight = (-AIR.density / (2 * math.pi) * area / distance)[:, :, None] * modes.shapes(x, y)

    dt, fine_until = 5e-6, 6e-3
    _, _, _, fine, _ = plate_run(modes, fine_until, fine_until)
    acc = np.vstack([np.zeros((1, modes.count)), fine[round(dt / SUB) - 1::round(dt / SUB)]])
    heard_until = contact_force_history()[0][-1] + tau.max()  # later on, all free decay
    n_join = math.ceil(heard_until / dt) + 1
    assert n_join * dt < fine_until + tau.min()
    bulk, kernel = delay_kernel(tau, weight, dt, hold=False)
    p = delayed_sum(kernel, bulk, acc, bulk, n_join + 1)
    window = np.sum(p[:, :-1] ** 2 + p[:, 1:] ** 2, axis=1) * dt / 2

    lam = -modes.decay + 1j * modes.damped_omega
    i_free = round(fine_until / MACRO)
    z = lam**2 * (q[i_free] - 1j * (v[i_free] + modes.decay * q[i_free]) / modes.damped_omega)
    t_join = n_join * dt
    tail_p = np.zeros((receivers.count, modes.count), dtype=complex)
    for r in range(0, receivers.count, 64):  # p_r(t) = Re sum_k tail_p e^{lam (t - t_join)}
        s = slice(r, r + 64)
        tail_p[s] = np.einsum("rik,rik->rk", weight[s], np.exp(lam * (t_join - fine_until
                                                                  - tau[s, :, None])))
    tail_p *= z
    span = RECORD - t_join
    mu = (lam[:, None] + lam[None, :], lam[:, None] + lam.conj()[None, :])
    tail = 0.5 * (np.einsum("rk,kl,rl->r", tail_p, np.expm1(mu[0] * span) / mu[0], tail_p)
                  + np.einsum("rk,kl,rl->r", tail_p, np.expm1(mu[1] * span) / mu[1],
                              tail_p.conj())).real
    join_error = np.abs(tail_p.real.sum(axis=1) - p[:, -1]).max() / np.abs(p).max()
    reference = receivers.weights @ (window + tail) / AIR.impedance

    naive = {}
    for hold in (False, True):
        bulk, kernel = delay_kernel(tau, weight, MACRO, hold)
        p = delayed_sum(kernel, bulk, a, bulk, round(RECORD / MACRO))
        naive[hold] = receivers.weights @ np.sum(p**2, axis=1) * MACRO / AIR.impedance
    assert offset.time == pytest.approx(RECORD, abs=1e-12)
    return {"radiator": radiator.energy, "offset": offset.energy,
            "reference": reference, "join_error": join_error,
            "linear": naive[False], "held": naive[True]}


def decibels(energy: float, reference: float) -> float:
    return 10.0 * math.log10(energy / reference)


def test_impact_energy_at_0p2_ms_matches_the_fine_time_base(impact):
    assert impact["join_error"] < 5e-4  # the reference's window and tail agree: 1.7e-4
    # measured +0.035 dB (issue 2's acceptance bound: 0.5 dB)
    assert abs(decibels(impact["radiator"], impact["reference"])) < 0.1


def test_impact_energy_with_1us_steps_off_the_sample_grid(impact):
    assert abs(decibels(impact["offset"], impact["reference"])) < 0.1  # measured +0.037


def test_naive_sampling_at_0p2_ms_is_worse(impact):
    """Delays on the 0.2 ms grid of accelerations sampled at 0.2 ms: linear interpolation
    loses 0.67 dB, the nearest sample 0.29 dB (measured with the contact solver's force)."""
    error = abs(decibels(impact["radiator"], impact["reference"]))
    linear = decibels(impact["linear"], impact["reference"])
    held = decibels(impact["held"], impact["reference"])
    assert linear < -0.3  # linear interpolation of fractional delays under-radiates
    assert abs(linear) > 5 * error and abs(held) > 5 * error

