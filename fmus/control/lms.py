"""The thesis's LMS force identification (its eqs. 2.43 to 2.46), in two forms.

One iteration (one period of the periodic excitation) is steepest descent on the radiated
energy, x <- x - alpha g, g = T x + b (J/N) summed over the receivers with their area
weights; the step alpha (N^2/J) is a fraction of the stability bound 2 / lambda_max(T),
and samples before ``first`` are held at zero. ``PeriodicLms`` and ``periodic_lms`` play
the record every N samples, as the LmsController FMU does (``explicit=True``: the
thesis's own time-domain sums); ``steepest_descent`` makes the same update on the
quadratic form of one whole event. Derivation, bounds and the thesis's units:
docs/physics/control.md ("The thesis's LMS").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .quadratic import Channels, QuadraticForm, fold


@dataclass(frozen=True)
class Iterates:
    """Records (k+1, N) in N (several actuators: (k+1, A, N)), energy (k+1,) in J and per
    receiver (k+1, R), of iterations 0..k; ``alpha`` the step in N^2/J; ``primary_energy``
    (R,) J, the uncontrolled."""

    records: np.ndarray
    energy: np.ndarray
    receiver_energy: np.ndarray
    alpha: float
    primary_energy: np.ndarray

    @property
    def relative_error(self) -> np.ndarray:
        """Energy per receiver over its uncontrolled energy, (k+1, R), dimensionless."""
        return self.receiver_energy / self.primary_energy

    @property
    def reduction_db(self) -> np.ndarray:
        """10 log10(E_k / E_uncontrolled) per iteration, dB (negative: quieter)."""
        return 10.0 * np.log10(self.energy / np.sum(self.primary_energy))


def check_fraction(step_fraction: float) -> None:
    """Refuse a step outside (0, 1) of the stability bound."""
    if not (0.0 < step_fraction < 1.0):
        raise ValueError(f"LMS step_fraction = {step_fraction!r} must be in (0, 1): a "
                         f"fraction of the stability bound 2 / lambda_max")


def thesis_alpha(alpha: float, weights: np.ndarray, receivers: int) -> float:
    """The thesis's alpha (N^2/Pa^2, receiver-averaged unweighted gradient) that makes the
    same update as ``alpha`` (N^2/J) with equal channel ``weights`` (J/Pa^2)."""
    return alpha * float(np.mean(weights)) * receivers


class PeriodicLms:
    """The update at the end of each period, for records of ``length`` samples.

    ``path`` (C, L) Pa/N for one actuator, or (C, A, L) for A actuators (h_ca: channel c
    after a unit hat force of actuator a), and ``weights`` (C,) J/Pa^2 of the channels the
    errors come from; the paths are folded to one period. One actuator's records are (N,),
    several actuators' (A, N), each update one filtered-reference gradient per actuator."""

    def __init__(self, path: np.ndarray, weights: np.ndarray, length: int,
                 step_fraction: float, first: int = 1) -> None:
        check_fraction(step_fraction)
        if not 0 <= first < length:
            raise ValueError(f"first sample {first} must be in [0, {length})")
        self.length = int(length)
        self.first = int(first)
        given = np.asarray(path, dtype=float)
        if given.ndim not in (2, 3):
            raise ValueError(f"secondary paths have shape {given.shape}; expected (C, L) for "
                             f"one actuator or (C, A, L) for A actuators")
        self.single = given.ndim == 2
        paths = given[:, None, :] if self.single else given
        count, self.actuators = paths.shape[:2]
        folded = fold(paths.reshape(count * self.actuators, -1), self.length)
        self.path = folded.reshape(count, self.actuators, self.length)  # (C, A, N)
        self.weights = np.asarray(weights, dtype=float)
        spectrum = np.fft.rfft(self.path)  # H_ca(f), (C, A, F)
        largest = float(np.max(largest_eigenvalues(spectrum, self.weights)))
        if not largest > 0.0:
            raise ValueError("secondary paths are zero: the control force reaches no receiver")
        self.bound = 2.0 / largest  # N^2/J, the stability bound of the step
        self.step_fraction = step_fraction
        self._spectrum = self.weights[:, None, None] * spectrum.conj()

    @property
    def alpha(self) -> float:
        """The step (N^2/J): ``step_fraction`` of the stability bound."""
        return self.step_fraction * self.bound

    def gradient(self, errors: np.ndarray) -> np.ndarray:
        """g_a(j) = sum_c w_c sum_n e_c(n) h_ca((n - j) mod N), (A, N) (one actuator: (N,)),
        from one period's errors (C, N)."""
        spectrum = np.fft.rfft(errors)[:, None, :] * self._spectrum
        return self._shaped(np.fft.irfft(np.sum(spectrum, axis=0), self.length))

    def explicit_gradient(self, errors: np.ndarray) -> np.ndarray:
        """The same gradient by the explicit sums of the thesis's eq. 2.45, per actuator."""
        g = np.zeros((self.actuators, self.length))
        n = np.arange(self.length)
        for w, e, paths in zip(self.weights, errors, self.path, strict=True):
            for a, h in enumerate(paths):
                for j in range(self.length):
                    g[a, j] += w * np.dot(e, h[(n - j) % self.length])
        return self._shaped(g)

    def update(self, record: np.ndarray, errors: np.ndarray, explicit: bool = False) -> np.ndarray:
        """The next record in N, (N,) for one actuator or (A, N), after a period with
        ``errors`` (C, N) in Pa."""
        g = self.explicit_gradient(errors) if explicit else self.gradient(errors)
        new = np.asarray(record, dtype=float) - self.alpha * g
        new[..., :self.first] = 0.0
        return new

    def _shaped(self, records: np.ndarray) -> np.ndarray:
        """Records (A, N) as this LMS gives them: (N,) for one actuator's path (C, L)."""
        return records[0] if self.single else records


def largest_eigenvalues(spectrum: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """lambda_max(f) (J/N^2), (F,), of the A x A Hermitian sum_c w_c H_c(f)^* H_c(f)^T of
    path spectra ``spectrum`` (C, A, F) and ``weights`` (C,): the eigenvalues of the
    block-circulant periodic T are theirs over every frequency (for A = 1, sum_c w_c |H_c|^2)."""
    if spectrum.shape[1] == 1:
        return weights @ np.abs(spectrum[:, 0, :]) ** 2
    gram = np.einsum("c,caf,cbf->fab", weights, spectrum.conj(), spectrum)
    return np.linalg.eigvalsh(gram)[:, -1]


def periodic_lms(channels: Channels | Sequence[Channels], length: int, iterations: int,
                 step_fraction: float, first: int = 1, record: np.ndarray | None = None,
                 explicit: bool = False) -> Iterates:
    """The LMS over a periodic repetition: the primary event of ``channels`` recurs every
    ``length`` samples and period k plays record k; ``iterations`` updates.

    ``channels`` for one actuator, or one Channels per actuator: the same primary, weights
    and receivers, each with its actuator's paths; records are then (A, N). Energies are
    those of each period's errors (J)."""
    several = not isinstance(channels, Channels)
    chosen: list[Channels] = [channels] if isinstance(channels, Channels) else list(channels)
    lead = chosen[0]
    for other in chosen[1:]:
        if not (np.array_equal(other.weights, lead.weights)
                and np.array_equal(other.receiver, lead.receiver)):
            raise ValueError("the actuators' channels must share their weights and receivers")
    path = np.stack([np.asarray(c.path) for c in chosen], axis=1)  # (C, A, L), whole
    given = np.asarray(lead.primary)  # whole, if in chunks
    lms = PeriodicLms(path, lead.weights, length, step_fraction, first)
    actuators = lms.actuators
    x = np.zeros((actuators, length)) if record is None \
        else np.array(record, dtype=float).reshape(actuators, length)
    x[:, :first] = 0.0
    periods = iterations + 1
    horizon = periods * length
    primary = np.zeros((given.shape[0], horizon))
    for k in range(periods):  # every period's event, with its tail into later periods
        span = min(given.shape[1], horizon - k * length)
        primary[:, k * length:k * length + span] += given[:, :span]
    played = np.zeros((actuators, horizon))
    records, energies, per_receiver = [], [], []
    for k in range(periods):
        played[:, k * length:(k + 1) * length] = x
        window = slice(k * length, (k + 1) * length)
        if explicit:
            errors = primary[:, window] + np.stack([
                sum(np.convolve(h, u)[window] for h, u in zip(paths, played, strict=True))
                for paths in path])
        else:
            size = horizon + path.shape[2]
            response = np.fft.irfft(np.fft.rfft(path, size)
                                    * np.fft.rfft(played, size), size).sum(axis=1)
            errors = primary[:, window] + response[:, window]
        receiver_energy = np.bincount(lead.receiver, lead.weights
                                      * np.sum(errors**2, axis=1), minlength=lead.receivers)
        records.append(x.copy() if several else x[0].copy())
        energies.append(receiver_energy.sum())
        per_receiver.append(receiver_energy)
        if k < iterations:
            x = lms.update(x, errors, explicit)
    steady = fold(given, length)
    primary_energy = np.bincount(lead.receiver, lead.weights * np.sum(steady**2, axis=1),
                                 minlength=lead.receivers)
    return Iterates(np.array(records), np.array(energies), np.array(per_receiver), lms.alpha,
                    primary_energy)


def steepest_descent(form: QuadraticForm, iterations: int, step_fraction: float,
                     first: int = 1, record: np.ndarray | None = None) -> Iterates:
    """The thesis's LMS on the energy of one whole event, ``iterations`` updates of
    x <- x - alpha (T x + b) with alpha = step_fraction * 2 / lambda_max(T)."""
    check_fraction(step_fraction)
    alpha = step_fraction * form.step_bound()
    b = form.linear
    x = np.zeros(form.length) if record is None else np.array(record, dtype=float)
    x[:first] = 0.0
    records = [x]
    for _ in range(iterations):
        x = x - alpha * (form.matvec(x) + b)
        x[:first] = 0.0
        records.append(x)
    stacked = np.array(records)
    per_receiver = form.receiver_energies(stacked)
    return Iterates(stacked, per_receiver.sum(axis=1), per_receiver, alpha, form.e0)
