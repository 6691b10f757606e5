"""The radiated energy as a function of the active-force record: channels and quadratic form.

The record x_j (N), j = 0..N-1, is linear between the grid points t_n = t_0 + n T. A
channel c is one pressure signal sampled once per grid interval, e_c(n) = d_c(n) +
sum_j h_c(n - j) x_j in Pa (primary d_c, secondary path h_c in Pa/N); with weights w_c
(J/Pa^2) the energy of the whole event is E(x) = sum_c w_c sum_n e_c(n)^2 = e0 + 2 b.x +
x'Tx in J, T symmetric Toeplitz (circulant with ``periodic``: the record repeats every N
samples), kept per receiver. Derivation: docs/physics/control.md ("The cost").
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
import scipy.fft
from scipy.fft import next_fast_len

_CHUNK = 128  # channels transformed at once


@dataclass(frozen=True)
class Channels:
    """Primary pressures (C, M) in Pa, secondary paths (C, L) in Pa/N, weights (C,) in
    J/Pa^2 and the receiver (0-based) of each channel (C,). Primary and path may be
    ``ChannelRecords``, given a chunk of channels at a time (``PathSpectra`` reads them
    so; ``errors`` needs them whole)."""

    primary: np.ndarray | ChannelRecords
    path: np.ndarray | ChannelRecords
    weights: np.ndarray
    receiver: np.ndarray

    def __post_init__(self) -> None:
        count = np.shape(self.primary)[0]
        for name in ("path", "weights", "receiver"):
            if np.shape(getattr(self, name))[0] != count:
                raise ValueError(f"channels: {name} has {np.shape(getattr(self, name))[0]} "
                                 f"channels, primary has {count}")
        if len(np.shape(self.primary)) != 2 or len(np.shape(self.path)) != 2:
            raise ValueError("channels: primary and path must be 2-D (channels, samples)")

    @property
    def receivers(self) -> int:
        """Number of receivers (groups of channels)."""
        return int(np.max(self.receiver)) + 1

    def errors(self, x: np.ndarray) -> np.ndarray:
        """e_c(n) = d_c(n) + (h_c * x)(n) over the whole horizon, (C, H) in Pa (explicit)."""
        x = np.asarray(x, dtype=float)
        horizon = max(self.primary.shape[1], self.path.shape[1] + x.size - 1)
        e = np.zeros((self.primary.shape[0], horizon))
        e[:, :self.primary.shape[1]] = np.asarray(self.primary)
        for c, h in enumerate(np.asarray(self.path)):
            e[c, :h.size + x.size - 1] += np.convolve(h, x)
        return e

    def receiver_energy(self, x: np.ndarray) -> np.ndarray:
        """Energy per receiver (R,) in J, by explicit time-domain sums."""
        per_channel = self.weights * np.sum(self.errors(x) ** 2, axis=1)
        return np.bincount(self.receiver, per_channel, minlength=self.receivers)

    def energy(self, x: np.ndarray) -> float:
        """Radiated energy E(x) in J, by explicit time-domain sums."""
        return float(np.sum(self.receiver_energy(x)))


@dataclass(frozen=True)
class QuadraticForm:
    """E(x) = e0 + 2 b.x + x'Tx, kept per receiver: ``r`` (R, N) the first column of each
    receiver's T (J/N^2), ``b`` (R, N) in J/N, ``e0`` (R,) in J. ``periodic``: T circulant."""

    r: np.ndarray
    b: np.ndarray
    e0: np.ndarray
    periodic: bool = False

    @classmethod
    def from_channels(cls, channels: Channels, length: int,
                      periodic: bool = False) -> QuadraticForm:
        """The form of a record of ``length`` samples (N) on ``channels``."""
        return PathSpectra(channels, length, periodic).form(channels.primary)

    @property
    def length(self) -> int:
        """Record length N (samples)."""
        return self.r.shape[1]

    @cached_property
    def column(self) -> np.ndarray:
        """First column of the total T (the sum over receivers), J/N^2."""
        return self.r.sum(axis=0)

    @cached_property
    def linear(self) -> np.ndarray:
        """The total b (the sum over receivers), J/N."""
        return self.b.sum(axis=0)

    @cached_property
    def operator(self) -> Toeplitz:
        """The total T as an operator."""
        return Toeplitz(self.column, self.periodic)

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """T x (J/N) for the total energy."""
        return self.operator(np.asarray(x, dtype=float))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """dE/dx = 2 (T x + b) in J/N."""
        return 2.0 * (self.matvec(x) + self.linear)

    def receiver_energy(self, x: np.ndarray) -> np.ndarray:
        """Energy per receiver (R,) in J: e0 + 2 b.x + x'Tx through x's autocorrelation."""
        return self.receiver_energies(np.asarray(x, dtype=float)[None, :])[0]

    def receiver_energies(self, records: np.ndarray) -> np.ndarray:
        """Energy per receiver (K, R) in J of K records (K, N) at once."""
        x = np.asarray(records, dtype=float)
        n = self.length
        if self.periodic:
            xf = np.fft.rfft(x, axis=1)
            lag_weight = np.fft.irfft(xf * xf.conj(), n, axis=1)  # circular sum_j x_j x_(j+tau)
        else:
            size = _fft_size(2 * n)
            xf = np.fft.rfft(x, size, axis=1)
            lag_weight = np.fft.irfft(xf * xf.conj(), size, axis=1)[:, :n]
            lag_weight[:, 1:] *= 2.0
        return self.e0 + 2.0 * (x @ self.b.T) + lag_weight @ self.r.T

    def energy(self, x: np.ndarray) -> float:
        """Radiated energy E(x) in J."""
        return float(np.sum(self.receiver_energy(x)))

    def largest_eigenvalue(self) -> float:
        """lambda_max of the total T (J/N^2), or an upper bound of it. The eigenvalues of T
        lie within the range of its symbol S(w) = r0 + 2 sum_tau r(tau) cos(w tau); for a
        circulant T they are S at w = 2 pi k / N (exact). Otherwise S is sampled every
        2 pi / (64 N); by Bernstein's inequality it cannot exceed the largest sampled |S|
        by more than a factor 1 / (1 - pi / 64) between the samples."""
        r = self.column
        if self.periodic:
            return float(np.max(np.fft.rfft(r).real))
        size = _fft_size(64 * r.size)
        symbol = 2.0 * np.fft.rfft(r, size).real - r[0]
        return float(np.max(np.abs(symbol))) / (1.0 - np.pi / 64.0)

    def step_bound(self) -> float:
        """The LMS stability bound 2 / lambda_max(T) in N^2/J, for x <- x - alpha (T x + b)
        (from ``largest_eigenvalue``: a step below it is stable)."""
        return 2.0 / self.largest_eigenvalue()

    def trace_bound(self) -> float:
        """The thesis's eq. 2.46 in this form: 1 / trace(T) = 1 / (N sum_c w_c sum_i h_c(i)^2),
        N^2/J, a sufficient bound, smaller than ``step_bound`` by lambda_max / (2 trace)."""
        return 1.0 / (self.length * float(self.column[0]))


class PathSpectra:
    """The secondary paths of ``channels`` transformed once for records of ``length``
    samples (N): the receivers' T and the form of any primary (C, M') on the same
    channels with M' no longer than ``horizon`` (M, samples; the channels' own primary
    length by default) (``form``).

    The spectra are of length S >= max(M, L + N - 1) (circular correlations at lags
    0..N-1 equal the linear ones); ``periodic`` folds paths and primaries to N. With
    ``held`` they are kept: C (S/2 + 1) complex values (full size, 5130 channels: about
    410 MB); without, each form transforms the paths again a chunk at a time (the paths
    may then be ``ChannelRecords``, read a chunk at a time), and nothing of the size of
    the channels is held."""

    def __init__(self, channels: Channels, length: int, periodic: bool = False,
                 horizon: int | None = None, held: bool = True) -> None:
        if length < 1:
            raise ValueError(f"record length must be >= 1 sample, got {length}")
        self.length, self.periodic = int(length), periodic
        self._paths = fold(np.asarray(channels.path), length) if periodic else channels.path
        self.horizon = channels.primary.shape[1] if horizon is None else int(horizon)  # M
        self.size = length if periodic else _fft_size(
            max(self.horizon, self._paths.shape[1] + length - 1))
        self.receivers = channels.receivers
        # receiver order: each receiver's weighted spectra are summed, then transformed back once
        self._order = np.argsort(channels.receiver, kind="stable")
        self._receiver = channels.receiver
        self._weights = channels.weights
        self._spectra = [self._transformed(rows) for rows in self._chunks()] if held else None
        self.r = self._correlate(lambda k, rows, w, hf: w * (hf * hf.conj()).real)
        if held:
            del self._paths  # transformed: the paths themselves are not kept

    def _transformed(self, rows: np.ndarray) -> np.ndarray:
        """The rfft of length S of the paths of channel ``rows``, (rows, S/2 + 1) in Pa/N."""
        return scipy.fft.rfft(_rows(self._paths, rows), self.size)

    def _chunks(self) -> Iterator[np.ndarray]:
        """The channel rows, in receiver order, ``_CHUNK`` at a time."""
        return (self._order[start:start + _CHUNK]
                for start in range(0, self._order.size, _CHUNK))

    def _correlate(self, spectrum: Callable[[int, np.ndarray, np.ndarray, np.ndarray],
                                            np.ndarray]) -> np.ndarray:
        """Per receiver (R, N): lags 0..N-1 of irfft(sum_c spectrum(k, rows, w_c, H_c)) over
        the chunks k of channel rows."""
        out = np.zeros((self.receivers, self.length))
        for k, rows in enumerate(self._chunks()):
            hf = self._transformed(rows) if self._spectra is None else self._spectra[k]
            group = self._receiver[rows]
            first = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
            summed = np.add.reduceat(spectrum(k, rows, self._weights[rows, None], hf), first,
                                     axis=0)
            out[group[first]] += scipy.fft.irfft(summed, self.size)[:, :self.length]
        return out

    def _records(self, primary: np.ndarray | ChannelRecords) -> np.ndarray | ChannelRecords:
        """Primary pressures (C, M') checked against the horizon (folded if ``periodic``)."""
        if isinstance(primary, np.ndarray) or not hasattr(primary, "rows"):
            primary = (fold(primary, self.length)  # type: ignore[arg-type]  # any array-like
                       if self.periodic else np.asarray(primary))
        elif self.periodic:
            raise ValueError("a periodic form needs the primary records whole (to fold them)")
        if not self.periodic and primary.shape[1] > self.horizon:
            raise ValueError(f"primary of {primary.shape[1]} samples is longer than the "
                             f"{self.horizon} the path spectra were made for")
        return primary

    def transform(self, primary: np.ndarray | ChannelRecords) -> PrimarySpectra:
        """Primary pressures (C, M') in Pa transformed for ``form``: held (about 370 MB at
        full size), so that one primary's form on several control points' paths (any
        PathSpectra of the same channels, length, horizon and size) transforms it once."""
        d = self._records(primary)
        chunks, energy = [], np.zeros(d.shape[0])
        for rows in self._chunks():
            records = _rows(d, rows)
            chunks.append(scipy.fft.rfft(records, self.size))
            energy[rows] = np.einsum("cm,cm->c", records, records)
        return PrimarySpectra(self.size, chunks, energy)

    def form(self, primary: np.ndarray | ChannelRecords | PrimarySpectra,
             played: np.ndarray | None = None) -> QuadraticForm:
        """The form on primary pressures (C, M') in Pa (whole, or a chunk at a time), or on
        their ``transform``; with a record ``played`` (N,) in N, on the primary (records)
        less the paths' response h * x to it (its e0 by Parseval)."""
        if played is None:
            transformed = primary if isinstance(primary, PrimarySpectra) \
                else self.transform(primary)
            if transformed.size != self.size or len(transformed.chunks) != -(
                    -self._order.size // _CHUNK):
                raise ValueError("primary spectra of another size or channels than the paths'")
            per_channel = transformed.energy
            b = self._correlate(lambda k, rows, w, hf: w * transformed.chunks[k] * hf.conj())
        else:
            d = self._records(primary)  # type: ignore[arg-type]  # records, with played
            xf = scipy.fft.rfft(np.asarray(played, dtype=float), self.size)
            half = np.full(xf.size, 2.0)  # each rfft bin's share of the full spectrum
            half[0] = 1.0
            if self.size % 2 == 0:
                half[-1] = 1.0
            per_channel = np.zeros(d.shape[0])

            def cross(k: int, rows: np.ndarray, w: np.ndarray, hf: np.ndarray) -> np.ndarray:
                df = scipy.fft.rfft(_rows(d, rows), self.size) - hf * xf
                per_channel[rows] = (np.abs(df) ** 2 @ half) / self.size
                return w * df * hf.conj()

            b = self._correlate(cross)
        e0 = np.bincount(self._receiver, self._weights * per_channel, minlength=self.receivers)
        return QuadraticForm(self.r, b, e0, self.periodic)


@dataclass(frozen=True)
class PrimarySpectra:
    """Primary pressures as ``PathSpectra.transform`` makes them: ``chunks`` the rfft of
    length ``size`` (S) of the channels in receiver order, a chunk of them at a time
    (Pa), and ``energy`` sum_n d_c(n)^2 per channel (C,) in Pa^2."""

    size: int
    chunks: list[np.ndarray]
    energy: np.ndarray


class Toeplitz:
    """The symmetric Toeplitz (or, ``periodic``, circulant) matrix T of first ``column``
    as an operator: ``T(x)`` is T x by FFT through a circulant embedding whose spectrum
    is computed once."""

    def __init__(self, column: np.ndarray, periodic: bool = False) -> None:
        column = np.asarray(column, dtype=float)
        self.size = column.size
        if periodic:
            embedding = column
        else:
            embedding = np.zeros(_fft_size(2 * self.size - 1))
            embedding[:self.size] = column
            embedding[embedding.size - self.size + 1:] = column[:0:-1]
        self._length = embedding.size
        self._spectrum = np.fft.rfft(embedding)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        product = np.fft.irfft(self._spectrum * np.fft.rfft(x, self._length), self._length)
        return product[:self.size]


class ChannelRecords(Protocol):
    """Channel records (C, M') in Pa given a chunk of channels at a time: a primary that
    need not be held whole (``PathSpectra.transform`` and ``form`` take one)."""

    shape: tuple[int, int]

    def rows(self, channels: np.ndarray) -> np.ndarray:
        """The records (len(channels), M') of the given channels."""

    def __array__(self, dtype: np.dtype | None = None, copy: bool | None = None) -> np.ndarray:
        """Every record at once (C, M'), for a reader that needs them whole."""


def _rows(records: np.ndarray | ChannelRecords, channels: np.ndarray) -> np.ndarray:
    return records[channels] if isinstance(records, np.ndarray) else records.rows(channels)


def fold(records: np.ndarray, period: int) -> np.ndarray:
    """Records (C, M) folded to one period (C, period): the sum of their period-long blocks."""
    blocks = -(-records.shape[1] // period)
    padded = np.zeros((records.shape[0], blocks * period))
    padded[:, :records.shape[1]] = records
    return padded.reshape(records.shape[0], blocks, period).sum(axis=1)


def _fft_size(n: int) -> int:
    """A fast FFT length >= n."""
    return next_fast_len(n, real=True)
