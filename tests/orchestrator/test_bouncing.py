"""Bouncing impacts: never caught (max_impacts = 0), the sphere strikes again and again
on the plate that still rings, each impact refined at 1 us; summary.json lists them."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fmus.physics.materials import GRAVITY, Sphere
from orchestrator.cli import main

BOUNCING = """\
[run]
name = "bouncing"
stop_time = 1.0
figures = false
[contact]
max_impacts = 0  # never caught
[radiator]
receiver_count = 8
"""
FINE = 1e-6  # s
MACRO = 2e-4  # s


def run(folder: Path, text: str) -> tuple[dict, dict[str, np.ndarray]]:
    """``impactnoise run`` of a scenario: its summary.json and contact.csv by column."""
    (folder / "bouncing.toml").write_text(text)
    out = folder / "out"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["run", str(folder / "bouncing.toml"), "-o", str(out), "--quiet"]) == 0
    with (out / "contact.csv").open(newline="") as file:
        rows = list(csv.reader(file))
    columns = np.array(rows[1:], dtype=float).T
    return (json.loads((out / "summary.json").read_text()),
            dict(zip(rows[0], columns, strict=True)))


@pytest.fixture(scope="module")
def bouncing(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict[str, np.ndarray]]:
    """The default drop, bouncing, 1 s asked for, ended by [stop] impacts = 3 (at 0.316 s:
    the sphere would come to rest on the plate by 0.66 s, in contact for the rest of the
    second, which costs 75 s at 1 us steps)."""
    return run(tmp_path_factory.mktemp("bouncing"), BOUNCING + "[stop]\nimpacts = 3\n")


def contacts(record: dict[str, np.ndarray]) -> list[slice]:
    """Sample windows of each contact (force > 0) in the record."""
    touching = record["contact.contact_force"] > 0.0
    edges = np.flatnonzero(np.diff(touching.astype(int)))
    starts, ends = edges[::2] + 1, edges[1::2] + 1
    return [slice(a, b) for a, b in zip(starts, ends, strict=False)]


def check_listed_impacts(summary: dict, record: dict[str, np.ndarray]) -> None:
    """Each impact summary.json lists is one of the record's contacts: there at its time,
    its peak force the record's, its impulse the sphere's change of momentum, its rebound
    speed the sphere's after it; every contact stepped at 1 us."""
    t, force = record["time"], record["contact.contact_force"]
    velocity = record["contact.sphere_velocity"]
    windows = contacts(record)
    listed = summary["impact_list"]
    assert len(listed) == len(windows) == summary["impacts"]
    mass = Sphere().mass
    for impact, window in zip(listed, windows, strict=True):
        assert t[window.start - 1] < impact["time_s"] <= t[window.start]
        assert impact["peak_force_n"] == force[window].max()
        assert np.allclose(np.diff(t[window.start - 1:window.stop + 1]), FINE, rtol=0,
                           atol=1e-12)
        momentum = mass * (impact["impact_velocity_m_s"] + impact["rebound_velocity_m_s"]
                           + GRAVITY * impact["duration_s"])  # N s: the impulse, less gravity's
        assert impact["impulse_n_s"] == pytest.approx(momentum, rel=1e-3)
        assert impact["rebound_velocity_m_s"] == pytest.approx(-velocity[window.stop],
                                                               abs=GRAVITY * FINE)


def test_the_second_impact_comes_when_the_first_rebound_predicts(bouncing):
    """The flight from the first rebound takes 2 v / g to within 1 % (measured 7.2e-4:
    the plate's deflection at separation, 60 um); from the recorded separation state to
    the plate's deflection 1 us before the second touch, free fall predicts it to the
    plate's motion within that step (measured 4e-8 s).
    The sphere comes back at its rebound speed, so the second impact peaks lower."""
    summary, record = bouncing
    first, second = summary["impact_list"][:2]
    separation = first["time_s"] + first["duration_s"]
    flight = second["time_s"] - separation
    predicted = 2.0 * first["rebound_velocity_m_s"] / GRAVITY
    print(f"\nflight {flight:.6f} s, 2 v / g = {predicted:.6f} s "
          f"({flight / predicted - 1:+.1e})")
    assert flight == pytest.approx(predicted, rel=1e-2)
    t = record["time"]
    free = np.flatnonzero(t > separation)[0]  # the first sample after the first contact
    before = np.flatnonzero(t < second["time_s"])[-1]  # the last before the second
    x, v = record["contact.sphere_position"][free], record["contact.sphere_velocity"][free]
    w = record["plate.impact_displacement"][before]
    fall = (-v + math.sqrt(v * v + 2.0 * GRAVITY * (w - x))) / GRAVITY
    print(f"from the separation state: {t[free] + fall - second['time_s']:+.1e} s")
    assert t[free] + fall == pytest.approx(second["time_s"], abs=1e-7)
    assert second["impact_velocity_m_s"] == pytest.approx(first["rebound_velocity_m_s"],
                                                          rel=2e-3)
    assert second["peak_force_n"] < 0.7 * first["peak_force_n"]


def test_the_listed_impacts_are_the_contact_record(bouncing):
    summary, record = bouncing
    check_listed_impacts(summary, record)
    peaks = [impact["peak_force_n"] for impact in summary["impact_list"]]
    assert peaks == sorted(peaks, reverse=True)
    assert summary["steps"]["rollbacks"] == 0  # every impact seen coming


def test_the_stop_condition_ends_the_run_after_the_third_contact(bouncing):
    summary, record = bouncing
    third = summary["impact_list"][2]
    end = third["time_s"] + third["duration_s"]
    assert end < summary["simulated_time_s"] <= end + MACRO
    assert summary["simulated_time_s"] == record["time"][-1] < 1.0
    assert summary["stopped_by"] == "impacts = 3: 3 contact(s) have ended"


@pytest.mark.slow
def test_the_sphere_bounces_for_as_long_as_the_run_lasts(tmp_path):
    """The whole second, no stop condition (75 to 100 s): the sphere bounces lower and lower and
    settles on the ringing plate; every contact that ends is listed as the record has it."""
    summary, record = run(tmp_path, BOUNCING)
    assert summary["simulated_time_s"] == 1.0 and summary["stopped_by"] is None
    touching = record["contact.contact_force"] > 0.0
    if touching[-1]:  # the last contact goes on past the run: counted, not listed
        summary = {**summary, "impacts": summary["impacts"] - 1}
    check_listed_impacts(summary, record)
    assert summary["impacts"] > 10
