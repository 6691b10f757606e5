"""Checks of orchestrator.study.report on a quick two-case study (one collocated)."""

from __future__ import annotations

import csv
import math
import re

import numpy as np
import pytest
import scipy.io.wavfile

from orchestrator.study import acoustics, report
from orchestrator.study.cases import LISTENING, QUICK, TABLE_5_1
from orchestrator.study.thesis import run_study

CASES = [(1, 1), (1, 4)]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return run_study(tmp_path_factory.mktemp("work"), "correct", QUICK, cases=CASES,
                     say=lambda s: None)


@pytest.fixture(scope="module")
def result(study, tmp_path_factory):
    return report.write_study_report(study, tmp_path_factory.mktemp("study") / "correct")


def shifted(rows, physics="thesis-literal", by=0.25):
    """Rows as from another physics: every reduction moved by ``by`` dB."""
    return [{**row, "physics": physics,
             **{k: v + by for k, v in row.items() if k.endswith("_db") and "thesis" not in k}}
            for row in rows]


def first_table(text):
    """The body lines of the first Markdown table in ``text``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return lines[start + 2:end]


def test_csv_reads_back_the_rows(result):
    with result["tables"]["csv"].open(newline="") as file:
        read = list(csv.DictReader(file))
    assert len(read) == len(result["rows"]) == len(CASES)
    for row, back in zip(result["rows"], read, strict=True):
        assert set(back) == set(row)
        for key, value in row.items():
            if isinstance(value, float):
                assert float(back[key]) == value or (math.isnan(value)
                                                     and math.isnan(float(back[key])))
            else:
                assert back[key] == str(value)


def test_markdown_table_has_a_line_per_case_with_the_thesis_numbers(result):
    text = result["tables"]["md"].read_text()
    body = first_table(text)
    assert len(body) == len(CASES)
    for line, (impact, control) in zip(body, CASES, strict=True):
        cells = [cell.strip().strip("*") for cell in line.strip("|").split("|")]
        assert cells[:3] == [str(impact), str(control), f"{TABLE_5_1[(impact, control)]:.1f}"]
        assert line.count("*") == (2 * len(cells) if impact == control else 0)  # italics
    assert report.constrained_table(result["rows"]) in text


def test_every_figure_is_a_png(result):
    figures = [result["summary_figure"]]
    for case in result["cases"]:
        files = case["acoustics"]["files"]
        figures += [case["force"], case["error"], files["bands"], files["directivity"],
                    files["time"]]
        assert case["force"].name == f"case-{case['impact']}-{case['control']}-force.png"
        assert case["error"].name == f"case-{case['impact']}-{case['control']}-error.png"
        assert files["time"].name == f"case-{case['impact']}-{case['control']}-time.png"
    assert len(figures) == 1 + 5 * len(CASES)
    for path in figures:
        assert path.read_bytes()[:8] == PNG, path


def test_comparison_table_prints_ours_minus_thesis(result):
    literal = shifted(result["rows"])
    body = first_table(report.comparison_table(result["rows"], literal))
    assert len(body) == len(CASES)
    for line, row, other in zip(body, result["rows"], literal, strict=True):
        cells = [cell.strip().strip("*") for cell in line.strip("|").split("|")]
        thesis = TABLE_5_1[(row["impact"], row["control"])]
        expected = [other["exact_optimum_db"], other["thesis_lms_db"],
                    row["exact_optimum_db"], row["thesis_lms_db"]]
        assert cells[2] == report.number(thesis)
        assert cells[3::2] == [report.number(v) for v in expected]
        assert cells[4::2] == [report.number(v - thesis, sign=True) for v in expected]


def test_report_links_only_to_files_that_exist(result, tmp_path):
    folder = result["tables"]["csv"].parent.parent
    results = {"correct": result, "thesis-literal": {**result, "physics": "thesis-literal",
                                                      "rows": shifted(result["rows"])}}
    path = report.write_report(folder, results, {"correct study": 12.3, "report": 4.5},
                               "quick")
    text = path.read_text()
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert len(links) >= 2 * (3 + 7 * len(CASES))  # tables, summary, per case 7 files
    for link in links:
        assert not link.startswith("/") and (folder / link).is_file(), link
    assert "placeholder" not in text.lower() and "TODO" not in text
    differences = text[text.index("## Where our figures differ"):]
    mean = np.mean([r["exact_optimum_db"] for r in result["rows"] if r["impact"] != r["control"]])
    assert report.number(mean) in differences  # a fact from the rows
    assert "| correct study | 12.3 |" in text and "| report | 4.5 |" in text


def listened(study, case):
    """The case's uncontrolled and controlled records every T / 4, as the report takes
    them (``Study.listening``), and their interval in s."""
    return ({"uncontrolled": study.listening(study.uncontrolled[case.impact]),
             "controlled": study.listening(case.learning.final.run)},
            study.sample_period / LISTENING)


def test_band_energies_add_up_to_the_broadband_energy(study, result):
    primary = study.primary[1]
    for case, computed in zip(study.cases, result["cases"], strict=True):
        acoustic = computed["acoustics"]
        records, dt = listened(study, case)
        for label, pressure in records.items():
            direct = float(primary.areas @ np.sum(pressure**2, axis=1)) * dt / primary.impedance
            numbers = acoustic[label]
            parts = sum(numbers["band_energy_j"]) + numbers["below_j"] + numbers["above_j"]
            assert parts == pytest.approx(direct, rel=2e-15)  # measured 5.6e-16
            assert numbers["broadband_j"] == pytest.approx(direct, rel=1.5e-15)  # 4.4e-16
            nyquist = 0.5 / dt
            gain = report.acoustics.a_weighting_power(np.linspace(0.0, nyquist, 1001)).max()
            assert 0.0 < numbers["a_weighted_j"] < gain * direct  # A-weighting adds <= 1.3 dB
        assert acoustic["controlled"]["broadband_j"] < acoustic["uncontrolled"]["broadband_j"]
        # 50 us samples of the radiator's pressure come nearer its continuous-time energy
        # than 0.2 ms samples: the pressure jumps at grid points while the plate is forced
        # (the radiator smears a force change over one sample period), measured -5.2 % to
        # -8.9 % here on a damped plate whose sound is mostly that of the impact itself
        radiator = acoustic["radiator_energy_j"]
        for label, run in (("uncontrolled", study.uncontrolled[case.impact]),
                           ("controlled", case.learning.final.run)):
            coarse = float(primary.areas @ np.sum(run.pressure**2, axis=1)) \
                * study.sample_period / primary.impedance
            fine = acoustic[label]["broadband_j"]
            assert abs(fine - radiator[label]) < abs(coarse - radiator[label])
            assert fine == pytest.approx(radiator[label], rel=0.12)
        assert acoustic["radiator_reduction_db"] == pytest.approx(
            case.learning.final.reduction_db, abs=1e-9)


def test_wavs_are_the_recorded_pressures_calibrated_and_for_listening(study, result):
    for computed, case in zip(result["cases"], study.cases, strict=True):
        records, dt = listened(study, case)
        files, audio = computed["acoustics"]["files"], computed["acoustics"]["audio"]
        pascals = np.concatenate([acoustics.audio_samples(records["uncontrolled"][0], dt),
                                  np.zeros(round(audio["gap_s"] * 44100)),
                                  acoustics.audio_samples(records["controlled"][0], dt)])
        rate, calibrated = scipy.io.wavfile.read(files["wav_calibrated"])
        assert rate == 44100 and calibrated.dtype == np.float32
        name = f"-calibrated-{audio['calibrated_scale_pa']:g}Pa.wav"
        assert str(files["wav_calibrated"]).endswith(name)
        assert np.max(np.abs(calibrated)) < 1.0
        scale = audio["calibrated_scale_pa"]
        assert np.allclose(calibrated * scale, pascals, rtol=0.0, atol=1.2e-7 * scale)
        rate, listening = scipy.io.wavfile.read(files["wav_listening"])
        peak_dbfs = 20.0 * np.log10(np.max(np.abs(listening.astype(float))) / 32767.0)
        assert rate == 44100 and abs(peak_dbfs + 1.0) < 0.1


def test_the_effort_limited_force_heads_the_case_table(study, result):
    header = result["tables"]["md"].read_text().split("\n\n")[1].splitlines()[0]
    titles = [cell.strip() for cell in header.strip("|").split("|")]
    assert titles.index("**effort-limited optimum**") < titles.index("unconstrained bound")
    for row, case in zip(result["rows"], study.cases, strict=True):
        ident = case.identification
        assert row["effort_rms_n"] == pytest.approx(float(np.sqrt(np.mean(ident.penalised**2))))
        assert row["effort_peak_n"] == float(np.abs(ident.penalised).max())
        assert row["effort_penalty_db"] == pytest.approx(ident.reduction(ident.penalised))
        assert row["effort_rms_n"] < row["optimum_rms_n"]  # the penalty costs force
        assert row["effort_penalty_db"] >= row["exact_optimum_db"]  # and some reduction


def test_a_force_spectrum_is_the_record_s_fourier_transform():
    T, n = 2e-4, 1000
    impulse = np.zeros(n)
    impulse[0] = 3.0
    frequency, amplitude = report.force_spectrum(impulse, T)
    assert frequency[0] == pytest.approx(1.0 / (n * T)) and frequency[-1] == pytest.approx(2500.0)
    assert np.allclose(amplitude, 3.0 * T, rtol=1e-12)  # N/Hz, flat
    tone = np.cos(2.0 * math.pi * 50.0 * np.arange(n) * T)  # 50 Hz, a whole number of periods
    frequency, amplitude = report.force_spectrum(tone, T)
    assert frequency[np.argmax(amplitude)] == pytest.approx(50.0)
    assert amplitude.max() == pytest.approx(n * T / 2.0, rel=1e-12)


def test_bands_stop_at_the_band_the_radiator_resolves(result):
    for case in result["cases"]:
        acoustic = case["acoustics"]
        assert acoustic["resolved_hz"] == 2000.0  # kept: 2.5 kHz
        assert acoustic["uncontrolled"]["bands_hz"][-1] == 2000.0
        energies = {label: np.array(acoustic[label]["band_energy_j"])
                    for label in ("uncontrolled", "controlled")}
        added = acoustics.added_bands(np.array(acoustic["uncontrolled"]["bands_hz"]), energies)
        assert acoustic["added_bands"] == added
        text = acoustic["files"]["band_table"].read_text()
        assert "the radiator keeps the plate's modes below 2500 Hz" in text
        for centre, _ in added:
            assert f"{centre:g} Hz (+" in text
