"""Force identification on the linear model of one case: every method the study reports.

The record's sample 0 is the first macro grid point at or after the contact's onset.
With ``first = 0`` (the default) the force may ramp up from the grid point before it,
less than one sample period T before the sphere touches: it starts at the impact,
to the resolution of the linear hold. A detection latency L starts it round(L / T)
samples later: 0.2 ms, from the first grid point after the onset; the LmsController
FMU aligned to impacts by the contact's impact count starts from the second
(``first_sample`` 2, 0.4 ms), since it sees an impact only at the grid point after it.

The thesis's LMS is taken here on the energy of one whole event (the 1 s record is
long enough for the sound to die away: the uncontrolled level falls by about 74 dB),
the limit of its periodic repetition when the period's wrap-around is negligible; the
periodic form itself, as the controller FMU runs it, is ``fmus.control.lms.periodic_lms``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fmus.control.lms import Iterates, steepest_descent, thesis_alpha
from fmus.control.optimum import conjugate_gradient, exact_optimum, peak_limited_optimum
from fmus.control.quadratic import QuadraticForm


def reduction_db(energy: float, reference: float) -> float:
    """10 log10(energy / reference), dB (negative: quieter)."""
    return 10.0 * math.log10(energy / reference)


@dataclass(frozen=True)
class Options:
    """Identification settings: LMS iterations and step (a fraction of its stability bound),
    accelerated iterations, detection latencies (s), effort weight (as a fraction of
    T's diagonal, J/N^2 per J/N^2) and peak-force limit (as a fraction of the
    optimum's peak)."""

    iterations: int = 100
    step_fraction: float = 0.5
    accelerated: int = 100
    latencies: tuple[float, ...] = (2e-4, 1e-3)
    effort: float = 0.1
    peak: float = 0.5


@dataclass
class Identification:
    """What the identification of one case found; reductions in dB re the uncontrolled."""

    form: QuadraticForm
    first: int
    lms: Iterates
    accelerated: Iterates
    optimum: np.ndarray
    penalised: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the effort-limited, N
    latency: dict[float, float] = field(default_factory=dict)
    effort: dict[str, float] = field(default_factory=dict)
    peak: dict[str, float] = field(default_factory=dict)
    eq246_fraction: float = math.nan  # the thesis's eq. 2.46 bound / the stability bound
    eq246_db: float = math.nan  # the LMS at the eq. 2.46 step, same iterations
    thesis_alpha: float = math.nan  # the LMS step in the thesis's units, N^2/Pa^2

    @property
    def uncontrolled(self) -> float:
        """Uncontrolled energy, J."""
        return float(np.sum(self.form.e0))

    def reduction(self, x: np.ndarray) -> float:
        """The linear model's reduction with record x, dB."""
        return reduction_db(self.form.energy(x), self.uncontrolled)

    @property
    def optimum_db(self) -> float:
        return self.reduction(self.optimum)

    @property
    def lms_db(self) -> float:
        return float(self.lms.reduction_db[-1])

    @property
    def accelerated_db(self) -> float:
        return float(self.accelerated.reduction_db[-1])


def identify(form: QuadraticForm, sample_period: float, sampled_weight: float,
             options: Options = Options(), first: int = 0) -> Identification:
    """Thesis LMS, conjugate gradient, the exact optimum and its constrained variants.

    ``sampled_weight`` (J/Pa^2), dA T / (rho0 c0) of one receiver's sampled pressure,
    converts the LMS step to the thesis's units."""
    optimum = exact_optimum(form, first)
    result = Identification(
        form, first, steepest_descent(form, options.iterations, options.step_fraction, first),
        conjugate_gradient(form, options.accelerated, first), optimum)
    result.eq246_fraction = form.trace_bound() / form.step_bound()
    result.eq246_db = float(steepest_descent(form, options.iterations, result.eq246_fraction,
                                             first).reduction_db[-1])
    receivers = form.r.shape[0]
    result.thesis_alpha = thesis_alpha(result.lms.alpha, np.full(receivers, sampled_weight),
                                       receivers)
    for latency in options.latencies:
        late = first + round(latency / sample_period)
        result.latency[latency] = result.reduction(exact_optimum(form, late))
    weight = options.effort * float(form.column[0])
    result.penalised = penalised = exact_optimum(form, first, effort=weight)
    result.effort = {"weight_j_per_n2": weight, "reduction_db": result.reduction(penalised),
                     "rms_n": rms(penalised), "peak_n": float(np.abs(penalised).max())}
    limit = options.peak * float(np.abs(optimum).max())
    limited = peak_limited_optimum(form, limit, first, start=optimum)
    result.peak = {"limit_n": limit, "reduction_db": result.reduction(limited),
                   "rms_n": rms(limited)}
    return result


def rms(x: np.ndarray) -> float:
    """Root mean square of a record over its whole length, N."""
    return float(np.sqrt(np.mean(np.square(x))))
