"""What an acoustics engineer looks at and listens to in radiated pressure records.

Inputs are pressure records on a uniform time grid: ``pressure`` (R, n) in Pa (one row
per receiver; a 1-D record is one receiver) at sample interval ``dt`` s (0.2 ms in this
project: a Nyquist frequency of 2.5 kHz), receiver area weights ``weights`` (R,) in m^2
(summing to 2 pi R^2 on the hemisphere, see fmus/physics/receivers.py) and the air's
characteristic impedance rho0 c0 in Pa s/m. The radiated energy of the records is the
discrete form of E = sum_r dA_r int p_r^2 dt / (rho0 c0),

    E = sum_r w_r sum_n p_r(n)^2 dt / (rho0 c0)   [J],

and levels are in dB re 1 pJ (ENERGY_REFERENCE of fmus/physics/radiation.py).

Contents: one-third-octave bands (IEC 61260-1:2014, base 10) and the energy in each
(Parseval on the zero-padded rfft, brick-wall partition of frequency); the A-weighting
(IEC 61672-1:2013, Annex E) and the A-weighted energy; WAV files of a receiver's
pressure at an audio rate, calibrated (32-bit float, 1.0 = a stated pressure in Pa) and
for listening (16-bit, peak at -1 dBFS); directivity maps over the hemisphere
and band charts (PNG, drawn off-screen with Agg); a band table for Markdown or CSV.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import scipy.fft
import scipy.io.wavfile
import scipy.signal
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from fmus.physics.radiation import ENERGY_REFERENCE, LEVEL_FLOOR

IMPEDANCE = 1.2 * 340.0  # Pa s/m, rho0 c0 of the project's default air
REFERENCE_FREQUENCY = 1000.0  # Hz, f_r of IEC 61260-1 and IEC 61672-1
BAND_RATIO = 10.0 ** 0.1  # G^(1/3) with the base-10 octave ratio G = 10^(3/10)
_NOMINAL_MANTISSAS = (1000, 1250, 1600, 2000, 2500, 3150, 4000, 5000, 6300, 8000)
_RECEIVER_CHUNK = 64  # receivers transformed at a time (bounds the memory of the rfft)
MAP_SPAN = 40.0  # dB shown below the highest level of a directivity map
MAP_PIXELS = 161  # per side of a directivity map's interpolated image
POWER_REFERENCE = 1e-12  # W, of the radiated power's level
POWER_SPAN = 80.0  # dB shown below the highest radiated power level
PRESSURE_ZOOM = 0.05  # s, the pressure panel: the first ring of the plate after the impact
ADDED = 3.0  # dB, a band where control adds more than this is flagged
RESAMPLING_HALF_LENGTH = 40  # resampling filter half-length, in samples of the slower rate
RESAMPLING_BETA = 10.0  # Kaiser window of the resampling filter


# ---------------------------------------------------------------------------- bands


@dataclass(frozen=True)
class ThirdOctaveBands:
    """One-third-octave bands of IEC 61260-1:2014 (base 10), lowest first.

    ``index`` x (B,), exact midband frequencies ``midband`` f_m = 1000 * 10^(x/10) Hz
    (eq. 2 of the standard, odd band number), ``nominal`` midband labels (B,) in Hz
    (Annex E: 25, 31.5, 40, ..., 1000, 1250, ...) and ``edges`` (B + 1,) in Hz:
    band b spans edges[b] <= f < edges[b + 1], edges f_m * 10^(-+1/20) (eq. 4, 5),
    shared exactly by neighbouring bands.
    """

    index: np.ndarray
    midband: np.ndarray
    nominal: np.ndarray
    edges: np.ndarray

    @property
    def lower(self) -> np.ndarray:
        """Lower band-edge frequencies (B,) in Hz."""
        return self.edges[:-1]

    @property
    def upper(self) -> np.ndarray:
        """Upper band-edge frequencies (B,) in Hz."""
        return self.edges[1:]

    def __len__(self) -> int:
        return int(self.index.size)


def nominal_frequency(x: int | np.integer) -> float:
    """Nominal midband frequency in Hz of the base-10 one-third-octave band x
    (IEC 61260-1 Annex E, the R10 preferred numbers: x = 0 is 1000 Hz, -15 is 31.5 Hz)."""
    decade, step = divmod(int(x), 10)
    mantissa = _NOMINAL_MANTISSAS[step]
    return float(mantissa * 10**decade) if decade >= 0 else mantissa / 10 ** (-decade)


def third_octave_bands(low: float = 25.0, high: float = 2000.0) -> ThirdOctaveBands:
    """The one-third-octave bands from the one nearest ``low`` Hz to the one nearest
    ``high`` Hz (nominal or exact midbands both select their band), IEC 61260-1:2014."""
    if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
        raise ValueError(f"need 0 < low <= high (Hz), got low={low!r}, high={high!r}")
    first = round(10.0 * math.log10(low / REFERENCE_FREQUENCY))
    last = round(10.0 * math.log10(high / REFERENCE_FREQUENCY))
    index = np.arange(first, last + 1)
    midband = REFERENCE_FREQUENCY * 10.0 ** (index / 10.0)
    edges = REFERENCE_FREQUENCY * 10.0 ** ((np.arange(first, last + 2) - 0.5) / 10.0)
    nominal = np.array([nominal_frequency(x) for x in index])
    return ThirdOctaveBands(index, midband, nominal, edges)


def highest_band_below(limit: float) -> float:
    """The nominal midband (Hz) of the highest one-third-octave band whose upper edge is at
    or below ``limit`` Hz (e.g. 2000 Hz for a model that keeps frequencies below 2.5 kHz)."""
    return nominal_frequency(math.floor(10.0 * math.log10(limit / REFERENCE_FREQUENCY)
                                        - 0.5 + 1e-9))


def _records(pressure: np.ndarray, dt: float,
             weights: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pressure, dtype=float)
    if p.ndim == 1:
        p = p[np.newaxis, :]
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"pressure must be (R, n) or (n,) with n >= 1, got {p.shape}")
    w = np.broadcast_to(np.asarray(weights, dtype=float), (p.shape[0],))
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
    return p, w


def level_db(energy: np.ndarray | float, reference: float = ENERGY_REFERENCE) -> np.ndarray:
    """10 log10(energy / reference) in dB (re 1 pJ by default), LEVEL_FLOOR for <= 0."""
    e = np.asarray(energy, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 10.0 * np.log10(np.where(e > 0.0, e, np.nan) / reference)
    return np.where(e > 0.0, np.maximum(out, LEVEL_FLOOR), LEVEL_FLOOR)


def receiver_energies(pressure: np.ndarray, dt: float, weights: np.ndarray | float,
                      impedance: float = IMPEDANCE) -> np.ndarray:
    """Energy radiated through each receiver's area, w_r sum_n p_r(n)^2 dt / (rho0 c0),
    (R,) in J; their sum is the broadband energy E."""
    p, w = _records(pressure, dt, weights)
    return w * np.einsum("rn,rn->r", p, p) * dt / impedance


def radiated_power(pressure: np.ndarray, weights: np.ndarray | float,
                   impedance: float = IMPEDANCE) -> np.ndarray:
    """Power through the receivers at each sample, sum_r w_r p_r(n)^2 / (rho0 c0), (n,) in
    W; its sum times dt is the broadband energy E."""
    p, w = _records(pressure, 1.0, weights)
    return np.einsum("r,rn,rn->n", w, p, p, optimize=False) / impedance  # no (R, n) copy


def broadband_energy(pressure: np.ndarray, dt: float, weights: np.ndarray | float,
                     impedance: float = IMPEDANCE) -> float:
    """Radiated energy E = sum_r w_r sum_n p_r(n)^2 dt / (rho0 c0) in J."""
    return float(receiver_energies(pressure, dt, weights, impedance).sum())


def fft_length(n: int, dt: float, resolution: float = 1.0) -> int:
    """The rfft length used here: at least twice the record (zero padding) and a bin
    spacing 1 / (M dt) of at most ``resolution`` Hz, rounded up to a fast length."""
    return scipy.fft.next_fast_len(max(2 * n, math.ceil(1.0 / (resolution * dt))), real=True)


def energy_spectrum(pressure: np.ndarray, dt: float, weights: np.ndarray | float,
                    impedance: float = IMPEDANCE,
                    n_fft: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Radiated energy per frequency bin: frequencies f_k = k / (M dt) (K,) in Hz and
    energies e_k (K,) in J, summing to the broadband energy E (Parseval).

    Each record is zero-padded to M = ``n_fft`` samples (default ``fft_length``) and
    transformed, P_rk = sum_n p_r(n) exp(-2 pi i k n / M); then
    e_k = c_k dt / (M rho0 c0) sum_r w_r |P_rk|^2, with c_k = 1 for the DC bin and, for
    even M, the Nyquist bin, and c_k = 2 for the others (each stands for +-f_k).
    """
    p, w = _records(pressure, dt, weights)
    n = p.shape[1]
    m = fft_length(n, dt) if n_fft is None else int(n_fft)
    if m < n:
        raise ValueError(f"n_fft must be at least the record length {n}, got {m}")
    bins = m // 2 + 1
    power = np.zeros(bins)
    for start in range(0, p.shape[0], _RECEIVER_CHUNK):
        spectra = scipy.fft.rfft(p[start:start + _RECEIVER_CHUNK], n=m, axis=1)
        power += w[start:start + _RECEIVER_CHUNK] @ (spectra.real**2 + spectra.imag**2)
    factor = np.full(bins, 2.0)
    factor[0] = 1.0
    if m % 2 == 0:
        factor[-1] = 1.0
    return np.fft.rfftfreq(m, dt), factor * power * dt / (m * impedance)


@dataclass(frozen=True)
class BandEnergies:
    """Radiated energy per one-third-octave band: ``energy`` (B,) in J for ``bands``,
    ``below`` the lowest band edge (DC included) and ``above`` the highest edge (up to
    Nyquist) in J. energy.sum() + below + above = the broadband energy ``total``."""

    bands: ThirdOctaveBands
    energy: np.ndarray
    below: float
    above: float

    @property
    def total(self) -> float:
        """Broadband energy in J (bands plus both remainders)."""
        return float(self.energy.sum() + self.below + self.above)

    def levels(self) -> np.ndarray:
        """Band levels (B,) in dB re 1 pJ."""
        return level_db(self.energy)


def band_energies(pressure: np.ndarray, dt: float, weights: np.ndarray | float,
                  impedance: float = IMPEDANCE, low: float = 25.0, high: float | None = None,
                  n_fft: int | None = None) -> BandEnergies:
    """Radiated energy in each one-third-octave band from ``low`` to ``high`` Hz, in J.

    An ideal (brick-wall) partition of the energy spectrum (``energy_spectrum``): bin f_k
    belongs to band b when edges[b] <= f_k < edges[b + 1]; no IEC 61260-1 filter shape
    (class 1 filters overlap and leak, this does not). The default ``high`` is the highest
    band whose upper edge is at or below Nyquist, 1 / (2 dt) (2000 Hz at 0.2 ms, the
    2.24 to 2.5 kHz part then counts as ``above``). Bands plus remainders sum to the
    broadband energy to round-off.
    """
    p, _ = _records(pressure, dt, weights)
    return spectrum_bands(*energy_spectrum(p, dt, weights, impedance, n_fft), dt, low, high)


def spectrum_bands(frequency: np.ndarray, energy: np.ndarray, dt: float, low: float = 25.0,
                   high: float | None = None) -> BandEnergies:
    """``band_energies`` of an energy spectrum (``energy_spectrum``: frequencies in Hz,
    energies in J) of records sampled every ``dt`` s."""
    if high is None:
        nyquist = 0.5 / dt
        high = REFERENCE_FREQUENCY * 10.0 ** (math.floor(
            10.0 * math.log10(nyquist / REFERENCE_FREQUENCY) - 0.5 + 1e-9) / 10.0)
    bands = third_octave_bands(low, high)
    slot = np.searchsorted(bands.edges, frequency, side="right")  # 0: below, B + 1: above
    sums = np.bincount(slot, weights=energy, minlength=len(bands) + 2)
    return BandEnergies(bands, sums[1:-1], float(sums[0]), float(sums[-1]))


# ---------------------------------------------------------------------------- A-weighting


def _a_weighting_poles() -> tuple[float, float, float, float]:
    """f1, f2, f3, f4 in Hz of IEC 61672-1:2013 Annex E (eq. E.1 to E.5): about 20.60,
    107.7, 737.9 and 12194 Hz, from f_r = 1 kHz, f_L = 10^1.5, f_H = 10^3.9, f_A = 10^2.45 Hz."""
    fr, fl, fh, d = REFERENCE_FREQUENCY, 10.0**1.5, 10.0**3.9, math.sqrt(0.5)
    b = (fr**2 + fl**2 * fh**2 / fr**2 - d * (fl**2 + fh**2)) / (1.0 - d)
    c = fl**2 * fh**2
    root = math.sqrt(b * b - 4.0 * c)
    fa = 10.0**2.45
    return (math.sqrt((-b - root) / 2.0), (3.0 - math.sqrt(5.0)) / 2.0 * fa,
            (3.0 + math.sqrt(5.0)) / 2.0 * fa, math.sqrt((-b + root) / 2.0))


A_WEIGHTING_POLES = _a_weighting_poles()  # Hz


def _a_response_squared(f: np.ndarray) -> np.ndarray:
    f1, f2, f3, f4 = A_WEIGHTING_POLES
    f2s = np.asarray(f, dtype=float) ** 2
    return (f4**2 * f2s**2) ** 2 / ((f2s + f1**2) ** 2 * (f2s + f2**2) * (f2s + f3**2)
                                    * (f2s + f4**2) ** 2)


def a_weighting_power(f: np.ndarray | float) -> np.ndarray:
    """A-weighting as a power factor 10^(A(f)/10) (0 at f = 0), f in Hz."""
    return _a_response_squared(np.abs(f)) / _a_response_squared(np.array(REFERENCE_FREQUENCY))


def a_weighting(f: np.ndarray | float) -> np.ndarray:
    """A-weighting A(f) in dB at frequencies f in Hz (-inf at 0), IEC 61672-1:2013 eq. E.6.

    The analytic formula 20 lg[f4^2 f^4 / ((f^2 + f1^2) (f^2 + f2^2)^(1/2) (f^2 + f3^2)^(1/2)
    (f^2 + f4^2))] - A_1000, with A_1000 taken from the formula itself (-1.9997 dB, the
    standard rounds it to -2.000) so that A(1000) = 0 exactly. Table 3 of the standard is
    this formula at the exact base-10 midband frequencies, rounded to 0.1 dB; at the
    nominal frequencies the formula differs from it by up to 0.28 dB (16 Hz).
    """
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(a_weighting_power(f))


def a_weighted_energy(pressure: np.ndarray, dt: float, weights: np.ndarray | float,
                      impedance: float = IMPEDANCE, n_fft: int | None = None) -> float:
    """A-weighted broadband radiated energy in J: sum_k 10^(A(f_k)/10) e_k over the energy
    spectrum e_k of ``energy_spectrum`` (the weighting applied as a power factor)."""
    return spectrum_a_weighted(*energy_spectrum(pressure, dt, weights, impedance, n_fft))


def spectrum_a_weighted(frequency: np.ndarray, energy: np.ndarray) -> float:
    """``a_weighted_energy`` of an energy spectrum (frequencies in Hz, energies in J), J."""
    return float(a_weighting_power(frequency) @ energy)


# ---------------------------------------------------------------------------- sound files


def _resampling_ratio(dt: float, rate: int) -> tuple[int, int]:
    """(up, down) with rate = (up / down) / dt exactly (5000 Hz -> 44100 Hz: 441/50)."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
    if isinstance(rate, bool) or int(rate) != rate or rate < 1:
        raise ValueError(f"rate must be a positive integer (Hz), got {rate!r}")
    source = Fraction(1.0 / dt).limit_denominator(1000)
    if abs(float(source) * dt - 1.0) > 1e-9:
        raise ValueError(f"the sampling rate 1/dt = {1.0 / dt!r} Hz is not a simple rational")
    ratio = Fraction(int(rate)) / source
    return ratio.numerator, ratio.denominator


def audio_samples(pressure: np.ndarray, dt: float, rate: int = 44100) -> np.ndarray:
    """One receiver's pressure record (n,) in Pa, sampled at ``dt`` s, resampled to
    ``rate`` Hz (Pa).

    By scipy.signal.resample_poly with the exact rational up/down = rate * dt and a
    longer anti-aliasing FIR than its default (Kaiser beta 10, +-40 samples of the
    slower rate: energy gain flat to 1e-5 up to 0.92 of the lower Nyquist, where the
    default's ripple reaches 4e-3), so the band below the record's Nyquist keeps its
    energy, sum y^2 / rate = sum p^2 dt."""
    p = np.asarray(pressure, dtype=float)
    if p.ndim != 1 or p.size < 1:
        raise ValueError(f"pressure must be one receiver's record (n,), got shape {p.shape}")
    up, down = _resampling_ratio(dt, rate)
    if (up, down) == (1, 1):
        return p
    most = max(up, down)
    taps = scipy.signal.firwin(2 * RESAMPLING_HALF_LENGTH * most + 1, 1.0 / most,
                               window=("kaiser", RESAMPLING_BETA))
    return scipy.signal.resample_poly(p, up, down, window=taps)


LISTENING_PEAK_DBFS = -1.0  # dB re full scale: the listening file's peak
_FULL_SCALES = (1.0, 2.0, 5.0)  # Pa, times powers of ten: the calibrated files' scales


@dataclass(frozen=True)
class ComparisonWavs:
    """The two WAV files of a comparison (uncontrolled, ``gap`` s of silence, controlled):
    ``calibrated``, 32-bit float with 1.0 = ``scale_pa`` Pa (in its name; never
    clipping), and ``listening``, 16-bit with its peak at LISTENING_PEAK_DBFS and the
    same ``gain`` (full scale per Pa) over both halves, so the reduction is heard."""

    calibrated: Path
    listening: Path
    scale_pa: float
    gain: float
    gap_s: float


def calibrated_scale(peak: float) -> float:
    """The smallest full scale (Pa) of 1, 2 or 5 times a power of ten above ``peak`` (Pa)."""
    if not (math.isfinite(peak) and peak > 0.0):
        raise ValueError(f"peak must be a finite pressure > 0 Pa, got {peak!r}")
    decade = 10.0 ** math.floor(math.log10(peak))
    return next(m * decade * ten for ten in (1.0, 10.0) for m in _FULL_SCALES
                if m * decade * ten > peak)


def write_comparison_wavs(stem: str | Path, uncontrolled: np.ndarray, controlled: np.ndarray,
                          dt: float, rate: int = 44100, gap: float = 0.5) -> ComparisonWavs:
    """Write the uncontrolled record, ``gap`` s of silence, then the controlled record
    (each (n,) in Pa at ``dt`` s, resampled by ``audio_samples``) to
    ``{stem}-calibrated-{scale}Pa.wav`` and ``{stem}-listening.wav``."""
    if not (math.isfinite(gap) and gap >= 0.0):
        raise ValueError(f"gap must be a finite number >= 0 s, got {gap!r}")
    silence = np.zeros(round(gap * rate))
    pascals = np.concatenate([audio_samples(uncontrolled, dt, rate), silence,
                              audio_samples(controlled, dt, rate)])
    peak = float(np.max(np.abs(pascals)))
    scale = calibrated_scale(peak)
    calibrated = Path(f"{stem}-calibrated-{scale:g}Pa.wav")
    scipy.io.wavfile.write(calibrated, int(rate), (pascals / scale).astype(np.float32))
    gain = 10.0 ** (LISTENING_PEAK_DBFS / 20.0) / peak
    listening = Path(f"{stem}-listening.wav")
    pcm = np.round(pascals * gain * 32767.0).astype(np.int16)
    scipy.io.wavfile.write(listening, int(rate), pcm)
    return ComparisonWavs(calibrated, listening, scale, gain, gap)


# ---------------------------------------------------------------------------- figures


_AZIMUTH_LABELS = (("0° (+x)", (1.04, 0.0), "left"), ("90° (+y)", (0.0, 1.07), "center"),
                   ("180°", (-1.04, 0.0), "right"), ("270°", (0.0, -1.07), "center"))


FIGURE_DPI = 120
PNG_COMPRESSION = 1  # zlib level of the PNG files: faster than the default (6), files larger


def save_figure(figure: Figure, path: str | Path) -> Path:
    """Write ``figure`` as a PNG at FIGURE_DPI. Its layout engine (if any: constrained
    layout) is run once at that resolution and then fixed, so that printing draws the
    figure once (savefig would otherwise draw it twice: to lay it out, then to render it)."""
    path = Path(path)
    FigureCanvasAgg(figure)
    engine = figure.get_layout_engine()
    if engine is not None:
        figure.set_dpi(FIGURE_DPI)
        engine.execute(figure)
        figure.set_layout_engine(None)
    figure.savefig(path, dpi=FIGURE_DPI, pil_kwargs={"compress_level": PNG_COMPRESSION})
    return path


def fixed_layout(figure: Figure, left: float, bottom: float, right: float, top: float,
                 gap: float = 0.0) -> None:
    """Place the figure's grid of subplots with fixed margins: ``left``, ``bottom``,
    ``right`` and ``top`` in inches from the figure's edges and ``gap`` inches between
    neighbouring axes (for a figure of known content, in place of constrained layout,
    which costs about as much as drawing it)."""
    width, height = figure.get_size_inches()
    spec = figure.axes[0].get_subplotspec()
    assert spec is not None, "the figure's axes are subplots"
    rows, columns = spec.get_gridspec().get_geometry()
    axes_width = (width - left - right - gap * (columns - 1)) / columns
    axes_height = (height - bottom - top - gap * (rows - 1)) / rows
    figure.subplots_adjust(left=left / width, bottom=bottom / height, right=1.0 - right / width,
                           top=1.0 - top / height, wspace=gap / axes_width,
                           hspace=gap / axes_height)


def hemisphere_centre(positions: np.ndarray) -> np.ndarray:
    """Least-squares centre (3,) in m of points (R >= 4, 3) on a sphere:
    |x|^2 = 2 x . c + (a^2 - |c|^2), linear in c."""
    x = np.asarray(positions, dtype=float)
    design = np.column_stack([2.0 * x, np.ones(len(x))])
    solution, *_ = np.linalg.lstsq(design, np.einsum("ri,ri->r", x, x), rcond=None)
    return solution[:3]


def equal_area_projection(positions: np.ndarray,
                          centre: Sequence[float] | np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Lambert azimuthal equal-area view from above of receivers (R, 3) in m on a
    hemisphere about ``centre`` (default: fitted, ``hemisphere_centre``): X, Y (R,) in the
    unit disc, radius sqrt(2) sin(theta / 2) for the polar angle theta from the zenith
    (1 at the rim, theta = 90 deg), at the azimuth from +x toward +y. Equal areas on the
    hemisphere are equal areas on the disc."""
    x = np.asarray(positions, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"positions must be (R, 3) in m, got shape {x.shape}")
    r = directions(x, centre)
    theta = np.arccos(np.clip(r[:, 2], -1.0, 1.0))
    radius = math.sqrt(2.0) * np.sin(theta / 2.0)
    azimuth = np.arctan2(r[:, 1], r[:, 0])
    return radius * np.cos(azimuth), radius * np.sin(azimuth)


def directions(positions: np.ndarray,
               centre: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """Unit vectors (R, 3) from ``centre`` (default: fitted) to receivers (R, 3) in m."""
    x = np.asarray(positions, dtype=float)
    if centre is None:
        centre = hemisphere_centre(x) if len(x) >= 4 else [*x[:, :2].mean(0), 0.0]
    r = x - np.asarray(centre, dtype=float)
    return r / np.linalg.norm(r, axis=1)[:, None]


def disc_image(positions: np.ndarray, values: np.ndarray,
               centre: Sequence[float] | np.ndarray | None = None,
               pixels: int = MAP_PIXELS) -> np.ndarray:
    """``values`` at receivers (R >= 4, 3) interpolated over the hemisphere (a thin-plate
    spline in the directions, exact at the receivers) on a ``pixels`` square image of
    the equal-area disc (rows from y = -1 up; NaN outside the disc)."""
    from scipy.interpolate import RBFInterpolator

    axis = np.linspace(-1.0, 1.0, pixels)
    gx, gy = np.meshgrid(axis, axis)
    rho = np.hypot(gx, gy)
    inside = rho <= 1.0
    theta = 2.0 * np.arcsin(np.minimum(rho[inside], 1.0) / math.sqrt(2.0))
    azimuth = np.arctan2(gy[inside], gx[inside])
    wanted = np.column_stack([np.sin(theta) * np.cos(azimuth), np.sin(theta) * np.sin(azimuth),
                              np.cos(theta)])
    image = np.full(gx.shape, np.nan)
    image[inside] = RBFInterpolator(directions(positions, centre), values,
                                    kernel="thin_plate_spline")(wanted)
    return image


def directivity_maps(positions: np.ndarray, weights: np.ndarray,
                     energies: Mapping[str, np.ndarray], path: str | Path,
                     title: str = "", centre: Sequence[float] | None = None,
                     span: float = MAP_SPAN) -> Path:
    """PNG of the radiated energy per unit area over the hemisphere, one panel per label
    (e.g. uncontrolled beside controlled) on a common colour scale; return the path.

    ``energies`` maps a label to the energy through each receiver (R,) in J (e.g.
    ``receiver_energies``); drawn is E_r / w_r in dB re 1 pJ/m^2 on the Lambert
    equal-area projection seen from above (``equal_area_projection``: zenith at the
    centre, rim at radius 1, rings at 30 and 60 deg), interpolated smoothly over the
    hemisphere (``disc_image``; receivers as dots). The scale spans ``span`` dB below the
    highest level of all panels.
    """
    if not energies:
        raise ValueError("energies must name at least one set of receiver energies")
    w = np.asarray(weights, dtype=float)
    if not np.all(w > 0.0):
        raise ValueError("weights must be > 0 m^2 to give an energy per area")
    x, y = equal_area_projection(positions, centre)
    levels = {label: level_db(np.asarray(e, dtype=float) / w) for label, e in energies.items()}
    top = max(float(level.max()) for level in levels.values())
    vmax = 5.0 * math.ceil(top / 5.0)
    vmin = vmax - span
    figure = Figure(figsize=(4.2 * len(levels) + 1.2, 4.6))
    axes = figure.subplots(1, len(levels), squeeze=False)[0]
    fixed_layout(figure, left=0.04, bottom=0.31, right=1.17, top=0.62, gap=0.1)
    width, height = figure.get_size_inches()
    scale = figure.add_axes((1.0 - 0.75 / width, 0.24 / height, 0.21 / width, 4.01 / height))
    smooth = len(x) >= 4
    ring = np.linspace(0.0, 2.0 * math.pi, 361)
    image = None
    for ax, (label, level) in zip(axes, levels.items(), strict=True):
        shown = np.clip(level, vmin, vmax)
        if smooth:
            picture = np.clip(disc_image(positions, level, centre), vmin, vmax)
            image = ax.imshow(picture, extent=(-1.0, 1.0, -1.0, 1.0), origin="lower",
                              cmap="viridis", vmin=vmin, vmax=vmax, interpolation="bilinear")
            image.set_clip_path(Circle((0.0, 0.0), 1.0, transform=ax.transData))
        scatter = ax.scatter(x, y, c=shown, s=2 if smooth else 40,
                             cmap="viridis", vmin=vmin, vmax=vmax, linewidths=0)
        image = image if image is not None else scatter
        for angle in (30.0, 60.0, 90.0):
            rho = math.sqrt(2.0) * math.sin(math.radians(angle) / 2.0)
            ax.plot(rho * np.cos(ring), rho * np.sin(ring), linewidth=0.6,
                    color="white" if angle < 90.0 else "black")
            ax.annotate(f"θ {angle:.0f}°", (rho * math.cos(-1.0), rho * math.sin(-1.0)),
                        fontsize=7, color="white" if angle < 90.0 else "black")
        for text, xy, align in _AZIMUTH_LABELS:
            ax.annotate(text, xy, fontsize=8, ha=align, va="center")
        total = float(np.sum(energies[label]))
        ax.set_title(f"{label}: {float(level_db(total)):.1f} dB re 1 pJ", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlim(-1.3, 1.3)
        ax.set_ylim(-1.15, 1.15)
        ax.set_axis_off()
    assert image is not None, "energies name at least one set"
    figure.colorbar(image, cax=scale, label="energy per area (dB re 1 pJ/m²)", extend="min")
    if title:
        figure.suptitle(title)
    return save_figure(figure, path)


def directivity_map(positions: np.ndarray, weights: np.ndarray, receiver_energy: np.ndarray,
                    path: str | Path, title: str = "",
                    centre: Sequence[float] | None = None, span: float = MAP_SPAN) -> Path:
    """PNG of one set of receiver energies (R,) in J over the hemisphere, in dB re
    1 pJ/m^2 (see ``directivity_maps``); return the path."""
    return directivity_maps(positions, weights, {title or "energy": receiver_energy}, path,
                            centre=centre, span=span)


def band_table(centres: np.ndarray,
               energies_by_label: Mapping[str, np.ndarray]) -> tuple[list[str], list[tuple]]:
    """Header and rows of a band table: (nominal centre in Hz, level in dB re 1 pJ of each
    label, ..., last label minus first in dB) per band; with one label no difference.
    ``energies_by_label`` maps a label to band energies (B,) in J, in column order."""
    labels = list(energies_by_label)
    if not labels:
        raise ValueError("energies_by_label must hold at least one label")
    centres = np.asarray(centres, dtype=float)
    levels = [level_db(np.asarray(energies_by_label[label], dtype=float)) for label in labels]
    if any(level.shape != centres.shape for level in levels):
        raise ValueError("every label needs one energy per band centre")
    header = ["band (Hz)"] + [f"{label} (dB re 1 pJ)" for label in labels]
    columns = [centres, *levels]
    if len(labels) > 1:
        header.append(f"{labels[-1]} - {labels[0]} (dB)")
        columns.append(levels[-1] - levels[0])
    rows = [tuple(float(column[b]) for column in columns) for b in range(centres.size)]
    return header, rows


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[float]],
                   digits: int = 1) -> str:
    """A Markdown table of ``band_table`` output: the first column as a band label
    (31.5, 1000), the others with ``digits`` decimals."""
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for row in rows:
        cells = [f"{row[0]:g}"] + [f"{value:.{digits}f}" for value in row[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def band_plot(centres: np.ndarray, energies_by_label: Mapping[str, np.ndarray],
              path: str | Path, title: str = "", note: str = "") -> Path:
    """PNG bar chart of one-third-octave band levels in dB re 1 pJ, bars grouped per band
    (nominal ``centres`` in Hz), one colour per label (e.g. uncontrolled, controlled), the
    bands where the last label adds more than ADDED dB to the first marked with the
    difference; ``note`` (e.g. the band the model resolves) under the title."""
    _, rows = band_table(centres, energies_by_label)
    labels = list(energies_by_label)
    levels = np.array([row[1:1 + len(labels)] for row in rows]).reshape(len(rows), len(labels))
    shown = levels[levels > LEVEL_FLOOR]
    top = 10.0 * math.ceil(shown.max() / 10.0) if shown.size else 0.0
    floor = 10.0 * math.floor(shown.min() / 10.0) - 10.0 if shown.size else -10.0
    floor = max(floor, top - 100.0)
    figure = Figure(figsize=(max(6.0, 0.45 * len(rows) + 2.0), 4.0))
    ax = figure.subplots()
    fixed_layout(figure, left=0.62, bottom=0.71 if len(rows) > 12 else 0.48, right=0.05,
                 top=0.26 if not note else 0.5)
    place = np.arange(len(rows))
    width = 0.8 / len(labels)
    for j, label in enumerate(labels):
        ax.bar(place + (j - (len(labels) - 1) / 2.0) * width,
               np.maximum(levels[:, j], floor) - floor, width, bottom=floor, label=label)
    for centre, added in added_bands(centres, energies_by_label):
        j = int(np.flatnonzero(np.asarray(centres) == centre)[0])
        ax.annotate(f"+{added:.0f} dB", (place[j], min(float(levels[j].max()), top) + 1.0),
                    ha="center", va="bottom", fontsize=7, color="C3", rotation=90)
    ax.plot([], [], "s", color="C3", markersize=4,
            label=f"+N dB: control adds more than {ADDED:g} dB")
    ax.set_xticks(place, [f"{row[0]:g}" for row in rows], rotation=90 if len(rows) > 12 else 0)
    ax.set_xlabel("one-third-octave band (Hz)")
    ax.set_ylabel("energy (dB re 1 pJ)")
    ax.set_ylim(floor, top + 12.0)
    ax.grid(axis="y", linewidth=0.4)
    ax.legend(fontsize=8)
    if title or note:
        ax.set_title("\n".join(t for t in (title, note) if t), fontsize=9 if note else None)
    return save_figure(figure, path)


def time_figure(dt: float, pressure: Mapping[str, np.ndarray], power: Mapping[str, np.ndarray],
                receiver: str, path: str | Path, title: str = "",
                zoom: float = PRESSURE_ZOOM) -> Path:
    """PNG of one receiver's pressure (Pa, first ``zoom`` s) and the radiated power (dB re
    1 pW, whole record) against time from the record's start (s), one line per label
    (e.g. uncontrolled, controlled) on each axis; ``receiver`` names where it is heard."""
    figure = Figure(figsize=(9.0, 6.5))
    axes = figure.subplots(2, 1)
    fixed_layout(figure, left=0.9, bottom=0.5, right=0.15, top=0.62, gap=0.75)
    styles = ({"linewidth": 1.0}, {"linewidth": 0.9, "alpha": 0.85})
    for (label, p), style in zip(pressure.items(), styles * len(pressure), strict=False):
        t = np.arange(p.size) * dt
        keep = t <= zoom
        axes[0].plot(t[keep], p[keep], label=label, **style)
    levels = {label: 10.0 * np.log10(np.maximum(w, 1e-300) / POWER_REFERENCE)
              for label, w in power.items()}
    top = max(float(level.max()) for level in levels.values())
    for (label, level), style in zip(levels.items(), styles * len(levels), strict=False):
        axes[1].plot(np.arange(level.size) * dt, level, label=label, **style)
    axes[0].set(xlabel="time (s)", ylabel="pressure (Pa)",
                title=f"pressure at {receiver}, first {zoom:g} s")
    axes[1].set(xlabel="time (s)", ylabel="radiated power\n(dB re 1 pW)",
                title="power radiated through the receivers' hemisphere",
                ylim=(10.0 * math.floor((top - POWER_SPAN) / 10.0), 10.0 * math.ceil(top / 10.0)))
    for ax in axes:
        ax.grid(linewidth=0.4)
        ax.legend(fontsize=8, loc="upper right")
    if title:
        figure.suptitle(title)
    return save_figure(figure, path)


def added_bands(centres: np.ndarray, energies_by_label: Mapping[str, np.ndarray],
                threshold: float = ADDED) -> list[tuple[float, float]]:
    """The bands (nominal Hz) where the last label's energy exceeds the first's by more
    than ``threshold`` dB, with that difference (dB): where control adds sound."""
    energies = [np.asarray(e, dtype=float) for e in energies_by_label.values()]
    added = level_db(energies[-1]) - level_db(energies[0])
    return [(float(c), float(d)) for c, d in zip(centres, added, strict=True) if d > threshold]
