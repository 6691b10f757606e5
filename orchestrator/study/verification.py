"""Coupled verification and iterative learning: the identified force played in the full
impact co-simulation, where the contact responds to it.

The LmsController FMU plays the record (playback mode) from grid point ``origin``
(record sample j is the force at t_(origin + j), linear in between), wired to the
plate's active force; the contact is recomputed at 1 us against the plate that the
force moves. The reduction is the radiator FMU's own energy over the uncontrolled.
Records (A, M) play A forces at once, one at each of A control points
(``linear_prediction``: what the linear model says they sound like).

Iterative learning: after a coupled run with record x, the sound of the contact-driven
part of the plate's motion is the run's radiated pressures (the radiator FMU's, at the
nodes of its energy rule) less the secondary paths' response to x; it is the new
primary (``contact_form``), and the exact optimum on it is the next record. Learning
stops when that record promises less than ``tolerance`` dB on the linear model of the
last run (so a run that cannot change the result by the tolerance is not made), when a
learned run changes the coupled reduction by less than ``tolerance`` dB, or after
``iterations`` learned runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.fft

from fmus.control.multichannel import BlockForm, block_optimum, channel_form
from fmus.control.optimum import exact_optimum
from fmus.control.quadratic import PathSpectra, QuadraticForm
from fmus.lms_controller import PLAYBACK
from fmus.modal_plate import CONTROL_POINTS
from orchestrator.impact.scenario import CONTROL_KEYS, Scenario, scenario_from_dict

from . import paths
from .identification import reduction_db


@dataclass(frozen=True)
class Coupled:
    """One coupled run with ``record``: its reduction (dB re the uncontrolled energy)."""

    record: np.ndarray
    reduction_db: float
    run: paths.CoSimulation

    def without_pressures(self) -> Coupled:
        """The same run without its recorded pressures (memory: R x n x G values)."""
        return dataclasses.replace(self, run=dataclasses.replace(self.run, pressures=None))


@dataclass
class Learning:
    """The coupled runs of iterative learning, first (the verification) to last."""

    runs: list[Coupled] = field(default_factory=list)
    promised_db: float = float("nan")  # the gain of the record not run, dB, if it stopped so

    @property
    def final(self) -> Coupled:
        """The last run: where learning converged (or stopped)."""
        return self.runs[-1]


def controlled_scenario(case: Scenario, record: np.ndarray, origin: int, record_file: Path,
                        points: Sequence[tuple[float, float]] | None = None) -> Scenario:
    """The case's scenario with the controller playing ``record`` once from grid ``origin``:
    (M,) N for one force, or (A, M) for A forces at the case's A control points, or at
    ``points`` ((x, y) m each, replacing the case's)."""
    T = case.run["macro_step"]
    forces = np.atleast_2d(np.asarray(record, dtype=float))
    given = {table: dict(values) for table, values in case.given.items()}
    plate = given.setdefault("plate", {})
    if points is not None:
        for key in CONTROL_KEYS:
            plate.pop(key, None)
        plate["control_count"] = len(points)
        for (x_key, y_key), (x, y) in zip(CONTROL_POINTS, points, strict=False):
            plate[x_key], plate[y_key] = float(x), float(y)
    count = int(plate.get("control_count", 1))
    if forces.ndim != 2 or forces.shape[0] != count:
        raise ValueError(f"record of shape {np.shape(record)} for {count} control point(s): "
                         f"expected (M,) for one or (A, M) for A")
    np.save(record_file, forces if np.ndim(record) == 2 else forces[0])
    given["controller"] = {"mode": PLAYBACK, "record_file": str(record_file),
                           "record_start": origin * T, "period": forces.shape[1] * T,
                           "periods": 1, "first_sample": 0}
    return scenario_from_dict(given, case.source)


def coupled(case: Scenario, record: np.ndarray, origin: int, uncontrolled: float,
            folder: Path, pressures: bool = True, records: Path | None = None,
            points: Sequence[tuple[float, float]] | None = None) -> Coupled:
    """Play ``record`` ((M,) or (A, M), ``controlled_scenario``) in the full co-simulation;
    ``uncontrolled`` energy in J. The pressures, if recorded, are kept in ``records`` when
    given (``paths.cosimulate``)."""
    folder.mkdir(parents=True, exist_ok=True)
    scenario = controlled_scenario(case, record, origin, folder / "record.npy", points)
    (folder / "scenario.toml").write_text(scenario.resolved())  # impactnoise run replays it
    run = paths.cosimulate(scenario, pressures, modal=False, records=records)
    return Coupled(np.array(record), reduction_db(run.result.summary["radiated_energy_j"],
                                                  uncontrolled), run)


def linear_prediction(primary: paths.Pressures | None, secondary: Sequence[paths.Pressures],
                      record: np.ndarray, origin: int) -> np.ndarray:
    """The linear model's pressures (R, n, G) in Pa at the quadrature nodes of a run that
    plays ``record`` ((M,) or (A, M) N) from grid point ``origin``: the ``primary``'s (none:
    0) plus sum_a h_a * x_a, h_a(m) the node pressures of ``secondary[a]`` (the hat of
    control point a + 1, centred at t_1) m intervals after the hat's centre."""
    forces = np.atleast_2d(np.asarray(record, dtype=float))
    if len(secondary) != forces.shape[0]:
        raise ValueError(f"{len(secondary)} secondary paths for records of shape "
                         f"{forces.shape}: one path per force")
    count, intervals, nodes = secondary[0].nodes.shape
    out = np.zeros((count, intervals, nodes)) if primary is None else np.array(primary.nodes)
    span = intervals - origin
    for path, x in zip(secondary, forces, strict=True):
        h = np.asarray(path.nodes[:, 1:, :])  # (R, n - 1, G): h(m), m = 0..n-2
        size = scipy.fft.next_fast_len(h.shape[1] + x.size - 1, real=True)
        response = scipy.fft.irfft(scipy.fft.rfft(h, size, axis=1)
                                   * scipy.fft.rfft(x, size)[None, :, None], size, axis=1)
        length = min(span, size)
        out[:, origin:origin + length, :] += response[:, :length, :]
    return out


def contact_form(run: paths.Pressures, secondary: paths.Pressures, record: np.ndarray,
                 origin: int, spectra: PathSpectra | None = None) -> QuadraticForm:
    """The linear model of the next record on the sound of the contact's part of a
    coupled run played with ``record`` from grid point ``origin``: the run's own channels
    (its pressures at the radiator's quadrature nodes) less the secondary paths'
    response h * x; the form then gives the run's own energy for x itself. ``spectra``:
    the secondary paths for records of x's length, when made already."""
    x = np.asarray(record, dtype=float)
    if spectra is None:
        spectra = PathSpectra(paths.channels(run, secondary, origin), x.size, held=False)
    return spectra.form(paths.NodeRecords(run, origin), played=x)


def contact_block_form(run: paths.Pressures, secondary: Sequence[paths.Pressures],
                       record: np.ndarray, origin: int) -> BlockForm:
    """``contact_form`` for records (A, M) of A forces, ``secondary[a]`` the paths of force
    a: the run's channels less sum_a h_a * x_a, as a block form."""
    x = np.asarray(record, dtype=float)
    weights = paths.channels(run, secondary[0], origin).weights
    return channel_form(paths.NodeRecords(run, origin),
                        [paths.NodeRecords(s, 1) for s in secondary], weights, x.shape[1],
                        played=x)


def learn(case: Scenario, secondary: paths.Pressures | Sequence[paths.Pressures],
          first_record: np.ndarray, origin: int, uncontrolled: float, folder: Path,
          first: int = 0, tolerance: float = 0.1, iterations: int = 6,
          first_run: Coupled | None = None, spectra: PathSpectra | None = None,
          records: Path | None = None, effort: float = 0.0,
          points: Sequence[tuple[float, float]] | None = None) -> Learning:
    """Iterative learning from ``first_record`` (its coupled run, and the secondary paths
    for its length, may be given); the runs' pressures kept in ``records`` if given,
    those of every run but the last removed once used. Records (A, M) learn A forces at
    once (at ``points``, or the case's), ``secondary`` then one path per force; each
    force's effort weight is ``effort`` of its own T_aa(0)."""
    several = np.ndim(first_record) == 2
    learning = Learning()
    current = first_run or coupled(case, first_record, origin, uncontrolled, folder / "run0",
                                   records=records, points=points)
    learning.runs.append(current)
    for k in range(1, iterations + 1):
        form: QuadraticForm | BlockForm
        if several:
            assert not isinstance(secondary, paths.Pressures)
            form = contact_block_form(current.run.radiated, secondary, current.record, origin)
            record = block_optimum(form, first, form.efforts(effort))
        else:
            assert isinstance(secondary, paths.Pressures)
            form = contact_form(current.run.radiated, secondary, current.record, origin,
                                spectra)
            record = exact_optimum(form, first, effort * float(form.column[0]))
        promised = reduction_db(form.energy(current.record), form.energy(record))
        if promised < tolerance:
            learning.promised_db = promised
            break
        previous, current = current, coupled(case, record, origin, uncontrolled,
                                             folder / f"run{k}", records=records, points=points)
        previous.run.radiated.discard()
        learning.runs[-1] = previous.without_pressures()  # only the final run's are kept
        learning.runs.append(current)
        if abs(current.reduction_db - previous.reduction_db) < tolerance:
            break
    return learning
