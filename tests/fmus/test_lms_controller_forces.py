"""The LmsController FMU with two forces, through fmpy, on the linear test system of
tests/fmus/test_lms_controller.py (the plate with two control points): playback of an
(A, N) record, the paths of both points, and the multichannel LMS against the offline
periodic LMS of fmus/control/lms.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fmus.control.lms import periodic_lms
from fmus.control.pathfile import PathModel
from fmus.control.quadratic import Channels
from fmus.modal_plate import ACOUSTIC_MODE_SLOTS, ACTIVE_FORCES
from orchestrator.cosim.errors import SimulationError
from orchestrator.cosim.ssp import Component, Connection, System
from tests.fmus.test_lms_controller import (
    LOSS,
    MODEL,
    PRESSURES,
    RADIUS,
    RECEIVERS,
    SYSTEM,
    T,
    controller,
    hat_record,
    path_model,
    played_records,
    primary_record,
    relative,
    run,
    synthetic_path,
)

POINTS = {"control_x": 0.6, "control_y": 0.2, "control_x_2": 0.3, "control_y_2": 0.15}
TWO = {"control_count": 2, **POINTS}
HORIZON = 2000  # samples: 0.4 s
N = 400  # samples a period
UPDATES = 4


def two_force_system(fmu, controllers: dict[str, tuple[tuple[str, ...], dict]],
                     listeners=()) -> System:
    """Plate (two control points) + radiator + controllers; ``controllers`` name -> (the
    plate inputs its active_force, active_force_2, ... drive, its parameters)."""
    components = [
        Component("plate", fmu("ModalPlate"), {"mode_frequency_limit": 2500.0,
                                               "loss_factor": LOSS, **TWO}),
        Component("radiator", fmu("AcousticRadiator"), {"loss_factor": LOSS,
                                                        "receiver_count": RECEIVERS,
                                                        "receiver_radius": RADIUS}),
    ]
    connections = [Connection("plate", f"{name}[{k}]", "radiator", f"{name}[{k}]")
                   for name in ("modal_displacement", "modal_velocity")
                   for k in range(1, ACOUSTIC_MODE_SLOTS + 1)]
    for name, (drives, parameters) in controllers.items():
        components.append(Component(name, fmu(MODEL), {**SYSTEM, **parameters}))
        connections += [Connection(name, force, "plate", into)
                        for force, into in zip(ACTIVE_FORCES, drives, strict=False)]
    for name in listeners:
        connections += [Connection("radiator", p, name, p) for p in PRESSURES]
    return System("lms", components, connections, base_step_size=T)


@pytest.fixture(scope="module")
def identified(fmu, tmp_path_factory) -> tuple[PathModel, Path]:
    """The paths (R, 2, HORIZON) from both control points, each by a hat played there."""
    folder = tmp_path_factory.mktemp("paths")
    grids = []
    for k in (1, 2):
        np.save(folder / "hat.npy", hat_record(HORIZON))
        system = two_force_system(fmu, {"ctrl": ((ACTIVE_FORCES[k - 1],),
                                                 {"period": HORIZON * T, "periods": 1})})
        obs = run(system, HORIZON, [f"radiator.{p}" for p in PRESSURES],
                  {"ctrl": {"record_file": str(folder / "hat.npy")}})
        grids.append(obs.values.T)
    one = path_model(grids[0], np.arange(1, RECEIVERS + 1))
    model = PathModel(np.stack([path_model(g, one.receivers).path for g in grids], axis=1),
                      one.receivers, one.weights, T, ((0.6, 0.2), (0.3, 0.15)), one.plate,
                      RADIUS, one.sound_speed)
    return model, model.save(folder / "paths.npz")


def test_playback_gives_each_plate_force_its_own_record(fmu, tmp_path):
    n = 8
    record = np.random.default_rng(1).normal(size=(2, n)) * 10.0
    np.save(tmp_path / "record.npy", record)
    system = two_force_system(fmu, {"ctrl": (ACTIVE_FORCES[:2], {
        "period": n * T, "periods": 2, "record_start": 2 * T, "first_sample": 0,
        "control_count": 2})})
    obs = run(system, 30, ["plate.active_force", "plate.active_force_2", "ctrl.active_force_3"],
              {"ctrl": {"record_file": str(tmp_path / "record.npy")}})
    grid = np.arange(30 + 1)
    k, i = np.divmod(grid - 2, n)
    for row, name in enumerate(("plate.active_force", "plate.active_force_2")):
        expected = np.where((grid >= 2) & (k < 2), record[row][i], 0.0)
        np.testing.assert_array_equal(obs[name], expected)
    assert np.all(obs["ctrl.active_force_3"] == 0.0)


def test_the_paths_of_two_points_differ_and_the_file_keeps_them(identified):
    model, file = identified
    loaded = PathModel.load(file)
    assert loaded.path.shape == (RECEIVERS, 2, HORIZON)
    assert loaded.points == [(0.6, 0.2), (0.3, 0.15)]
    assert relative(loaded.path[:, 0], loaded.path[:, 1]) > 0.1
    assert loaded.mismatches(T, [(0.6, 0.2), (0.3, 0.15)], loaded.plate, RADIUS, 340.0) == []
    assert loaded.mismatches(T, [(0.6, 0.2), (0.3, 0.16)], loaded.plate, RADIUS, 340.0) == [
        "control_y_2 = 0.15 in the path file, 0.16 in this system"]
    assert "paths of 2 control point(s), this system has 1" in loaded.mismatches(
        T, (0.6, 0.2), loaded.plate, RADIUS, 340.0)[0]


def test_two_force_controller_matches_the_offline_multichannel_lms(fmu, identified, tmp_path):
    model, file = identified
    np.save(tmp_path / "primary.npy", primary_record())
    primary = {"record_file": str(tmp_path / "primary.npy")}
    once = two_force_system(fmu, {"primary": (("contact_force",),
                                              {"period": N * T, "periods": 1})})
    d = run(once, HORIZON, [f"radiator.{p}" for p in PRESSURES], {"primary": primary})
    d = d.values[:HORIZON].T
    system = two_force_system(fmu, {
        "primary": (("contact_force",), {"period": N * T}),
        "ctrl": (ACTIVE_FORCES[:2], {"period": N * T, "mode": 1, "periods": UPDATES,
                                     "step_fraction": 0.5, "first_sample": 1, **TWO}),
    }, listeners=["ctrl"])
    obs = run(system, HORIZON, ["ctrl.active_force", "ctrl.active_force_2",
                                "ctrl.period_energy"],
              {"primary": primary, "ctrl": {"path_file": str(file)}})
    played = np.stack([played_records(obs[f"ctrl.{force}"], N, UPDATES + 1)
                       for force in ACTIVE_FORCES[:2]], axis=1)  # (periods, 2, N)
    channels = [Channels(d, model.path[:, a], model.weights, np.arange(RECEIVERS))
                for a in range(2)]
    offline = periodic_lms(channels, N, UPDATES, 0.5, first=1)
    ends = np.arange(1, UPDATES + 2) * N
    assert relative(played, offline.records) < 3e-13  # measured 7.4e-14
    assert relative(obs["ctrl.period_energy"][ends], offline.energy) < 3e-13  # 4.6e-14
    # the two forces quieten it (not every period: each one hears the tails of the last
    # period's records, which the periodic gradient takes for the present ones)
    assert offline.energy[-1] < 0.4 * offline.energy[0]  # measured 0.34
    assert relative(played[UPDATES, 1], played[1, 1]) > 0.1  # both records move
    assert relative(played[UPDATES, 0], played[1, 0]) > 0.1


@pytest.mark.parametrize("parameters, strings, fragment", [
    ({"control_count": 2}, {"record_file": "wrong"}, "shape (3, 10); expected (2, 10): "
                                                     "control_count = 2 records"),
    ({}, {"record_file": "pair"}, "shape (2, 10); expected (1, 10) or (10,)"),
    ({"control_count": 2, "mode": 1}, {"path_file": "one"},
     "the path file holds the paths of 1 control point(s), this system has 2"),
    ({"control_count": 4}, {}, "control_count"),
])
def test_records_and_paths_for_another_count_of_forces_are_refused(open_slave, tmp_path,
                                                                   parameters, strings,
                                                                   fragment):
    np.save(tmp_path / "wrong.npy", np.ones((3, 10)))
    np.save(tmp_path / "pair.npy", np.ones((2, 10)))
    files = {"wrong": tmp_path / "wrong.npy", "pair": tmp_path / "pair.npy",
             "one": synthetic_path(tmp_path)}
    slave = controller(open_slave, {k: str(files[v]) for k, v in strings.items()},
                       initialize=False, **{"period": 10 * T, **SYSTEM, **parameters})
    with pytest.raises(SimulationError) as info:
        slave.initialize(0.0)
    assert info.value.status == 3
    assert fragment in str(info.value)
