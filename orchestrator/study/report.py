"""The report of the thesis study: tables, figures, acoustics and ``report.md``.

Reductions are 10 log10(E / E_uncontrolled) in dB re the uncontrolled radiated energy
(negative: quieter), levels in dB re 1 pJ, forces in N, times in s. Per case, as the
thesis's figures 4.4 to 4.15 show it: the active force (whole record and its first
0.1 s) and the relative error of the thesis LMS per iteration and receiver; beside
them the acoustics of the uncontrolled and the controlled (final learned run) pressure
records, sampled every T / 4 (``Study.listening``): one-third-octave bands,
A-weighted and broadband energies, directivity maps and a WAV file. Figures are
drawn off-screen (Agg).

``write_study_report`` writes one physics into a folder; ``write_report`` writes
``report.md`` over all physics, linking to those files by relative paths.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from fmus.physics.materials import Plate

from . import acoustics, paths
from .acoustics import fixed_layout, save_figure
from .cases import FULL, LISTENING, TABLE_5_1, Case, Size, Study
from .identification import reduction_db, rms
from .summary import summary_section

DIGITS = 1  # decimals of every dB value in the Markdown tables and text (the thesis's 0.1 dB)
FORCE_DIGITS = 1  # decimals of forces in N
IMPACT_ZOOM = 5e-3  # s, the force figures' panel over the impact (it lasts about 0.5 ms)
CLOSE = 1.0  # dB, "within" of the comparison with the thesis's Table 5.1
REDUCTION = "dB re the uncontrolled energy"
LEVEL = "dB re 1 pJ"
NOTE = (f"Reductions in {REDUCTION} (negative: quieter), forces in N; collocated cases "
        f"(control at the impact point) in italics, as the thesis marks its trivial cases. "
        f"The effort-limited optimum (an effort penalty of 0.1 of T's diagonal) is the force "
        f"a user can build; the unconstrained exact optimum is the bound of one point force, "
        f"its force's slowly varying part, which the plate barely radiates, set by "
        f"round-off. The coupled verification and iterative learning play the bound's force "
        f"in the full co-simulation.")
MAIN_COLUMNS = (  # row key, header ({n}: the thesis LMS's iterations)
    ("thesis_table_5_1_db", "thesis Table 5.1"), ("thesis_lms_db", "thesis LMS ({n} it.)"),
    ("accelerated_db", "accelerated (CG)"), ("effort_penalty_db", "**effort-limited optimum**"),
    ("effort_rms_n", "its force rms (N)"), ("effort_peak_n", "its force peak (N)"),
    ("exact_optimum_db", "unconstrained bound"), ("optimum_rms_n", "bound's force rms (N)"),
    ("coupled_db", "coupled verification of the bound"), ("learning_db", "iterative learning"),
    ("force_rms_n", "learned force rms (N)"))
CONSTRAINED_COLUMNS = (
    ("exact_optimum_db", "exact optimum"), ("eq246_lms_db", "LMS at the eq. 2.46 step"),
    ("latency_0.2ms_db", "latency 0.2 ms"),
    ("latency_1ms_db", "latency 1 ms"), ("effort_penalty_db", "effort penalty"),
    ("effort_rms_n", "its force rms (N)"), ("peak_limited_db", "peak-limited"),
    ("peak_limit_n", "peak limit (N)"))
SUMMARY_BARS = (("thesis_table_5_1_db", "thesis Table 5.1"), ("thesis_lms_db", "thesis LMS"),
                ("effort_penalty_db", "effort-limited optimum"),
                ("exact_optimum_db", "unconstrained bound"),
                ("coupled_db", "coupled verification"), ("learning_db", "iterative learning"))
PHYSICS_ORDER = ("correct", "thesis-literal")
CONSTRAINED_NOTE = ("The thesis's LMS at the step of its eq. 2.46 (a sufficient bound, below "
                    "the stability bound), and the constrained variants of the exact optimum, "
                    "in dB re the uncontrolled energy:")
Row = dict[str, Any]  # numbers (dB, N, counts) and the physics, read by computed keys


# ---------------------------------------------------------------------------- tables


def case_row(study: Study, case: Case) -> Row:
    """The case's row (``Case.row``: reductions in dB re the uncontrolled energy, forces in
    N) plus the physics, the thesis LMS's iterations, and the effort penalty's force rms
    (N) and the peak limit (N) of the constrained variants."""
    ident = case.identification
    return {**case.row(), "physics": study.physics,
            "lms_iterations": ident.lms.records.shape[0] - 1,
            "effort_rms_n": ident.effort["rms_n"], "effort_peak_n": ident.effort["peak_n"],
            "optimum_rms_n": rms(ident.optimum),
            "optimum_peak_n": float(np.abs(ident.optimum).max()),
            "peak_limit_n": ident.peak["limit_n"]}


def collocated(row: Mapping) -> bool:
    """Whether a row's control point is its impact point."""
    return int(row["impact"]) == int(row["control"])


def write_csv(rows: Sequence[Mapping], path: str | Path) -> Path:
    """Rows as CSV (every key of every row, first-seen order; floats at full precision)."""
    path = Path(path)
    keys = list(dict.fromkeys(key for row in rows for key in row))
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, keys)
        writer.writeheader()
        writer.writerows(rows)  # str(float) is its shortest round-tripping repr
    return path


def number(value: float | None, digits: int = DIGITS, sign: bool = False) -> str:
    """``value`` to ``digits`` decimals ("+" on request, never "-0.0"); "–" if missing."""
    if value is None or not math.isfinite(value):
        return "–"
    return f"{round(float(value), digits) + 0.0:{'+' if sign else ''}.{digits}f}"


def markdown(header: Sequence[str], lines: Sequence[Sequence[str]]) -> str:
    """A Markdown table of text cells."""
    out = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    out += ["| " + " | ".join(cells) + " |" for cells in lines]
    return "\n".join(out) + "\n"


def _case_table(rows: Sequence[Row], columns: Sequence[tuple[str, str]]) -> str:
    iterations = {row.get("lms_iterations") for row in rows}
    n = iterations.pop() if len(iterations) == 1 else "k"
    header = ["impact", "control"] + [title.format(n=n) for _, title in columns]
    lines = []
    for row in rows:
        cells = [str(row["impact"]), str(row["control"])] + [
            number(row.get(key), FORCE_DIGITS if key.endswith("_n") else DIGITS)
            for key, _ in columns]
        lines.append([f"*{c}*" for c in cells] if collocated(row) else cells)
    return markdown(header, lines)


def results_table(rows: Sequence[Row]) -> str:
    """Markdown: one line per case, Table 5.1 beside every method (dB re the uncontrolled
    energy), the effort-limited optimum first with its force's rms and peak (N), the
    unconstrained bound's and the final learned record's rms (N)."""
    return _case_table(rows, MAIN_COLUMNS)


def constrained_table(rows: Sequence[Row]) -> str:
    """Markdown: the exact optimum beside the thesis's LMS at the step of its eq. 2.46 (the
    same iterations) and its constrained variants (dB re the uncontrolled energy):
    detection latencies, effort penalty (with its force rms, N) and peak limit (N)."""
    return _case_table(rows, CONSTRAINED_COLUMNS)


def write_table(rows: Sequence[Row], folder: str | Path, stem: str) -> dict[str, Path]:
    """``stem``.csv (every key, full precision) and ``stem``.md (the results table and the
    constrained variants' table) in ``folder``; their paths by suffix."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    md = folder / f"{stem}.md"
    md.write_text(f"{NOTE}\n\n{results_table(rows)}\n{CONSTRAINED_NOTE}\n\n"
                  f"{constrained_table(rows)}")
    return {"csv": write_csv(rows, folder / f"{stem}.csv"), "md": md}


def by_case(rows: Sequence[Row]) -> dict[tuple[int, int], Row]:
    """Rows keyed by (impact, control)."""
    return {(int(row["impact"]), int(row["control"])): row for row in rows}


def comparison_table(rows_correct: Sequence[Row], rows_literal: Sequence[Row]) -> str:
    """Markdown: the thesis's Table 5.1 beside our thesis-literal and correct exact optimum
    and thesis LMS (dB re the uncontrolled energy), each with ours minus thesis (dB)."""
    physics = (("thesis-literal", by_case(rows_literal)), ("correct", by_case(rows_correct)))
    methods = (("exact_optimum_db", "exact optimum"), ("thesis_lms_db", "LMS"))
    header = ["impact", "control", "thesis Table 5.1"]
    for name, _ in physics:
        for _, title in methods:
            header += [f"{name} {title}", "ours − thesis"]
    lines = []
    for key in sorted(set().union(*(rows for _, rows in physics))):
        thesis = TABLE_5_1[key]
        cells = [str(key[0]), str(key[1]), number(thesis)]
        for _, rows in physics:
            for method, _ in methods:
                ours = rows[key][method] if key in rows else math.nan
                cells += [number(ours), number(ours - thesis, sign=True)]
        lines.append([f"*{c}*" for c in cells] if key[0] == key[1] else cells)
    return markdown(header, lines)


# ---------------------------------------------------------------------------- figures


def case_stem(case: Case | Mapping) -> str:
    """The file stem of a case: case-<impact>-<control>."""
    impact, control = ((case.impact, case.control) if isinstance(case, Case)
                       else (case["impact"], case["control"]))
    return f"case-{impact}-{control}"


def _title(case: Case, physics: str) -> str:
    kind = ", collocated" if case.collocated else ""
    return f"{physics}: impact {case.impact}, control {case.control}{kind}"


def force_spectrum(record: np.ndarray, sample_period: float) -> tuple[np.ndarray, np.ndarray]:
    """The amplitude spectrum of a force record (N every ``sample_period`` s): frequencies
    (Hz, 0 excluded, to Nyquist) and |T sum_j x_j exp(-2 pi i f t_j)| in N/Hz."""
    x = np.asarray(record, dtype=float)
    frequency = np.fft.rfftfreq(x.size, sample_period)[1:]
    return frequency, sample_period * np.abs(np.fft.rfft(x))[1:]


def force_figure(case: Case, sample_period: float, path: str | Path, physics: str = "") -> Path:
    """PNG of the active forces (N) against time (s) from the impact, over the impact
    (0 to IMPACT_ZOOM s) and over the whole record, and their amplitude spectra (dB re
    1 N/Hz): the effort-limited optimum, the force a user can build, on the left; the
    unconstrained bound and the final learned record (played in the co-simulation) on the
    right, on scales of their own. Record sample j is the force at the j-th macro grid
    point from the first at or after the contact's onset (less than T after it), linear
    in between as the controller plays it."""
    ident, final = case.identification, case.learning.final
    headline: tuple[str, np.ndarray, dict[str, Any]] = (
        f"effort-limited optimum ({number(ident.effort['reduction_db'])} {REDUCTION}, "
        f"linear model)", ident.penalised, {"linewidth": 1.4, "color": "C2"})
    bounds: tuple[tuple[str, np.ndarray, dict[str, Any]], ...] = (
        (f"unconstrained bound ({number(ident.optimum_db)} {REDUCTION}, linear model)",
         ident.optimum, {"linewidth": 1.2, "color": "C0"}),
        (f"iterative learning, final coupled run ({number(final.reduction_db)} {REDUCTION})",
         final.record, {"linewidth": 1.0, "linestyle": "--", "color": "C1"}))
    duration = ident.optimum.size * sample_period
    zoom = min(IMPACT_ZOOM, duration)
    figure = Figure(figsize=(11.0, 9.0))
    grid = figure.add_gridspec(3, 2, left=0.08, right=0.98, bottom=0.06, top=0.9,
                               hspace=0.5, wspace=0.22)
    for column, records in enumerate(((headline,), bounds)):
        for row, (span, title) in enumerate(((zoom, f"over the impact, first {1e3 * zoom:g} ms"),
                                             (math.inf, "whole record"))):
            ax = figure.add_subplot(grid[row, column])
            for label, record, style in records:
                t = np.arange(record.size) * sample_period
                keep = t <= span + 1e-9 * sample_period
                ax.plot(t[keep] * (1e3 if row == 0 else 1.0), record[keep], label=label,
                        **style)
            ax.set_xlabel("time from the impact (ms)" if row == 0 else
                          "time from the impact (s)")
            ax.set_ylabel("active force (N)")
            ax.set_title(title, fontsize=10)
            ax.grid(linewidth=0.4)
            if row == 0:
                ax.legend(fontsize=7, loc="upper right")
    ax = figure.add_subplot(grid[2, :])
    for label, record, style in (headline, *bounds):
        frequency, amplitude = force_spectrum(record, sample_period)
        ax.semilogx(frequency, 20.0 * np.log10(np.maximum(amplitude, 1e-300)),
                    label=label.split(" (")[0], **style)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("force spectrum\n(dB re 1 N/Hz)")
    ax.set_title("amplitude spectra of the records", fontsize=10)
    ax.grid(linewidth=0.4, which="both")
    ax.legend(fontsize=7)
    figure.suptitle(_title(case, physics))
    return save_figure(figure, path)


def error_figure(case: Case, path: str | Path, physics: str = "") -> Path:
    """PNG of the thesis LMS's relative error per iteration: one thin line per receiver
    (its energy in dB re its uncontrolled energy), the total (dB re the uncontrolled
    radiated energy) in a thick line, and the exact optimum's total, where it converges
    to, as a dashed line."""
    lms = case.identification.lms
    iterations = np.arange(lms.energy.size)
    receivers = lms.relative_error.shape[1]
    figure = Figure(figsize=(7.5, 4.8))
    ax = figure.subplots()
    fixed_layout(figure, left=1.0, bottom=0.52, right=0.2, top=0.3)
    levels = acoustics.level_db(lms.relative_error, reference=1.0)  # (iterations, R)
    lines = np.stack([np.broadcast_to(iterations[:, None], levels.shape), levels], axis=-1)
    ax.add_collection(LineCollection(  # one artist for all receivers: drawn in one pass
        lines.transpose(1, 0, 2),  # type: ignore[arg-type]  # (R, iterations, 2): R lines
        colors="C0", linewidths=0.5,
        alpha=min(0.6, max(0.05, 20.0 / receivers))))
    ax.plot([], [], color="C0", linewidth=0.5, label=f"each of {receivers} receivers")
    ax.plot(iterations, lms.reduction_db, color="black", linewidth=2.5,
            label=f"total ({REDUCTION})")
    optimum = case.identification.optimum_db
    ax.axhline(optimum, color="C3", linewidth=1.5, linestyle="--",
               label=f"exact optimum, total ({number(optimum)} dB)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("relative error\n(dB re the receiver's uncontrolled energy)")
    ax.set_xlim(0, iterations[-1])
    ax.grid(linewidth=0.4)
    ax.legend()
    ax.set_title(_title(case, physics))
    return save_figure(figure, path)


def summary_figure(rows: Sequence[Row], path: str | Path, title: str = "") -> Path:
    """PNG of every case's reductions (dB re the uncontrolled energy) as grouped bars:
    thesis Table 5.1, thesis LMS, the effort-limited optimum, the unconstrained bound,
    coupled verification, learning."""
    figure = Figure(figsize=(max(6.0, 1.1 * len(rows) + 2.0), 4.5), layout="constrained")
    ax = figure.subplots()
    place = np.arange(len(rows))
    width = 0.8 / len(SUMMARY_BARS)
    for j, (key, label) in enumerate(SUMMARY_BARS):
        ax.bar(place + (j - (len(SUMMARY_BARS) - 1) / 2.0) * width,
               [float(row[key]) for row in rows], width, label=label)
    ax.set_xticks(place, [f"{row['impact']}-{row['control']}" + ("*" if collocated(row) else "")
                          for row in rows])
    ax.set_xlabel("impact-control (*: collocated)")
    ax.set_ylabel(f"reduction ({REDUCTION})")
    ax.axhline(0.0, color="black", linewidth=0.6)
    ax.grid(axis="y", linewidth=0.4)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return save_figure(figure, path)


# ---------------------------------------------------------------------------- acoustics


def record_acoustics(pressure: np.ndarray, dt: float, areas: np.ndarray,
                     impedance: float, high: float | None = None) -> dict:
    """The numbers of pressure records (R, n) Pa at ``dt`` s through receiver ``areas``
    (R,) m^2: one-third-octave band energies (J) and levels (dB re 1 pJ) from 25 Hz to
    the band at ``high`` Hz (default: the last below Nyquist) with the energy below and
    above the bands (J), broadband and A-weighted energies (J, dB re 1 pJ)."""
    spectrum = acoustics.energy_spectrum(pressure, dt, areas, impedance)
    bands = acoustics.spectrum_bands(*spectrum, dt, high=high)
    broadband = acoustics.broadband_energy(pressure, dt, areas, impedance)
    weighted = acoustics.spectrum_a_weighted(*spectrum)
    return {"bands_hz": bands.bands.nominal.tolist(), "band_energy_j": bands.energy.tolist(),
            "band_level_db": bands.levels().tolist(), "below_j": bands.below,
            "above_j": bands.above, "broadband_j": broadband,
            "broadband_db": float(acoustics.level_db(broadband)), "a_weighted_j": weighted,
            "a_weighted_db": float(acoustics.level_db(weighted))}


def case_acoustics(study: Study, case: Case, folder: str | Path) -> dict:
    """Acoustics of one case, uncontrolled beside controlled (the final learned run), into
    ``folder``: band chart and table, directivity maps, WAV at receiver 1. Returns
    ``record_acoustics`` of each, the broadband and A-weighted reductions (dB re the
    uncontrolled), the radiator FMU's own energies (J, integrated in continuous time) and
    their reduction (dB re the uncontrolled: the coupled run's), and the ``files``. The
    uncontrolled record's numbers are made once per impact (``Study.once``), of its
    record only receiver 1's kept: a record is 82 MB at full size."""
    primary = study.primary[case.impact]
    T = study.sample_period / LISTENING
    kept = float(case.scenario.parameters["radiator"]["acoustic_frequency_limit"])
    high = acoustics.highest_band_below(min(kept, 0.5 / T))  # and below Nyquist

    def measured(run: paths.CoSimulation) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
        p = study.listening(run)
        return (record_acoustics(p, T, primary.areas, primary.impedance, high),
                acoustics.receiver_energies(p, T, primary.areas, primary.impedance),
                acoustics.radiated_power(p, primary.areas, primary.impedance), p[0].copy())

    # the uncontrolled acoustics are shared by the impact's cases
    found = {"uncontrolled": study.once(("acoustics", case.impact),
                                        lambda: measured(study.uncontrolled[case.impact])),
             "controlled": measured(case.learning.final.run)}
    numbers = {label: values[0] for label, values in found.items()}
    receiver = {label: values[1] for label, values in found.items()}
    power = {label: values[2] for label, values in found.items()}
    heard_at = {label: values[3] for label, values in found.items()}  # receiver 1, Pa
    stem, title = Path(folder) / case_stem(case), _title(case, study.physics)
    bands_hz = np.array(numbers["uncontrolled"]["bands_hz"])
    energies = {label: np.array(n["band_energy_j"]) for label, n in numbers.items()}
    added = acoustics.added_bands(bands_hz, energies)
    resolved = (f"bands to {high:g} Hz: the radiator keeps the plate's modes below "
                f"{kept:g} Hz")
    band_md = Path(f"{stem}-bands.md")
    band_md.write_text(f"# One-third-octave band energies, {title}\n\nLevels in {LEVEL}, "
                       f"from the pressure records sampled every {T:g} s; {resolved}. "
                       f"{_added_text(added)}"
                       f"\n\n" + acoustics.markdown_table(*acoustics.band_table(bands_hz,
                                                                                energies)))
    wavs = acoustics.write_comparison_wavs(f"{stem}-receiver-1", heard_at["uncontrolled"],
                                           heard_at["controlled"], T)
    x, y, z = primary.positions[0]
    heard = f"receiver 1 ({x:.2f}, {y:.2f}, {z:.2f}) m"
    files = {
        "bands": acoustics.band_plot(bands_hz, energies, f"{stem}-bands.png", title,
                                     resolved),
        "time": acoustics.time_figure(T, heard_at, power, heard, f"{stem}-time.png", title),
        "band_table": band_md,
        "directivity": acoustics.directivity_maps(primary.positions, primary.areas, receiver,
                                                  f"{stem}-directivity.png", title),
        "wav_calibrated": wavs.calibrated, "wav_listening": wavs.listening}
    radiator = {label: run.result.summary["radiated_energy_j"] for label, run in (
        ("uncontrolled", study.uncontrolled[case.impact]), ("controlled", case.learning.final.run))}
    u, c = numbers["uncontrolled"], numbers["controlled"]
    audio = {"receiver": 1, "receiver_position_m": [float(v) for v in primary.positions[0]],
             "calibrated_scale_pa": wavs.scale_pa, "listening_gain_per_pa": wavs.gain,
             "gap_s": wavs.gap_s}
    return {"impact": case.impact, "control": case.control, **numbers, "audio": audio,
            "added_bands": added, "resolved_hz": high,
            "broadband_reduction_db": reduction_db(c["broadband_j"], u["broadband_j"]),
            "a_weighted_reduction_db": reduction_db(c["a_weighted_j"], u["a_weighted_j"]),
            "radiator_energy_j": radiator,
            "radiator_reduction_db": reduction_db(radiator["controlled"],
                                                  radiator["uncontrolled"]),
            "files": files}


def _added_text(added: Sequence[tuple[float, float]]) -> str:
    """The bands where control adds more than ADDED dB, as a sentence."""
    if not added:
        return f"Control adds more than {acoustics.ADDED:g} dB in no band."
    return (f"Control adds more than {acoustics.ADDED:g} dB in the band(s) "
            + ", ".join(f"{c:g} Hz (+{d:.1f} dB)" for c, d in added) + ".")


def acoustic_rows(cases: Sequence[Mapping]) -> list[Row]:
    """The totals of ``case_acoustics`` results, one flat row per case (J, dB re 1 pJ,
    reductions in dB re the uncontrolled)."""
    rows = []
    for case in cases:
        row: Row = {"impact": case["impact"], "control": case["control"]}
        for label in ("uncontrolled", "controlled"):
            for key in ("broadband_j", "broadband_db", "a_weighted_j", "a_weighted_db"):
                row[f"{label}_{key}"] = case[label][key]
            row[f"{label}_radiator_energy_j"] = case["radiator_energy_j"][label]
        for key in ("broadband_reduction_db", "a_weighted_reduction_db", "radiator_reduction_db"):
            row[key] = case[key]
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- one physics


def case_report(study: Study, case: Case, folder: str | Path) -> dict:
    """One case into ``folder``: its force and error figures and ``case_acoustics``."""
    stem = Path(folder) / case_stem(case)
    return {"impact": case.impact, "control": case.control,
            "force": force_figure(case, study.sample_period, f"{stem}-force.png", study.physics),
            "error": error_figure(case, f"{stem}-error.png", study.physics),
            "acoustics": case_acoustics(study, case, folder)}


def physics_report(physics: str, size: Size, rows: Sequence[Row], cases: Sequence[dict],
                   folder: str | Path) -> dict:
    """The tables of one physics into ``folder`` (table.csv/.md, reductions.png,
    acoustics.csv) from the ``case_row`` and ``case_report`` of every case. Returns the
    physics, the study size (``Size`` as a dict), the rows, the table and summary-figure
    paths and the cases."""
    folder = Path(folder)
    return {"physics": physics, "size": dataclasses.asdict(size), "rows": list(rows),
            "tables": write_table(rows, folder, "table"),
            "acoustics_csv": write_csv(acoustic_rows([c["acoustics"] for c in cases]),
                                       folder / "acoustics.csv"),
            "summary_figure": summary_figure(rows, folder / "reductions.png",
                                             f"{physics}: reductions"),
            "cases": list(cases)}


def write_study_report(study: Study, folder: str | Path) -> dict:
    """Everything of one physics into ``folder``: ``case_report`` of every case, then
    ``physics_report``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cases = [case_report(study, case, folder) for case in study.cases]
    return physics_report(study.physics, study.size,
                          [case_row(study, case) for case in study.cases], cases, folder)


# ---------------------------------------------------------------------------- report.md


def _link(text: str, path: str | Path, folder: Path) -> str:
    """A Markdown link to ``path``, relative to ``folder``."""
    return f"[{text}]({Path(os.path.relpath(path, folder)).as_posix()})"


def _ordered(results: Mapping[str, dict]) -> list[str]:
    return sorted(results, key=lambda p: (PHYSICS_ORDER.index(p) if p in PHYSICS_ORDER
                                          else len(PHYSICS_ORDER), p))


def _size_text(size: Mapping) -> str:
    loss = size["loss_factor"]
    options = size["options"]
    return (f"record {size['record']:g} s after the impact, {size['receivers']} receivers, "
            f"plate loss factor {Plate().loss_factor if loss is None else loss:g}, "
            f"{options['iterations']} LMS iterations at {options['step_fraction']:g} of the "
            f"stability bound 2/λ_max, up to {size['learning_iterations']} learning iterations")


def _heading() -> str:
    return "# Active control of impact noise: the thesis study\n"


def _introduction(results: Mapping[str, dict], size_label: str) -> str:
    sizes = {_size_text(r["size"]) for r in results.values()}
    return (
        "## The study\n\n"
        "A steel sphere dropped from 5 cm on a baffled Plexiglas plate, co-simulated with FMI "
        "2.0 FMUs, and a point force at a control position that cancels part of the radiated "
        "sound: impact positions 1 to 3 times control positions 1 to 4, as in the thesis's "
        "chapters 4 and 5 (its figures 4.4 to 4.15 and Table 5.1), with its physics corrected "
        "(`correct`) and as the thesis has it (`thesis-literal`: B with 1 − ν, no retarded "
        "time). Measured per case: the reduction of the radiated energy, "
        f"10 log10(E / E_uncontrolled) in {REDUCTION} (negative: quieter), of the thesis's "
        "LMS after its iterations, conjugate gradient (accelerated), the exact optimum of the "
        "linear model and its constrained variants, the optimum played in the full "
        "co-simulation (coupled verification, where the contact responds to the force) and "
        "iterative learning from the coupled runs; the active force (N); and the acoustics "
        "of the final learned run against the uncontrolled impact.\n\n"
        f"Study size: {size_label} ({'; '.join(sorted(sizes))}).\n")


def _results_section(result: Mapping, folder: Path) -> str:
    rows, tables = result["rows"], result["tables"]
    return (f"## Results, {result['physics']} physics\n\n{NOTE} Also as "
            f"{_link('CSV', tables['csv'], folder)} (full precision) and "
            f"{_link('Markdown', tables['md'], folder)}.\n\n{results_table(rows)}\n"
            f"{CONSTRAINED_NOTE}\n\n{constrained_table(rows)}\n"
            f"!{_link('reductions, ' + result['physics'], result['summary_figure'], folder)}\n")


def _comparison_section(results: Mapping[str, dict]) -> str:
    rows: dict[str, Sequence[Row]] = {p: results[p]["rows"] if p in results else []
                                      for p in PHYSICS_ORDER}
    return (f"## Comparison with the thesis's Table 5.1\n\nReductions in {REDUCTION}; "
            f"ours − thesis in dB (positive: ours reduces less).\n\n"
            f"{comparison_table(rows['correct'], rows['thesis-literal'])}")


def _figures_section(result: Mapping, folder: Path) -> str:
    lines = []
    for case in result["cases"]:
        files = case["acoustics"]["files"]
        lines.append([f"{case['impact']}-{case['control']}", _link("force", case["force"], folder),
                      _link("pressure and power", files["time"], folder),
                      _link("relative error", case["error"], folder),
                      _link("bands", files["bands"], folder),
                      _link("band table", files["band_table"], folder),
                      _link("directivity", files["directivity"], folder),
                      _link("listening", files["wav_listening"], folder),
                      _link(f"1.0 = {case['acoustics']['audio']['calibrated_scale_pa']:g} Pa",
                            files["wav_calibrated"], folder)])
    return (f"### {result['physics']}\n\n"
            + markdown(["case", "active force", "over time", "LMS error", "bands", "band table",
                        "directivity", "WAV for listening", "WAV calibrated"], lines)
            + "\n\n" + _audio_note(result))


def _audio_note(result: Mapping) -> str:
    """Where the WAV files listen, in what order, and their scales."""
    audio = result["cases"][0]["acoustics"]["audio"]
    x, y, z = audio["receiver_position_m"]
    return (f"Each WAV file is receiver {audio['receiver']}, at ({x:.3f}, {y:.3f}, {z:.3f}) m "
            f"(the plate's corner at the origin, z up from the baffle): the uncontrolled "
            f"record, {audio['gap_s']:g} s of silence, then the controlled record (the final "
            f"learned run), at 44.1 kHz. The calibrated file is 32-bit float, its sample 1.0 "
            f"the pressure in its name (never clipping); the listening file is 16-bit, its "
            f"peak at {acoustics.LISTENING_PEAK_DBFS:g} dBFS, one gain for both halves, so "
            f"the reduction is heard as it is.")


_UNIFORM = ("\nThe thesis-literal directivity maps are uniform by the thesis's model, not by "
            "their drawing: every element is heard with the one delay from the plate's centre, "
            "so every far receiver hears the plate's net volume acceleration, nearly the same "
            "signal at the same distance in every direction.\n")


def _acoustics_section(result: Mapping) -> str:
    lines = [[f"{a['impact']}-{a['control']}", number(a["uncontrolled"]["broadband_db"]),
              number(a["controlled"]["broadband_db"]), number(a["broadband_reduction_db"]),
              number(a["uncontrolled"]["a_weighted_db"]), number(a["controlled"]["a_weighted_db"]),
              number(a["a_weighted_reduction_db"]), number(a["radiator_reduction_db"])]
             for a in (case["acoustics"] for case in result["cases"])]
    added = [f"{a['impact']}-{a['control']}: " + _added_text(a["added_bands"])
             for a in (case["acoustics"] for case in result["cases"]) if a["added_bands"]]
    resolved = result["cases"][0]["acoustics"]["resolved_hz"] if result["cases"] else math.nan
    flagged = ("\n\nBands where control adds sound (one-third-octave bands to "
               f"{resolved:g} Hz, the band the model resolves):\n\n"
               + "".join(f"- {line}\n" for line in added)) if added else (
        f"\n\nIn no case does control add more than {acoustics.ADDED:g} dB in a band.\n")
    return (f"### {result['physics']}\n\n"
            + markdown(["case", f"uncontrolled ({LEVEL})", f"controlled ({LEVEL})",
                        f"reduction ({REDUCTION})", f"A-weighted uncontrolled ({LEVEL})",
                        f"A-weighted controlled ({LEVEL})",
                        f"A-weighted reduction ({REDUCTION}, A-weighted)",
                        f"radiator's reduction ({REDUCTION})"], lines) + flagged
            + (_UNIFORM if result["physics"] == "thesis-literal" else ""))


def _timings_section(timings: Mapping[str, float]) -> str:
    lines = [[stage, number(seconds)] for stage, seconds in timings.items()]
    return ("## Wall time\n\nEach stage's time summed over the cases of every physics, as "
            "the study driver timed it; the workers run cases side by side, so the stages add "
            "to more than the whole study's wall time, given last.\n\n"
            + markdown(["stage", "time (s)"], lines))


# ---------------------------------------------------------------------------- differences


METHODS = (("thesis_lms_db", "LMS"), ("accelerated_db", "accelerated (CG)"),
           ("exact_optimum_db", "exact optimum"), ("coupled_db", "coupled verification"),
           ("learning_db", "iterative learning"))


def _cases(keys: Sequence[tuple[int, int]]) -> str:
    return ", ".join(f"{i}-{c}" for i, c in keys) or "none"


def _mean(rows: Sequence[Row], key: str, reference: str | None = None) -> float:
    """Mean of ``key`` (less ``reference``) over rows, NaN if none."""
    values = [float(r[key]) - (float(r[reference]) if reference else 0.0) for r in rows]
    return float(np.mean(values)) if values else math.nan


def _spread(rows: Sequence[Row], key: str) -> list[str]:
    """Mean and range of ``key`` over rows, as table cells."""
    values = [float(row[key]) for row in rows]
    if not values:
        return ["–", "–"]
    return [number(float(np.mean(values))), f"{number(min(values))} to {number(max(values))}"]


def _split(rows: Sequence[Row]) -> tuple[list[Row], list[Row]]:
    """(non-collocated, collocated) rows."""
    return [r for r in rows if not collocated(r)], [r for r in rows if collocated(r)]


def _means_table(rows: Mapping[str, Sequence[Row]]) -> str:
    first = next(iter(rows.values()))
    sources = [("thesis", "thesis_table_5_1_db", "Table 5.1", first)]
    sources += [(physics, key, title, physics_rows) for physics, physics_rows in rows.items()
                for key, title in METHODS]
    lines = []
    for source, key, title, source_rows in sources:
        other, same = _split(source_rows)
        lines.append([f"{source} {title}", *_spread(other, key), *_spread(same, key)])
    return markdown(["", "non-collocated mean", "non-collocated range", "collocated mean",
                     "collocated range"], lines)


def _best_controls(rows: Sequence[Row], key: str) -> str:
    """Per impact, the non-collocated control of the largest reduction by ``key``."""
    best: dict[int, Row] = {}
    for row in _split(rows)[0]:
        impact = int(row["impact"])
        if impact not in best or row[key] < best[impact][key]:
            best[impact] = row
    return ", ".join(f"impact {i}: control {r['control']}" for i, r in sorted(best.items()))


def _controls(rows: Mapping[str, Sequence[Row]]) -> str:
    """Per impact, the best non-collocated control of the thesis and of each physics."""
    first = next(iter(rows.values()))
    if not _split(first)[0]:
        return ""
    return ("- The non-collocated control of the largest reduction: thesis "
            + _best_controls(first, "thesis_table_5_1_db") + "; "
            + "; ".join(f"{physics} exact optimum {_best_controls(r, 'exact_optimum_db')}"
                        for physics, r in rows.items())
            + ". Control position 4 is not the thesis's (it gives none): ours is placed as its "
            "discussion of Table 5.1 requires, so that column compares only roughly.\n")


def _closeness(rows: Sequence[Row], key: str, title: str) -> str:
    gaps = {k: r[key] - r["thesis_table_5_1_db"] for k, r in by_case(rows).items()}
    near = [k for k, gap in gaps.items() if abs(gap) <= CLOSE]
    far = ", ".join(f"{i}-{c} ({number(gap, sign=True)} dB)"
                    for (i, c), gap in gaps.items() if abs(gap) > CLOSE)
    return (f"- Thesis-literal {title}: within {CLOSE:g} dB of Table 5.1 in {len(near)} of "
            f"{len(gaps)} cases ({_cases(near)}); farther (ours − thesis) in {far or 'none'}.\n")


def _retardation(rows: Mapping[str, Sequence[Row]]) -> str:
    """The non-collocated exact optimum, correct against thesis-literal."""
    other = {physics: _split(rows.get(physics, []))[0] for physics in PHYSICS_ORDER}
    if not all(other.values()):
        return ""
    gap = _mean(other["correct"], "exact_optimum_db") - _mean(other["thesis-literal"],
                                                              "exact_optimum_db")
    text = (f"- Non-collocated (the thesis: \"from 6 to 13 dB\"), the correct exact optimum is "
            f"on average {number(gap, sign=True)} dB from the thesis-literal one (positive: it "
            f"reduces less).")
    if gap > CLOSE:
        text += (" Without the retarded time every far receiver hears only the plate's net "
                 "volume acceleration: the modes with an even index are silent and one point "
                 "force can cancel much of what is left. With it, every receiver hears its own "
                 "combination of modes, which one force cannot cancel everywhere.")
    return text + "\n"


def _collocated(rows: Mapping[str, Sequence[Row]]) -> str:
    """The collocated cases: each method against the exact optimum, and why."""
    same = {physics: _split(physics_rows)[1] for physics, physics_rows in rows.items()}
    same = {physics: cases for physics, cases in same.items() if cases}
    if not same:
        return ""
    gap = {physics: {key: _mean(cases, key, "exact_optimum_db") for key, _ in METHODS}
           for physics, cases in same.items()}
    learned = {physics: _mean(cases, "learning_db", "coupled_db")
               for physics, cases in same.items()}
    text = "- Collocated (the thesis: \"around 30 dB\"), on average: " + "; ".join(
        f"{physics}: the LMS {number(g['thesis_lms_db'], sign=True)} dB from the exact "
        f"optimum, conjugate gradient {number(g['accelerated_db'], sign=True)} dB, the coupled "
        f"verification {number(g['coupled_db'], sign=True)} dB, learning "
        f"{number(learned[physics], sign=True)} dB from the coupled verification"
        for physics, g in gap.items()) + "."
    if all(g["thesis_lms_db"] <= CLOSE for g in gap.values()):
        text += (f" The LMS is within {CLOSE:g} dB of the exact optimum: the shortfall against "
                 f"the thesis is not the iteration's.")
    else:
        text += (" The LMS (steepest descent) has not converged after its iterations: the "
                 "cost is ill-conditioned there.")
    text += (" The exact optimum is limited because a force held linear between 0.2 ms "
             "samples cannot represent the contact's microsecond pulse, and what it cannot "
             "represent radiates through the same paths: it is the limit of the linear model "
             "for the contact force of the uncontrolled impact.")
    lags = [row["onset_lag_us"] for cases in same.values() for row in cases
            if math.isfinite(row.get("onset_lag_us", math.nan))]
    if lags:
        span = number(min(lags)) + ("" if max(lags) == min(lags) else f" to {number(max(lags))}")
        text += (f" That limit depends on where the pulse falls on the 0.2 ms grid: here the "
                 f"record's first sample comes {span} us after the contact's onset, and a start "
                 f"that moves the pulse on the grid changes the collocated reductions by "
                 f"decibels, not by round-off (the full-size study starts the sphere where the "
                 f"5 cm drop is at a grid point about 1 ms before the touch, so that its impact "
                 f"falls on the grid as the drop's does).")
    if any(g["coupled_db"] > CLOSE for g in gap.values()):
        text += (" In the co-simulation the contact responds to the active force, which costs "
                 "the coupled verification reduction")
        recovered = all(abs(_mean(cases, "learning_db", "exact_optimum_db")) <= CLOSE
                        for cases in same.values())
        text += ("; iterative learning recovers it, to within "
                 f"{CLOSE:g} dB of the linear optimum (it may pass it: the contact force, and "
                 f"the primary sound with it, changes under control)." if recovered else
                 "; iterative learning recovers part of it." if
                 any(v < -CLOSE for v in learned.values()) else ".")
    return text + "\n"


def _effort(rows: Mapping[str, Sequence[Row]]) -> str:
    """What the forces cost away from the impact point: the learned records' rms against
    the effort-penalised optimum's, and the reduction the penalty costs (everywhere)."""
    lines = []
    for physics, physics_rows in rows.items():
        apart, same = _split(physics_rows)
        if not apart:
            continue
        loud = max(apart, key=lambda row: row["force_rms_n"])
        cost = [r["effort_penalty_db"] - r["exact_optimum_db"] for r in apart]
        text = (f"{physics}: force rms up to {number(loud['force_rms_n'])} N (case "
                f"{loud['impact']}-{loud['control']}, peak {number(loud['force_peak_n'])} N); "
                f"with the penalty {number(min(r['effort_rms_n'] for r in apart))} to "
                f"{number(max(r['effort_rms_n'] for r in apart))} N for "
                f"{number(min(cost), 2)} to {number(max(cost), 2)} dB less reduction")
        if same:
            here = [r["effort_penalty_db"] - r["exact_optimum_db"] for r in same]
            text += (f", and at the impact point {number(min(here))} to {number(max(here))} dB "
                     f"less")
        lines.append(text)
    if not lines:
        return ""
    return ("- Effort. Away from the impact point the exact optimum, and the records learned "
            "from it, carry a slowly varying force that barely radiates (below the first mode "
            "the plate's acceleration, and so its sound, is small): the cost hardly sees it, "
            "and the thesis's LMS, which converges slowest along those directions, leaves it "
            "out. An effort penalty of 0.1 of T's diagonal removes it: " + "; ".join(lines)
            + ".\n")


def _size_note(results: Mapping[str, dict], order: Sequence[str]) -> str:
    full = dataclasses.asdict(FULL)
    reduced = [p for p in order if results[p]["size"] != full]
    if not reduced:
        return ""
    sizes = "; ".join(sorted({_size_text(results[p]["size"]) for p in reduced}))
    studies = "study is" if len(reduced) == 1 else "studies are"
    return (f"- The {' and '.join(reduced)} {studies} reduced ({sizes}; full size, with the "
            f"thesis's record and receivers: {_size_text(full)}): the values check the method "
            f"and this report, they are not comparable with the thesis's.\n")


def differences(results: Mapping[str, dict]) -> str:
    """A first draft of "Where our figures differ from the thesis's, and why": facts
    computed from the rows of each physics (every number from the rows)."""
    order = _ordered(results)
    rows = {physics: results[physics]["rows"] for physics in order}
    parts = ["## Where our figures differ from the thesis's, and why\n\n"]
    if not rows:
        return parts[0]
    parts.append(f"Means and ranges over the cases, in {REDUCTION}:\n\n{_means_table(rows)}\n")
    literal = rows.get("thesis-literal", [])
    if literal:
        parts.append(_closeness(literal, "thesis_lms_db",
                                f"LMS ({literal[0]['lms_iterations']} iterations, as the "
                                f"thesis's)"))
        parts.append(_closeness(literal, "exact_optimum_db", "exact optimum"))
    parts.append(_retardation(rows))
    parts.append(_controls(rows))
    parts.append(_collocated(rows))
    parts.append(_effort(rows))
    parts.append(_size_note(results, order))
    return "".join(parts)


def write_report(folder: str | Path, results: Mapping[str, dict], timings: Mapping[str, float],
                 size_label: str, extra: Sequence[str] = ()) -> Path:
    """report.md in ``folder``: the summary (``summary.py``), introduction, the tables of
    every physics in ``results``
    (physics -> ``write_study_report``), the comparison with Table 5.1, links to the
    figures, the ``extra`` sections (markdown), the acoustic summary, the wall time of each
    stage (s) and the differences from the thesis. Links are relative to ``folder``."""
    folder = Path(folder)
    order = _ordered(results)

    def section(heading: str, draw: Callable[[Mapping], str]) -> str:
        return heading + "".join(draw(results[p]) + "\n" for p in order)

    rows = {physics: result["rows"] for physics, result in results.items()}
    receivers = next(iter(results.values()))["size"]["receivers"]
    text = "\n".join([
        _heading(),
        summary_section(rows, receivers, folder),
        _introduction(results, size_label),
        *(_results_section(results[p], folder) for p in order),
        _comparison_section(results),
        *extra,
        section("## Figures per case\n\nAs the thesis's figures 4.4 to 4.15: the active "
                "forces (over the impact, the first 5 ms, and the whole record, with their "
                "spectra; the effort-limited optimum beside the unconstrained bound and the "
                "learned record), the pressure at receiver 1 and the radiated power against "
                "time, and the LMS's relative error per iteration with the exact optimum; "
                "with the acoustics of the final learned run.\n\n",
                lambda r: _figures_section(r, folder)),
        section(f"## Acoustics\n\nFinal learned run against the uncontrolled impact, from "
                f"the radiator FMU's pressures every 50 us (a quarter of the macro step, "
                f"interpolated within each step through the FMU's pressures at the nodes "
                f"of its energy rule; 0.2 ms samples alias the top of the radiated band; "
                f"broadband: all "
                f"frequencies up to the Nyquist frequency, 10 kHz; A-weighted: IEC 61672-1). "
                f"Levels in {LEVEL}, reductions in {REDUCTION}. The last column is the "
                f"radiator's own energy, integrated in continuous time (the tables' "
                f"iterative-learning figure).\n\n", _acoustics_section),
        _timings_section(timings),
        differences(results)])
    path = folder / "report.md"
    path.write_text(text)
    return path
