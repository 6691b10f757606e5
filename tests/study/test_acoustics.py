"""Checks of orchestrator.study.acoustics: bands, A-weighting, WAV files, figures."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.io.wavfile

from fmus.physics.receivers import hemisphere
from orchestrator.study import acoustics

DT = 2e-4  # s, the project's acoustic sample interval
IMPEDANCE = 1.2 * 340.0  # Pa s/m

# IEC 61672-1:2013 Table 3: nominal frequency (Hz) and A-weighting (dB), 10 Hz to 20 kHz.
IEC_61672_TABLE_3 = [
    (10, -70.4), (12.5, -63.4), (16, -56.7), (20, -50.5), (25, -44.7), (31.5, -39.4),
    (40, -34.6), (50, -30.2), (63, -26.2), (80, -22.5), (100, -19.1), (125, -16.1),
    (160, -13.4), (200, -10.9), (250, -8.6), (315, -6.6), (400, -4.8), (500, -3.2),
    (630, -1.9), (800, -0.8), (1000, 0.0), (1250, 0.6), (1600, 1.0), (2000, 1.2),
    (2500, 1.3), (3150, 1.2), (4000, 1.0), (5000, 0.5), (6300, -0.1), (8000, -1.1),
    (10000, -2.5), (12500, -4.3), (16000, -6.6), (20000, -9.3),
]


def _hann_tone(frequency: float, duration: float = 1.0) -> np.ndarray:
    t = np.arange(round(duration / DT)) * DT
    return np.sin(2.0 * math.pi * frequency * t) * np.sin(math.pi * t / duration) ** 2


def test_band_centres_edges_and_nominal_labels():
    bands = acoustics.third_octave_bands(25.0, 2500.0)
    assert bands.nominal.tolist() == [25, 31.5, 40, 50, 63, 80, 100, 125, 160, 200, 250, 315,
                                      400, 500, 630, 800, 1000, 1250, 1600, 2000, 2500]
    np.testing.assert_allclose(bands.midband, 1000.0 * 10.0 ** (np.arange(-16, 5) / 10.0),
                               rtol=1e-14)
    np.testing.assert_allclose(bands.lower * bands.upper, bands.midband**2, rtol=2e-15)  # 6.7e-16
    np.testing.assert_allclose(bands.upper / bands.lower, 10.0**0.1, rtol=1e-15)  # 3.3e-16
    assert bands.midband[bands.nominal == 31.5][0] == pytest.approx(31.6228, abs=7e-5)  # 2.3e-5
    # nominal and exact midbands select the same bands
    assert acoustics.third_octave_bands(31.5, 1000.0).index.tolist() == list(range(-15, 1))
    assert acoustics.third_octave_bands(31.6228, 1000.0).index.tolist() == list(range(-15, 1))


@pytest.mark.parametrize("n_fft", [None, 4999, 5000, 12288, 12289])
def test_band_energies_sum_to_broadband_energy(n_fft):
    rng = np.random.default_rng(7)
    n = 4999
    pressure = rng.standard_normal((6, n)) * np.array([[1.0], [0.3], [2.0], [0.7], [1.5], [0.1]])
    pressure += 0.8  # a DC offset: the DC bin carries a large share
    pressure += 0.5 * (-1.0) ** np.arange(n)  # a tone at Nyquist
    weights = np.array([0.2, 1.0, 3.5, 0.05, 2.0, 7.0])
    total = acoustics.broadband_energy(pressure, DT, weights, IMPEDANCE)
    direct = float(np.sum(weights[:, None] * pressure**2) * DT / IMPEDANCE)
    assert total == pytest.approx(direct, rel=3e-15)  # measured 8.9e-16
    result = acoustics.band_energies(pressure, DT, weights, IMPEDANCE, n_fft=n_fft)
    assert result.bands.nominal[-1] == 2000.0  # highest band wholly below Nyquist
    assert result.below > 0.0 and result.above > 0.0
    assert result.total == pytest.approx(total, rel=4e-15)  # measured up to 1.1e-15
    frequency, energy = acoustics.energy_spectrum(pressure, DT, weights, IMPEDANCE, n_fft)
    assert energy.sum() == pytest.approx(total, rel=4e-15)  # measured up to 1.1e-15


@pytest.mark.parametrize("nominal", [100.0, 400.0, 1000.0, 2000.0])
def test_tone_at_a_band_centre_lands_in_that_band(nominal):
    bands = acoustics.third_octave_bands(25.0, 2000.0)
    b = int(np.flatnonzero(bands.nominal == nominal)[0])
    pressure = np.vstack([_hann_tone(bands.midband[b]), 0.5 * _hann_tone(bands.midband[b])])
    result = acoustics.band_energies(pressure, DT, np.array([1.0, 3.0]), IMPEDANCE)
    assert 1.0 - result.energy[b] / result.total < 2e-7  # measured 6.9e-8 at 100 Hz


def test_a_weighting_poles_and_normalisation():
    f1, f2, f3, f4 = acoustics.A_WEIGHTING_POLES
    # the standard's rounded figures: measured 4.4e-4 (107.7 Hz), its last digit's half unit
    assert (f1, f2, f3, f4) == pytest.approx((20.60, 107.7, 737.9, 12194.0), rel=5e-4)
    assert float(acoustics.a_weighting(1000.0)) == 0.0
    assert float(acoustics.a_weighting_power(0.0)) == 0.0


def test_a_weighting_matches_iec_61672_table_3_at_exact_frequencies():
    # Table 3 is the formula at the exact base-10 midbands 1000 * 10^(x/10), x = -20..13,
    # rounded to 0.1 dB: it agrees to the rounding, 0.05 dB (measured 0.0497 dB, 5 kHz).
    # At the nominal frequencies the formula is off by up to 0.28 dB (16 Hz).
    nominal, table = np.array(IEC_61672_TABLE_3).T
    exact = 1000.0 * 10.0 ** (np.arange(-20, 14) / 10.0)
    np.testing.assert_allclose(exact, nominal, rtol=0.03)  # measured 9.4e-3
    assert np.max(np.abs(acoustics.a_weighting(exact) - table)) <= 0.05


def test_a_weighted_energy_of_tones():
    weights = np.array([2.0])
    for frequency in (100.0, 1000.0):
        tone = _hann_tone(frequency)
        plain = acoustics.broadband_energy(tone, DT, weights, IMPEDANCE)
        weighted = acoustics.a_weighted_energy(tone, DT, weights, IMPEDANCE)
        expected = float(acoustics.a_weighting(frequency))  # -19.1 dB at 100 Hz, 0 at 1 kHz
        # measured 4.1e-4 dB at 100 Hz, 8.9e-7 dB at 1 kHz
        assert 10.0 * math.log10(weighted / plain) == pytest.approx(expected, abs=1.5e-3)


def test_audio_samples_keep_length_energy_and_peak():
    t = np.arange(2500) * DT
    pressure = 0.3 * np.exp(-t / 0.08) * np.sin(2.0 * math.pi * 400.0 * t)
    samples = acoustics.audio_samples(pressure, DT, rate=44100)
    assert samples.size == math.ceil(pressure.size * 441 / 50)
    energy = float(np.sum(samples**2) / 44100)
    assert energy == pytest.approx(float(np.sum(pressure**2) * DT), rel=5e-5)  # 1.7e-5
    # Pa; measured +7.5e-3, the record resampled to 44.1 kHz
    assert np.max(np.abs(samples)) == pytest.approx(np.max(np.abs(pressure)), rel=0.02)
    high = _hann_tone(2000.0, duration=0.5)  # near the top of the band: the filter is flat
    energy = float(np.sum(acoustics.audio_samples(high, DT) ** 2) / 44100)
    assert energy == pytest.approx(float(np.sum(high**2) * DT), rel=2e-5)  # measured 6.9e-6


@pytest.mark.parametrize(("peak", "scale"), [(1.26, 2.0), (1.0, 2.0), (0.049, 0.05),
                                             (9.0, 10.0), (5.0, 10.0), (3e-3, 5e-3)])
def test_the_calibrated_scale_is_the_next_1_2_5_step_above_the_peak(peak, scale):
    assert acoustics.calibrated_scale(peak) == pytest.approx(scale, rel=1e-12)


def test_comparison_wavs_calibrated_and_for_listening(tmp_path):
    t = np.arange(2500) * DT
    loud = 1.51 * np.exp(-t / 0.08) * np.sin(2.0 * math.pi * 400.0 * t)  # would clip at 1 Pa
    wavs = acoustics.write_comparison_wavs(tmp_path / "pair", loud, 0.1 * loud, DT, gap=0.5)
    assert wavs.calibrated.name == "pair-calibrated-2Pa.wav" and wavs.scale_pa == 2.0
    one = math.ceil(loud.size * 441 / 50)
    pascals = np.concatenate([acoustics.audio_samples(loud, DT), np.zeros(22050),
                              acoustics.audio_samples(0.1 * loud, DT)])
    rate, calibrated = scipy.io.wavfile.read(wavs.calibrated)
    assert rate == 44100 and calibrated.dtype == np.float32 and calibrated.size == 2 * one + 22050
    assert np.max(np.abs(calibrated)) < 1.0  # no clipping
    assert np.allclose(calibrated * wavs.scale_pa, pascals, rtol=0.0, atol=2e-7 * 2.0)
    rate, listening = scipy.io.wavfile.read(wavs.listening)
    assert rate == 44100 and listening.dtype == np.int16 and listening.size == calibrated.size
    peak_dbfs = 20.0 * math.log10(np.max(np.abs(listening.astype(float))) / 32767.0)
    assert peak_dbfs == pytest.approx(-1.0, abs=0.1)
    first = float(np.sum(listening[:one].astype(float) ** 2))
    second = float(np.sum(listening[one + 22050:].astype(float) ** 2))
    assert 10.0 * math.log10(first / second) == pytest.approx(20.0, abs=0.01)  # one gain
    assert not np.any(listening[one:one + 22050])


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_are_written(tmp_path):
    receivers = hemisphere(129)
    x = receivers.positions - np.array([0.4, 0.35, 0.0])
    uncontrolled = receivers.weights * 1e-5 * (1.0 + (x[:, 2] / 10.0) ** 2)
    controlled = uncontrolled * 10.0 ** (-(1.0 + np.abs(x[:, 0]) / 2.0))
    energies = {"uncontrolled": uncontrolled, "controlled": controlled}
    pair = acoustics.directivity_maps(receivers.positions, receivers.weights, energies,
                                      tmp_path / "maps.png", title="impact position 1")
    single = acoustics.directivity_map(receivers.positions, receivers.weights, uncontrolled,
                                       tmp_path / "map.png", title="uncontrolled")
    bands = acoustics.third_octave_bands(100.0, 2000.0)
    band_energy = {"uncontrolled": np.linspace(1e-4, 1e-3, len(bands)),
                   "controlled": np.linspace(1e-6, 1e-4, len(bands))}
    chart = acoustics.band_plot(bands.nominal, band_energy, tmp_path / "bands.png")
    for path in (pair, single, chart):
        assert _is_png(path)


def test_band_table_levels_and_difference():
    header, rows = acoustics.band_table(np.array([125.0, 160.0]),
                                        {"uncontrolled": np.array([1e-3, 1e-6]),
                                         "controlled": np.array([1e-5, 1e-6])})
    assert len(header) == 4
    assert rows[0] == pytest.approx((125.0, 90.0, 70.0, -20.0))
    assert rows[1] == pytest.approx((160.0, 60.0, 60.0, 0.0))
    assert "| 125 | 90.0 | 70.0 | -20.0 |" in acoustics.markdown_table(header, rows)


def test_equal_area_projection_of_the_hemisphere():
    receivers = hemisphere(513)
    x, y = acoustics.equal_area_projection(receivers.positions)
    radius = np.hypot(x, y)
    assert radius.max() <= 1.0
    # equal-area: golden-spiral points stand for equal areas, so radius^2 is uniform in i
    np.testing.assert_allclose(radius**2, (np.arange(513) + 0.5) / 513, atol=4e-15)  # 1.2e-15


def test_the_smooth_map_passes_through_the_receivers_and_follows_a_smooth_field():
    receivers = hemisphere(129)
    d = acoustics.directions(receivers.positions)
    field = 60.0 + 10.0 * d[:, 0] - 5.0 * d[:, 2] ** 2  # dB, smooth over the hemisphere
    image = acoustics.disc_image(receivers.positions, field, pixels=101)
    x, y = acoustics.equal_area_projection(receivers.positions)
    axis = np.linspace(-1.0, 1.0, 101)
    # a receiver near the disc's centre and one near its rim, read at their nearest pixel
    for r in (int(np.argmin(np.hypot(x, y))), int(np.argmin(np.abs(np.hypot(x, y) - 0.8)))):
        i, j = int(np.argmin(np.abs(axis - y[r]))), int(np.argmin(np.abs(axis - x[r])))
        assert image[i, j] == pytest.approx(field[r], abs=0.5)  # one pixel away at most
    inside = ~np.isnan(image)
    assert np.isnan(image[0, 0]) and inside[50, 50]
    gx, gy = np.meshgrid(axis, axis)
    rho = np.hypot(gx, gy)[inside]
    theta = 2.0 * np.arcsin(np.minimum(rho, 1.0) / math.sqrt(2.0))
    azimuth = np.arctan2(gy, gx)[inside]
    exact = 60.0 + 10.0 * np.sin(theta) * np.cos(azimuth) - 5.0 * np.cos(theta) ** 2
    assert np.max(np.abs(image[inside] - exact)) < 0.2  # dB, between the receivers too


def test_radiated_power_sums_to_the_broadband_energy():
    rng = np.random.default_rng(3)
    p, w = rng.standard_normal((5, 400)), rng.random(5)
    power = acoustics.radiated_power(p, w, IMPEDANCE)
    assert power.shape == (400,)
    assert power.sum() * DT == pytest.approx(acoustics.broadband_energy(p, DT, w, IMPEDANCE),
                                             rel=1e-13)


def test_bands_where_control_adds_more_than_3_db_are_found():
    centres = np.array([25.0, 31.5, 40.0])
    energies = {"uncontrolled": np.array([1e-6, 1e-6, 1e-6]),
                "controlled": np.array([1e-3, 1.9e-6, 2.1e-6])}  # +30, +2.8, +3.2 dB
    assert [c for c, _ in acoustics.added_bands(centres, energies)] == [25.0, 40.0]
    assert acoustics.added_bands(centres, energies)[0][1] == pytest.approx(30.0)


@pytest.mark.parametrize(("limit", "band"), [(2500.0, 2000.0), (2239.0, 2000.0),
                                             (2238.0, 1600.0), (10000.0, 8000.0)])
def test_the_highest_band_is_the_last_wholly_below_the_kept_frequency(limit, band):
    assert acoustics.highest_band_below(limit) == band
    bands = acoustics.third_octave_bands(band, band)
    assert bands.edges[1] <= limit < bands.edges[1] * 10.0 ** 0.1  # the next band's top


def test_the_time_figure_is_written(tmp_path):
    t = np.arange(5000) * DT
    p = np.exp(-t / 0.05) * np.sin(2.0 * math.pi * 200.0 * t)
    path = acoustics.time_figure(DT, {"uncontrolled": p, "controlled": 0.3 * p},
                                 {"uncontrolled": p**2, "controlled": 0.09 * p**2},
                                 "receiver 1", tmp_path / "time.png")
    assert _is_png(path)
