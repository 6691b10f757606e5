"""The LmsController FMU through fmpy: timing of its force, path identification, the LMS
against the offline thesis-form iteration, bad input, FMU state.

The linear test system: a ModalPlate with only its 24 acoustic modes and a loss factor
of 1 (responses die out within a few ms), an AcousticRadiator with 6 receivers on a 2 m
hemisphere (bulk delay about 4 ms), and LmsController instances, stepped at 0.2 ms by
the Jacobi FixedStepAlgorithm. A playback controller on the plate's contact_force is
the prescribed primary force (the impact replaced by a given force).
"""

from __future__ import annotations

import math
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmus.control.lms import periodic_lms
from fmus.control.pathfile import PLATE_KEYS, PathModel
from fmus.control.quadratic import Channels
from fmus.modal_plate import ACOUSTIC_MODE_SLOTS
from fmus.physics.materials import Plate
from orchestrator.cosim.algorithms import FixedStepAlgorithm, SystemInstance
from orchestrator.cosim.errors import SimulationError
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.cosim.slave import Slave
from orchestrator.cosim.ssp import Component, Connection, System
from tests.fmus.test_self_contained import carried_code

MODEL = "LmsController"
T = 2e-4  # s, the sample period and communication step
RECEIVERS = 6
RADIUS = 2.0  # m
RHO0, C0 = 1.2, 340.0  # the radiator's default air
LOSS = 1.0
PLATE = {**{k: float(getattr(Plate(), k)) for k in PLATE_KEYS}, "loss_factor": LOSS}
SYSTEM = {"loss_factor": LOSS, "receiver_radius": RADIUS}  # the controller's system parameters
PRESSURES = [f"pressure[{r}]" for r in range(1, RECEIVERS + 1)]


# -- helpers ------------------------------------------------------------------------------

def controller(open_slave, strings: dict[str, str] | None = None, initialize: bool = True,
               **parameters) -> Slave:
    slave = open_slave(MODEL, initialize=False, **parameters, **(strings or {}))
    if initialize:
        slave.initialize(0.0)
    return slave


def path_model(pressure: np.ndarray, receivers: np.ndarray, receiver_count: int = RECEIVERS,
               radius: float = RADIUS, plate: dict[str, float] | None = None,
               control_point: tuple[float, float] = (0.6, 0.2)) -> PathModel:
    """The PathModel of pressures p (R, M) recorded at grid points 0..M-1 after a unit hat
    force centred at grid point 1 (the record [0, 1, 0, ...] played from t = 0): the
    path is h(m) = p(m + 1), the weights dA_r T / (rho0 c0) with dA_r = 2 pi R^2 /
    receiver_count (the radiator's equal-area hemisphere)."""
    weights = np.full(len(receivers), 2.0 * math.pi * radius**2 / receiver_count * T / (RHO0 * C0))
    return PathModel(np.array(pressure[:, 1:], dtype=float), np.asarray(receivers), weights, T,
                     control_point, dict(plate or PLATE), radius, C0)


def linear_system(fmu, controllers: dict[str, tuple[str, dict]], listeners=()) -> System:
    """Plate + radiator + controllers; ``controllers`` name -> (plate input it drives, its
    parameters); ``listeners`` the controllers that get the receivers' pressures."""
    components = [
        Component("plate", fmu("ModalPlate"), {"mode_frequency_limit": 2500.0,
                                               "loss_factor": LOSS}),
        Component("radiator", fmu("AcousticRadiator"), {"loss_factor": LOSS,
                                                        "receiver_count": RECEIVERS,
                                                        "receiver_radius": RADIUS}),
    ]
    connections = [Connection("plate", f"{name}[{k}]", "radiator", f"{name}[{k}]")
                   for name in ("modal_displacement", "modal_velocity")
                   for k in range(1, ACOUSTIC_MODE_SLOTS + 1)]
    for name, (drives, parameters) in controllers.items():
        components.append(Component(name, fmu(MODEL), {**SYSTEM, **parameters}))
        connections.append(Connection(name, "active_force", "plate", drives))
    for name in listeners:
        connections += [Connection("radiator", p, name, p) for p in PRESSURES]
    return System("lms", components, connections, base_step_size=T)


def run(system: System, steps: int, observed: list[str],
        strings: dict[str, dict[str, str]] | None = None) -> MemoryObserver:
    """Run ``steps`` steps of T; the observer samples every communication point 0..steps."""
    instance = SystemInstance(system)
    try:
        for name, values in (strings or {}).items():
            instance.slaves[name].set_values(values)
    except BaseException:
        instance.close()
        raise
    observer = MemoryObserver(observed)
    FixedStepAlgorithm(T).run(instance, steps * T, [observer])
    assert observer.time.size == steps + 1
    return observer


def hat_record(length: int, at: int = 1, value: float = 1.0) -> np.ndarray:
    record = np.zeros(length)
    record[at] = value
    return record


def played_records(output: np.ndarray, length: int, periods: int) -> np.ndarray:
    """Records (periods, N) from the active_force output read at grid points 0, 1, ...:
    the output read at t is the sample of t + T; the force at t0 is 0."""
    force = np.concatenate([[0.0], output])  # force at grid point m
    return force[:periods * length].reshape(periods, length)


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# -- the FMU --------------------------------------------------------------------------------

def test_fmu_carries_the_control_library(fmu):
    with zipfile.ZipFile(fmu(MODEL)) as archive:
        package, files = carried_code(archive)
    for module in ("lms.py", "pathfile.py", "quadratic.py", "__init__.py"):
        assert f"{package}/control/{module}" in files


def test_string_parameters_through_slave_set_and_get(open_slave):
    slave = controller(open_slave, initialize=False)
    slave.set("record_file", "x.npy")
    assert slave.get("record_file") == "x.npy"
    assert slave._fmu.getString([slave.variable("record_file").valueReference]) == [b"x.npy"]


# -- 1. playback ----------------------------------------------------------------------------

def test_playback_gives_the_plate_the_record_at_its_grid_times(fmu, tmp_path, monkeypatch):
    n, periods, offset, first = 8, 3, 2, 3
    record = np.random.default_rng(1).normal(size=n) * 10.0  # nonzero before first_sample
    monkeypatch.chdir(tmp_path)
    np.save("record.npy", record)  # a relative name: resolved against the working directory
    system = linear_system(fmu, {"ctrl": ("active_force", {
        "period": n * T, "periods": periods, "record_start": offset * T,
        "first_sample": first})})
    steps = 40
    obs = run(system, steps, ["plate.active_force", "ctrl.active_force", "ctrl.period_index",
                              "plate.control_displacement"],
              {"ctrl": {"record_file": "record.npy"}})
    grid = np.arange(steps + 2)
    k, i = np.divmod(grid - offset, n)
    expected = np.where((grid >= offset) & (k < periods) & (i >= first), record[i], 0.0)
    np.testing.assert_array_equal(obs["plate.active_force"], expected[:-1])
    np.testing.assert_array_equal(obs["ctrl.active_force"], expected[1:])
    np.testing.assert_array_equal(obs["ctrl.period_index"],
                                  np.where(grid[1:] >= offset, k[1:], -1))
    assert np.all(obs["ctrl.active_force"][offset + periods * n:] == 0.0)
    assert np.any(obs["plate.control_displacement"] != 0.0)


def test_an_impact_seen_at_a_records_last_sample_starts_the_next(open_slave, tmp_path):
    """Periodic drops whose impact comes a little early land on the last sample of the
    record: that impact starts the next period, it is not lost in the one ending."""
    n = 6
    record = np.array([0.0, 0.0, 3.0, 4.0, 5.0, 6.0])
    np.save(tmp_path / "r.npy", record)
    slave = controller(open_slave, {"record_file": str(tmp_path / "r.npy")},
                       period=n * T, align_to_impact=True, first_sample=2)
    impacts = {0: 1, n - 1: 2, 2 * n - 2: 3}  # each a sample early: at the last sample
    count, out = 0, [slave.get("active_force")]
    for step in range(3 * n):
        count = impacts.get(step, count)
        slave.set("impact_count", count)
        slave.do_step(step * T, T)
        out.append(slave.get("active_force"))
    force = np.zeros(3 * n + 2)
    for start in impacts:
        force[start + 2:start + n] = record[2:]
    np.testing.assert_array_equal(out, force[1:3 * n + 2])


def test_impact_aligned_playback_starts_at_the_impact_seen(open_slave, tmp_path):
    n = 6
    record = np.array([0.0, 0.0, 3.0, 4.0, 5.0, 6.0])
    np.save(tmp_path / "r.npy", record)
    slave = controller(open_slave, {"record_file": str(tmp_path / "r.npy")},
                       period=n * T, align_to_impact=True, first_sample=2)
    impacts = {4: 1, 7: 2, 15: 3}  # the second comes while the record plays: its period's
    count, starts, out, index = 0, [], [slave.get("active_force")], [slave.get("period_index")]
    for step in range(30):
        count = impacts.get(step, count)
        slave.set("impact_count", count)
        if step in (4, 15):
            starts.append(step)
        slave.do_step(step * T, T)
        out.append(slave.get("active_force"))
        index.append(slave.get("period_index"))
    force = np.zeros(33)
    for s in starts:
        force[s + 2:s + n] = record[2:]
    np.testing.assert_array_equal(out, force[1:32])  # the output read at t_m: force at m + 1
    assert index[:5] == [-1] * 5 and index[5:16] == [0] * 11 and index[16:] == [1] * 15


# -- 2. the secondary path by co-simulation -------------------------------------------------

HORIZON = 2000  # samples: 0.4 s, five periods of the LMS test


@pytest.fixture(scope="module")
def identified(fmu, tmp_path_factory) -> tuple[PathModel, Path]:
    """The path from the control point to the receivers over HORIZON samples, and its file."""
    folder = tmp_path_factory.mktemp("paths")
    np.save(folder / "hat.npy", hat_record(HORIZON))
    system = linear_system(fmu, {"ctrl": ("active_force", {"period": HORIZON * T,
                                                           "periods": 1})})
    obs = run(system, HORIZON, [f"radiator.{p}" for p in PRESSURES],
              {"ctrl": {"record_file": str(folder / "hat.npy")}})
    model = path_model(obs.values.T, np.arange(1, RECEIVERS + 1))
    return model, model.save(folder / "path.npz")


def test_identified_path_is_causal_and_time_invariant(fmu, identified, tmp_path):
    model, file = identified
    h = model.path
    assert h.shape == (RECEIVERS, HORIZON)
    delay = (RADIUS - 0.5 * math.hypot(0.8, 0.7)) / C0 / T  # samples, to the nearest receiver
    assert np.all(h[:, :int(delay) - 1] == 0.0) and np.all(np.any(h != 0.0, axis=1))
    assert np.max(np.abs(h[:, -200:])) < 1e-12 * np.max(np.abs(h))  # died out: loss factor 1
    # A hat of 2.5 N at grid point 3, played by a controller that reads the path file:
    # the pressures are 2.5 h(n - 3), and its period energy is the weighted sum of their
    # squares over the period.
    n = 300
    np.save(tmp_path / "hat3.npy", hat_record(n, at=3, value=2.5))
    system = linear_system(fmu, {"ctrl": ("active_force", {"period": n * T, "periods": 1})},
                           listeners=["ctrl"])
    obs = run(system, n, [f"radiator.{p}" for p in PRESSURES] + ["ctrl.period_energy"],
              {"ctrl": {"record_file": str(tmp_path / "hat3.npy"), "path_file": str(file)}})
    p = obs.values[:, :RECEIVERS].T
    shifted = np.zeros_like(p)
    shifted[:, 3:] = 2.5 * h[:, :n + 1 - 3]
    assert relative(p, shifted) < 3e-14  # measured 8.6e-15
    energy = obs["ctrl.period_energy"]
    assert np.all(energy[:n] == 0.0)
    assert energy[n] == pytest.approx(float(model.weights @ np.sum(p[:, :n] ** 2, axis=1)),
                                      rel=2e-15)  # measured 4.4e-16
    assert PathModel.load(file).mismatches(T, (0.6, 0.2), PLATE, RADIUS, C0) == []


# -- 3. the controller's LMS against the offline thesis-form LMS -----------------------------

N = 400  # samples a period: 0.08 s
UPDATES = 4


def primary_record() -> np.ndarray:
    """A smooth 1 ms pulse of 300 N peak at the impact point, in each period."""
    record = np.zeros(N)
    record[1:6] = 300.0 * np.sin(np.pi * np.arange(1, 6) / 6.0) ** 2
    return record


def test_adapting_controller_matches_the_offline_periodic_lms(fmu, identified, tmp_path):
    model, file = identified
    np.save(tmp_path / "primary.npy", primary_record())
    primary = {"record_file": str(tmp_path / "primary.npy")}
    # The receivers' response to ONE period of the primary force, over the whole horizon.
    once = linear_system(fmu, {"primary": ("contact_force", {"period": N * T, "periods": 1})})
    d = run(once, HORIZON, [f"radiator.{p}" for p in PRESSURES], {"primary": primary})
    d = d.values[:HORIZON].T
    # The periodic primary force and the adapting controller.
    system = linear_system(fmu, {
        "primary": ("contact_force", {"period": N * T}),
        "ctrl": ("active_force", {"period": N * T, "mode": 1, "periods": UPDATES,
                                  "step_fraction": 0.5, "first_sample": 1}),
    }, listeners=["ctrl"])
    obs = run(system, HORIZON, ["ctrl.active_force", "ctrl.iteration", "ctrl.period_energy",
                                "ctrl.period_index"],
              {"primary": primary, "ctrl": {"path_file": str(file)}})
    played = played_records(obs["ctrl.active_force"], N, UPDATES + 1)
    channels = Channels(d, model.path, model.weights, np.arange(RECEIVERS))
    ends = np.arange(1, UPDATES + 2) * N  # communication points just after each period
    for explicit in (True, False):
        offline = periodic_lms(channels, N, UPDATES, 0.5, first=1, explicit=explicit)
        records = relative(played, offline.records)
        per_period = [relative(played[k], offline.records[k]) for k in range(1, UPDATES + 1)]
        energy = relative(obs["ctrl.period_energy"][ends], offline.energy)
        print(f"\nexplicit={explicit}: records max rel diff {records:.3e} (per period "
              f"{', '.join(f'{x:.1e}' for x in per_period)}), period energies {energy:.3e}")
        assert records < 3e-13 and energy < 3e-13  # measured 1.0e-13, 8.6e-14
    assert np.all(played[0] == 0.0) and np.all(played[1:, 0] == 0.0)
    assert np.all(np.diff(offline.energy) < 0.0)  # the LMS does reduce the sound
    assert relative(played[UPDATES], played[1]) > 0.1  # and the records move
    np.testing.assert_array_equal(obs["ctrl.iteration"][ends], np.arange(1, UPDATES + 2)
                                  .clip(max=UPDATES))
    np.testing.assert_array_equal(obs["ctrl.period_index"][[0, N - 2, N - 1, 2 * N - 1]],
                                  [0, 0, 1, 2])


# -- 4. bad input ---------------------------------------------------------------------------

def synthetic_path(folder: Path, **changes) -> Path:
    """A small path file (2 receivers, 7 samples) of the controller's system, with changes
    (``plate`` entries, or PathModel fields)."""
    rng = np.random.default_rng(7)
    plate = {**PLATE, **{k: v for k, v in changes.items() if k in PLATE_KEYS}}
    fields = {"path": rng.normal(size=(2, 7)), "receivers": np.array([1, 2]),
              "weights": np.array([1.0, 2.0]), "sample_period": T,
              "control_point": (0.6, 0.2), "plate": plate, "receiver_radius": RADIUS,
              "sound_speed": C0}
    fields.update({k: v for k, v in changes.items() if k not in PLATE_KEYS})
    return PathModel(**fields).save(folder / "path.npz")


def corrupted_path(folder: Path) -> Path:
    file = synthetic_path(folder)
    with np.load(file) as data:
        content = dict(data)
    content["path"] = content["path"][0]  # 1-D
    np.savez(file, **content)
    return file


BAD = {
    "adapt without a path file": ({"mode": 1}, {}, ["path_file", "adapt"]),
    "missing path file": ({"mode": 1}, {"path_file": "nowhere.npz"}, ["path_file",
                                                                       "nowhere.npz",
                                                                       "no such file"]),
    "path file of another plate": ({"mode": 1}, {"path_file": "other"}, [
        "path_file", "loss_factor = 0.05 in the path file, 1.0 in this system"]),
    "path file of another sample period": ({}, {"path_file": "slow"}, [
        "sample_period = 0.0004 in the path file, 0.0002 in this system"]),
    "corrupted path file": ({"mode": 1}, {"path_file": "corrupted"}, ["path_file",
                                                                      "path has shape (7,)"]),
    "receivers beyond the inputs": ({}, {"path_file": "far"}, ["receivers [600]", "513"]),
    "step_fraction 1.5": ({"mode": 1, "step_fraction": 1.5}, {"path_file": "good"},
                          ["step_fraction = 1.5", "(0, 1)"]),
    "record of the wrong length": ({}, {"record_file": "short"}, [
        "record_file", "shape (9,)", "(10,)"]),
    "period not a multiple of sample_period": ({"period": 10.5 * T}, {}, [
        "period = 0.0021", "sample_period"]),
    "first_sample 1 aligned to impacts": ({"align_to_impact": True}, {}, ["first_sample",
                                                                          ">= 2"]),
    "mode 2": ({"mode": 2}, {}, ["mode = 2", "0 (playback) or 1 (adapt)"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_an_fmi2error_at_initialisation_naming_it(open_slave, tmp_path, case):
    parameters, strings, fragments = BAD[case]
    files = {
        "good": lambda: synthetic_path(tmp_path),
        "other": lambda: synthetic_path(tmp_path, loss_factor=0.05),
        "slow": lambda: synthetic_path(tmp_path, sample_period=2 * T),
        "corrupted": lambda: corrupted_path(tmp_path),
        "far": lambda: synthetic_path(tmp_path, receivers=np.array([1, 600])),
        "short": lambda: np.save(tmp_path / "short.npy", np.ones(9)) or tmp_path / "short.npy",
    }
    strings = {k: str(files[v]()) if v in files else v for k, v in strings.items()}
    slave = controller(open_slave, strings, initialize=False,
                       **{"period": 10 * T, **SYSTEM, **parameters})
    with pytest.raises(SimulationError) as info:
        slave.initialize(0.0)
    assert info.value.status == 3  # fmi2Error, not fmi2Fatal
    for fragment in fragments:
        assert fragment in str(info.value)


def test_a_step_of_another_length_is_an_fmi2error(open_slave):
    slave = controller(open_slave, period=10 * T)
    slave.do_step(0.0, T)
    with pytest.raises(SimulationError) as info:
        slave.do_step(T, 0.5 * T)
    assert info.value.status == 3 and "sample_period" in str(info.value)
    with pytest.raises(SimulationError):  # latched: the failed controller steps no more
        slave.do_step(T, T)


def test_the_step_fraction_is_tunable_between_updates(open_slave, tmp_path):
    """Two adapting controllers hear the same pressures (open loop, so both see the same
    errors and gradients); one has its step_fraction cut from 0.5 to 0.125 after the
    first update: its second update moves the record a quarter as far. A value outside
    (0, 1) is refused then, as a fixed parameter is."""
    path = str(synthetic_path(tmp_path))
    slaves = [controller(open_slave, {"path_file": path}, name=name, **SYSTEM, period=10 * T,
                         mode=1) for name in ("kept", "cut")]
    outputs = np.zeros((2, 40))
    for n in range(40):
        if n == 10:
            slaves[1].set("step_fraction", 0.125)
        for row, slave in enumerate(slaves):
            slave.set_values({"pressure[1]": math.sin(0.3 * n), "pressure[2]": math.cos(0.2 * n)})
            slave.do_step(n * T, T)
            outputs[row, n] = slave.get("active_force")  # the sample of grid point n + 2
    first, second = slice(9, 18), slice(19, 28)  # samples 1 to 9 of records 1 and 2
    kept, cut = outputs
    np.testing.assert_array_equal(cut[first], kept[first])
    assert np.any(kept[second] != kept[first])
    np.testing.assert_allclose(cut[second] - cut[first], 0.25 * (kept[second] - kept[first]),
                               rtol=1e-12, atol=1e-15 * np.abs(kept).max())
    for slave, name, value, words in (
            (slaves[0], "step_fraction", 1.5, "step_fraction = 1.5 is outside the allowed "
                                              "range (0, 1)"),
            (slaves[1], "period", 20 * T, "parameter period is fixed")):  # a set that fails
        with pytest.raises(SimulationError, match=re.escape(words)):  # ends the slave
            slave.set(name, value)


# -- 5. FMU state ---------------------------------------------------------------------------

def drive(slave: Slave, steps: range, impacts: dict[int, int], offset: float = 0.0):
    """Step a controller over ``steps`` with synthetic pressures that depend on its force
    (a closed loop); its outputs after every step."""
    p, out = slave.handle(["pressure[1]", "pressure[2]"]), slave.handle(
        ["active_force", "period_energy"])
    counters = slave.handle(["iteration", "period_index"])
    rows = []
    count = max([c for n, c in impacts.items() if n < steps.start], default=0)
    for n in steps:
        force = out.get()[0]
        p.set([math.sin(0.3 * n) + 0.5 * force + offset, math.cos(0.2 * n) - 0.3 * force])
        count = impacts.get(n, count)
        slave.set("impact_count", count)
        slave.do_step(n * T, T)
        rows.append([*out.get(), *counters.get()])
    return np.array(rows)


@pytest.mark.parametrize("aligned", [False, True])
@pytest.mark.parametrize("save_at", [15, 21, 23])  # aligned: mid-period, a period's last
# point (its update comes next), between records (waiting for the next impact)
def test_state_restore_gives_bit_identical_outputs(open_slave, tmp_path, aligned, save_at):
    record = np.random.default_rng(3).normal(size=10)
    np.save(tmp_path / "r.npy", record)
    slave = controller(open_slave, {"path_file": str(synthetic_path(tmp_path)),
                                    "record_file": str(tmp_path / "r.npy")},
                       **SYSTEM, period=10 * T, mode=1, align_to_impact=aligned,
                       first_sample=2 if aligned else 1)
    impacts = {2: 1, 12: 2, 17: 3, 25: 4, 40: 5} if aligned else {}  # 17: a rebound
    drive(slave, range(save_at), impacts)
    state = slave.get_state()
    first = drive(slave, range(save_at, 50), impacts)
    slave.set_state(state)
    other = drive(slave, range(save_at, 50), {}, offset=1.0)  # another history in between
    slave.set_state(state)
    second = drive(slave, range(save_at, 50), impacts)
    slave.free_state(state)
    assert first[-1, 2] > first[0, 2]  # updates were made after the save
    assert np.any(other != first)
    np.testing.assert_array_equal(first, second)


def test_adapt_holds_its_record_after_periods_updates(open_slave, tmp_path):
    slave = controller(open_slave, {"path_file": str(synthetic_path(tmp_path))}, **SYSTEM,
                       period=10 * T, mode=1, periods=2)
    rows = drive(slave, range(60), {})
    iteration = rows[:, 2]
    np.testing.assert_array_equal(iteration[[8, 9, 19, 29, 59]], [0, 1, 2, 2, 2])
    force = rows[:, 0]  # after do_step at n: the sample of grid point n + 2
    assert np.any(force[28:38] != 0.0)
    np.testing.assert_array_equal(force[28:38], force[38:48])  # held, period after period
    assert np.any(force[8:18] != force[18:28])  # while it adapted
