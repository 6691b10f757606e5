"""Figures of a run, as PNG files: what a user would otherwise plot by hand.

``plot_run`` draws, for the first contact, the contact force with its Hertz part
(thesis Fig. 3.4), the viscous part (Fig. 3.5) and the magnitude spectrum of the total
input force (Fig. 3.6); and, for the whole run, the radiated power and the pressure
at the recorded receivers. Contact figures are left out of a run without a contact;
a failed run's partial record is drawn as far as it goes. Drawn off-screen (Agg):
no display is needed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fmus.physics.radiation import POWER_REFERENCE
from orchestrator.cosim.observers import MemoryObserver

from .result import RunResult

SPECTRUM_STEP = 1e-6  # s, uniform grid the contact force is resampled onto
SPECTRUM_RESOLUTION = 10.0  # Hz, reached by zero padding
SPECTRUM_LIMIT = 10e3  # Hz, upper end of the spectrum figure
LEVEL_SPAN = 120.0  # dB shown below the peak of a level plot
FIGURES = ("contact_force", "viscous_force", "force_spectrum", "radiated_power", "pressure",
           "controller")


def force_spectrum(time: np.ndarray, force: np.ndarray, step: float = SPECTRUM_STEP,
                   resolution: float = SPECTRUM_RESOLUTION) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude spectrum of a force pulse: frequencies f [Hz] and |F(f)| [N/Hz].

    The force, sampled at any (non-uniform) times [s], is resampled linearly onto a
    uniform grid of ``step`` over its span, zero-padded to a frequency spacing of at
    most ``resolution`` and transformed: F(f) = step * sum F(t_k) exp(-2 pi i f t_k),
    so |F(0)| is the impulse of the pulse.
    """
    time, force = np.asarray(time, dtype=float), np.asarray(force, dtype=float)
    grid = np.arange(time[0], time[-1] + 0.5 * step, step)
    samples = np.interp(grid, time, force)
    n = max(grid.size, math.ceil(1.0 / (resolution * step)))
    return np.fft.rfftfreq(n, step), step * np.abs(np.fft.rfft(samples, n))


def first_contact(time: np.ndarray, force: np.ndarray) -> slice | None:
    """Samples of the first contact with one sample of no contact at each end (the
    record's end if it stops in contact), or None without a contact."""
    touching = force > 0.0
    if not touching.any():
        return None
    first = int(np.argmax(touching))
    after = np.flatnonzero(~touching[first:])
    stop = first + int(after[0]) + 1 if after.size else len(force)
    return slice(max(first - 1, 0), stop)


def plot_run(result: RunResult, folder: Path) -> list[Path]:
    """Write the run's figures (FIGURES, .png) into ``folder``; return the files written.

    A figure the run has no data for is not drawn, and a stale file of that name
    from an earlier run in the same folder is removed.
    """
    folder = Path(folder)
    name = str(result.scenario.name)
    contact, acoustics = result.contact, result.acoustics
    drawn: dict[str, Figure] = {}
    window = first_contact(contact.time, contact["contact.contact_force"])
    if window is not None:
        drawn["contact_force"] = _contact_figure(
            name, contact, window, ["contact.contact_force", "contact.hertz_force"],
            ["contact force", "Hertz part"], "Contact force")
        drawn["viscous_force"] = _contact_figure(
            name, contact, window, ["contact.viscous_force"], ["viscous part"],
            "Viscous contact force")
        drawn["force_spectrum"] = _spectrum_figure(name, contact, window)
    if len(acoustics.time):
        drawn["radiated_power"] = _power_figure(name, acoustics)
        drawn["pressure"] = _pressure_figure(name, acoustics)
    learned = result.summary.get("controller")
    if learned and learned["updates"]:
        drawn["controller"] = _controller_figure(name, acoustics, learned)
    written = []
    for stem in FIGURES:
        path = folder / f"{stem}.png"
        if stem in drawn:
            drawn[stem].savefig(path, dpi=120)
            written.append(path)
        else:
            path.unlink(missing_ok=True)
    return written


def _axes(title: str, rows: int = 1) -> tuple[Figure, np.ndarray]:
    """A figure of ``rows`` axes one above the other, sharing x (an array of Axes)."""
    figure = Figure(figsize=(7.0, 4.0 + 2.0 * (rows - 1)), layout="constrained")
    axes = figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return figure, axes


def _contact_figure(name: str, contact: MemoryObserver, window: slice, columns: list[str],
                    labels: list[str], what: str) -> Figure:
    time = contact.time
    start = time[window.start]  # last instant without contact, within one fine step
    duration = time[window.stop - 1] - start
    shown = (time >= start - 0.05 * duration) & (time <= start + 1.1 * duration)
    figure, (ax,) = _axes(f"{name}: {what.lower()}, first impact")
    for column, label in zip(columns, labels, strict=True):
        ax.plot((time[shown] - start) * 1e6, contact[column][shown], label=label)
    ax.set_xlabel("time from first touch (µs)")
    ax.set_ylabel(f"{what} (N)")
    ax.legend()
    return figure


def _spectrum_figure(name: str, contact: MemoryObserver, window: slice) -> Figure:
    f, magnitude = force_spectrum(contact.time[window], contact["contact.contact_force"][window])
    shown = f <= SPECTRUM_LIMIT
    figure, (ax,) = _axes(f"{name}: spectrum of the total input force, first impact")
    ax.plot(f[shown], _decibels(magnitude[shown] ** 2, 1.0))
    ax.set_xlim(0.0, SPECTRUM_LIMIT)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|F(f)| (dB re 1 N/Hz)")
    return figure


def _power_figure(name: str, acoustics: MemoryObserver) -> Figure:
    time, power = acoustics.time, acoustics["radiator.power"]
    figure, (linear, levels) = _axes(f"{name}: radiated sound power", rows=2)
    linear.plot(time, power, lw=0.8)
    linear.set_ylabel("power (W)")
    levels.plot(time, _decibels(power, POWER_REFERENCE), lw=0.8)
    levels.set_ylabel("power level (dB re 1 pW)")
    levels.set_xlabel("time (s)")
    return figure


def _pressure_figure(name: str, acoustics: MemoryObserver) -> Figure:
    columns = [n for n in acoustics.names if n.startswith("radiator.pressure[")]
    figure, (ax,) = _axes(f"{name}: sound pressure at the receivers")
    for column in columns:
        receiver = column.removeprefix("radiator.pressure[").removesuffix("]")
        ax.plot(acoustics.time, acoustics[column], label=f"receiver {receiver}", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("sound pressure (Pa)")
    if columns:
        ax.legend()
    return figure


def _controller_figure(name: str, acoustics: MemoryObserver, learned: dict) -> Figure:
    """The LMS controller's learning per period: the reduction so far (the period's
    radiated energy, dB re the first period's) and the error energy it measured (dB re
    its first); the energy of the force it played; the force against time."""
    figure = Figure(figsize=(7.0, 8.0), layout="constrained")
    energies, effort, force = figure.subplots(3, 1)
    periods = np.arange(1, len(learned["radiated_energy_j"]) + 1)
    energies.plot(periods, [math.nan if v is None else v  # null: no energy to compare
                            for v in learned["reduction_db_re_first_period"]], "o-",
                  label="radiated in the period (the radiator)")
    measured = np.asarray(learned["period_energy_j"], dtype=float)
    if measured.size and measured[0] > 0.0:
        energies.plot(periods, 10.0 * np.log10(np.maximum(measured, 1e-300) / measured[0]),
                      "s--", label="error energy the controller measured")
    energies.set(xlabel="period (one LMS update at its end)",
                 ylabel="energy\n(dB re the first period's)",
                 title=f"{name}: what the LMS controller learned, period by period")
    energies.legend(fontsize=8)
    effort.plot(periods, learned["force_energy_n2_s"], "o-")
    effort.set(xlabel="period", ylabel="force energy (N² s)",
               title="energy of the force it played in each period")
    force.plot(acoustics.time, acoustics["controller.active_force"], lw=0.8)
    force.set(xlabel="time (s)", ylabel="active force (N)", title="the force it played")
    for ax in (energies, effort, force):
        ax.grid(True, alpha=0.3)
    return figure


def _decibels(power_like: np.ndarray, reference: float) -> np.ndarray:
    """10 log10(x / reference), NaN (not drawn) for x = 0 or more than LEVEL_SPAN
    below the peak."""
    x = np.asarray(power_like, dtype=float)
    floor = max(float(x.max(initial=0.0)) * 10.0 ** (-LEVEL_SPAN / 10.0), np.finfo(float).tiny)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(x >= floor, 10.0 * np.log10(np.maximum(x, floor) / reference), np.nan)
