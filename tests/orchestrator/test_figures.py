"""Figures of a run, from synthetic records: files written, and the force spectrum."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from orchestrator.impact.figures import FIGURES, force_spectrum, plot_run

F0, TC, T0 = 1716.0, 464.5e-6, 0.1013  # N, s, s: a half-sine pulse of the Zener figures
PNG = b"\x89PNG\r\n\x1a\n"


class Record:
    """A MemoryObserver-like series: time and named columns."""

    def __init__(self, time: np.ndarray, **columns: np.ndarray) -> None:
        self.time = time
        self.names = tuple(columns)
        self._columns = columns

    def __getitem__(self, name: str) -> np.ndarray:
        return self._columns[name]


def contact_time() -> np.ndarray:
    """The recorded grid: 0.2 ms steps, 1 us from the macro step before the contact."""
    coarse = np.arange(0.0, 0.12, 2e-4)
    fine = np.arange(0.1012, 0.1020, 1e-6)
    return np.union1d(coarse[(coarse < fine[0]) | (coarse > fine[-1])], fine)


def half_sine(t: np.ndarray) -> np.ndarray:
    return np.where((t > T0) & (t < T0 + TC), F0 * np.sin(math.pi * (t - T0) / TC), 0.0)


def half_sine_spectrum(f: np.ndarray) -> np.ndarray:
    """|F(f)| of F0 sin(pi t / tc) on [0, tc]."""
    w, a = 2.0 * math.pi * f, math.pi / TC
    return np.abs(2.0 * F0 * a * np.cos(w * TC / 2.0) / (a**2 - w**2))


def run_like(contact: Record, acoustics: Record) -> SimpleNamespace:
    return SimpleNamespace(scenario=SimpleNamespace(name="synthetic"), contact=contact,
                           acoustics=acoustics, summary={})


def contact_record(stop: float | None = None) -> Record:
    t = contact_time()
    t = t[t <= stop] if stop is not None else t
    force = half_sine(t)
    viscous = 12.0 * np.gradient(force, t) / 1e4
    return Record(t, **{"contact.contact_force": force, "contact.hertz_force": force - viscous,
                        "contact.viscous_force": viscous})


def acoustics_record() -> Record:
    t = np.arange(0.0, 0.2, 2e-4)
    power = np.where(t > 0.13, 0.02 * np.exp(-(t - 0.13) / 0.02), 0.0)
    pressure = np.where(t > 0.13, np.exp(-(t - 0.13) / 0.04) * np.sin(2e3 * t), 0.0)
    return Record(t, **{"radiator.power": power, "radiator.pressure[1]": pressure,
                        "radiator.pressure[7]": -pressure})


def assert_pngs(paths: list[Path]) -> None:
    for path in paths:
        data = path.read_bytes()
        assert data.startswith(PNG) and len(data) > 1000, path


def test_spectrum_of_a_half_sine_pulse_is_analytic():
    t = contact_time()
    f, magnitude = force_spectrum(t, half_sine(t))
    assert f[1] <= 10.0 and f[0] == 0.0
    assert magnitude[0] == pytest.approx(2.0 * F0 * TC / math.pi, rel=3e-6)  # 9.5e-7
    for frequency in (500.0, 1000.0, 2000.0, 4000.0):
        k = int(np.argmin(np.abs(f - frequency)))
        # measured 1.3e-7 (1 kHz) to 1.2e-5 (4 kHz)
        assert magnitude[k] == pytest.approx(half_sine_spectrum(f[k]), rel=4e-5), frequency


def test_plot_run_writes_every_figure(tmp_path):
    """Every figure a run without a controller has data for (controller.png: see
    tests/study/test_in_the_loop.py)."""
    written = plot_run(run_like(contact_record(), acoustics_record()), tmp_path)
    assert [p.name for p in written] == [f"{stem}.png" for stem in FIGURES
                                         if stem != "controller"]
    assert_pngs(written)


def test_run_without_contact_plots_acoustics_and_removes_stale_contact_figures(tmp_path):
    plot_run(run_like(contact_record(), acoustics_record()), tmp_path)
    t = np.arange(0.0, 0.05, 2e-4)
    no_contact = Record(t, **{name: np.zeros_like(t) for name in (
        "contact.contact_force", "contact.hertz_force", "contact.viscous_force")})
    written = plot_run(run_like(no_contact, acoustics_record()), tmp_path)
    assert [p.name for p in written] == ["radiated_power.png", "pressure.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)
    assert_pngs(written)


def test_failed_run_plots_its_partial_record(tmp_path):
    mid_contact = contact_record(stop=T0 + 0.5 * TC)  # stopped in contact, no acoustics yet
    empty = Record(np.zeros(0), **{"radiator.power": np.zeros(0)})
    written = plot_run(run_like(mid_contact, empty), tmp_path)
    assert [p.name for p in written] == ["contact_force.png", "viscous_force.png",
                                         "force_spectrum.png"]
    assert_pngs(written)
    nothing = Record(np.zeros(0), **{"contact.contact_force": np.zeros(0)})
    assert plot_run(run_like(nothing, empty), tmp_path) == []
