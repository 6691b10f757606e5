"""LmsController FMU: plays active-force records and learns them by the thesis's LMS.

A thin slave over fmus/control: the update is ``PeriodicLms.update`` (the thesis's
eqs. 2.43 to 2.46, periodic form; with ``control_count`` A > 1 the multichannel
filtered-reference LMS, one record per actuator), the secondary paths and their weights
come from a path file (``PathModel``); this module only keeps time, buffers and files.
It steps at exactly ``sample_period`` T from the experiment start t0: the outputs
``active_force`` (``active_force_k`` for actuator k) read at communication point t are
the forces (N, downward on the plate) at t + T, and the ``pressure`` inputs (Pa) set
before do_step(t, T) are the errors at t. Timing, periods and modes:
docs/fmus/LmsController.md; the method: docs/physics/control.md.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from fmus.acoustic_radiator import RECEIVER_SLOTS
from fmus.control.lms import PeriodicLms, check_fraction
from fmus.control.pathfile import PLATE_KEYS, PathModel
from fmus.fmi_slave import (
    NONNEGATIVE,
    POSITIVE,
    DefaultExperiment,
    FmuError,
    PhysicsSlave,
    Range,
    Status,
    file_parameter,
)
from fmus.modal_plate import (
    ACTIVE_FORCES,
    CONTROL_SLOTS,
    control_points,
    declare_control_points,
    declare_plate,
)

PLAYBACK, ADAPT = 0, 1
_GRID = 1e-9  # relative tolerance of "a whole number of sample periods"
_TIME = 1e-6  # tolerance, in sample periods, of a communication point's time


def _whole(ratio: float) -> int | None:
    """round(ratio) if ratio is a whole number (to _GRID relative), else None."""
    n = round(ratio)
    return n if abs(ratio - n) <= _GRID * max(1.0, abs(ratio)) else None


class LmsController(PhysicsSlave):
    description = ("Active-force controller: plays a force record at the sample period and "
                   "learns it by the periodic LMS of the thesis (eqs. 2.43 to 2.46)")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(0.0, 1.0, 2e-4)
        p = self.parameter
        p("sample_period", 2e-4, "s", "Sample period T of the records: the communication step",
          POSITIVE)
        p("period", 1.0, "s", "Length of a record (a whole multiple of sample_period)", POSITIVE)
        p("record_start", 0.0, "s", "Start of the first period after the experiment start (a "
          "whole multiple of sample_period; unused with align_to_impact)", NONNEGATIVE)
        self.flag("align_to_impact", False, "Start a period at each impact (impact_count "
                  "growing) instead of every period from record_start")
        self.integer("first_sample", 1, "Samples of each record before this one are held at "
                     "zero (>= 1 to adapt or with record_start = 0; >= 2 with "
                     "align_to_impact)", low=0)
        self.integer("mode", PLAYBACK, "0: playback, 1: adapt (LMS update at the end of every "
                     "period)")
        self.integer("periods", 0, "Playback: periods played, then 0; adapt: updates made, "
                     "then the last record is held (0: no limit)")
        p("step_fraction", 0.5, "1", "LMS step as a fraction of its stability bound "
          "2 / lambda_max, in (0, 1); tunable: a change applies from the next update on",
          Range(0.0, 1.0), tunable=True)
        self.string("record_file", "", "Record to play or to start adapting from: a .npy of N "
                    "= period / sample_period forces in N, shape (N,), or (control_count, N) "
                    "(empty: zeros)")
        self.string("path_file", "", "Secondary-path file (.npz, fmus/control/pathfile.py): "
                    "receivers, paths, weights; required to adapt")
        declare_plate(self, "The thesis's plate and radiation (the path file must say the same)")
        self.integer("control_count", 1, f"Actuators, 1 to {CONTROL_SLOTS}: force outputs "
                     f"active_force, active_force_2, ... (the path file's control points)",
                     low=1, high=CONTROL_SLOTS)
        declare_control_points(self, " (the path file's)")
        p("receiver_radius", 10.0, "m", "Radius of the receiver hemisphere (the path file's)",
          POSITIVE)
        p("sound_speed", 340.0, "m/s", "Speed of sound c0 (the path file's)", POSITIVE)
        p("air_density", 1.2, "kg/m3", "Air density rho0 (the path file's)", POSITIVE)
        self.integer("receiver_count", RECEIVER_SLOTS, "Receivers on the hemisphere (the path "
                     "file's layout)", low=1)
        p("acoustic_frequency_limit", 2.5e3, "Hz", "Radiating modes below this frequency (the "
          "path file's)", POSITIVE)
        self._pressure = np.zeros(RECEIVER_SLOTS)
        self.input_block("pressure", "Pa", "Sound pressure at receiver at the step's start",
                         self._pressure)
        self.integer_input("impact_count", 0, "Impacts so far (SphereContact.impact_count): a "
                           "period starts when it grows, with align_to_impact")
        for k, force in enumerate(ACTIVE_FORCES):
            used = "" if k == 0 else f"; 0 unless control_count >= {k + 1}"
            self.output(force, "N", f"Active force {k + 1} on the plate, downward, at the next "
                        f"communication point (t + sample_period){used}",
                        partial(self._force, k))
        self.integer_output("iteration", "LMS updates made", lambda: self._iteration)
        self.output("period_energy", "J", "sum_r w_r sum_n e_r(n)^2 of the last complete "
                    "period, over the path file's receivers (0 before)", lambda: self._energy)
        self.integer_output("period_index", "Period of the force output (0, 1, ...; -1 before "
                            "the first)", lambda: self._output_period)
        self.count("record_length", "Samples N in a record: period / sample_period",
                   lambda: self._length() or 0)
        self._t0 = 0.0
        self._lms: PeriodicLms | None = None
        self._receivers = np.zeros(0, dtype=int)  # 0-based indices into the pressures
        self._weights = np.zeros(0)
        self._n = 0  # index of the current communication point
        self._first_period = 0  # grid index of the first period's start (time-aligned)
        self._record = np.zeros((1, 0))  # (A, N), N
        self._errors = np.zeros((0, 0))
        self._start: int | None = None  # impact-aligned: grid index of the last period start
        self._started_periods = 0  # impact-aligned: periods started so far
        self._iteration = 0
        self._energy = 0.0
        self._last_impacts = 0
        self._output = np.zeros(CONTROL_SLOTS)  # N, every slot
        self._output_period = -1

    def _force(self, slot: int) -> float:
        """The force output of control point ``slot`` + 1, N."""
        return float(self._output[slot])

    # -- parameters ---------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        self._t0 = float(start_time)

    def _length(self) -> int | None:
        return _whole(self.period / self.sample_period)

    def check(self) -> list[str]:
        problems = []
        n = self._length()
        if n is None or n < 2:
            problems.append(f"parameter period = {self.period!r} s must be a whole multiple "
                            f">= 2 of sample_period = {self.sample_period!r} s")
        if _whole(self.record_start / self.sample_period) is None:
            problems.append(f"parameter record_start = {self.record_start!r} s must be a whole "
                            f"multiple of sample_period = {self.sample_period!r} s")
        if self.align_to_impact:
            lowest, why = 2, ("with align_to_impact the forces of the impact's grid point and "
                              "the next are committed before the impact is seen")
        elif self.mode == ADAPT:
            lowest, why = 1, "sample 0 of a period is output before the update of the previous one"
        elif self.record_start <= 0.0:
            lowest, why = 1, ("sample 0 of the first period is the force at the start, the "
                              "plate's initial input; start the record later to play it")
        else:
            lowest, why = 0, ""
        if self.first_sample < lowest:
            problems.append(f"parameter first_sample = {self.first_sample} must be >= {lowest}: "
                            f"{why}")
        if n is not None and self.first_sample >= n:
            problems.append(f"parameter first_sample = {self.first_sample} must be below the "
                            f"record length N = {n} (period / sample_period)")
        if self.mode not in (PLAYBACK, ADAPT):
            problems.append(f"parameter mode = {self.mode} must be 0 (playback) or 1 (adapt)")
        try:
            check_fraction(self.step_fraction)
        except ValueError as error:
            problems.append(str(error))
        if self.mode == ADAPT and not self.path_file:
            problems.append("parameter path_file is empty: adapt mode (mode = 1) needs the "
                            "secondary paths")
        return problems

    def _load_record(self, length: int) -> np.ndarray:
        """The records (A, N) in N of the A = control_count actuators."""
        actuators = self.control_count
        if not self.record_file:
            return np.zeros((actuators, length))
        file, where = file_parameter("record_file", self.record_file)
        if not file.is_file():
            raise FmuError(f"{where}: no such file")
        try:
            record = np.load(file, allow_pickle=False)
        except Exception as error:  # any unreadable file gets the same message
            raise FmuError(f"{where}: not a readable .npy file ({type(error).__name__}: "
                           f"{error})") from None
        if not isinstance(record, np.ndarray):
            record.close()
            raise FmuError(f"{where}: an .npz archive; expected a .npy file of one record")
        shapes = [(actuators, length)] + ([(length,)] if actuators == 1 else [])
        if record.shape not in shapes:
            raise FmuError(f"{where}: holds an array of shape {record.shape}; expected "
                           f"{' or '.join(str(shape) for shape in shapes)}: control_count = "
                           f"{actuators} records of N = period / sample_period samples")
        if not np.issubdtype(record.dtype, np.number) or not np.all(np.isfinite(record)):
            raise FmuError(f"{where}: the record must be finite numbers")
        record = record.astype(float).reshape(actuators, length)
        if np.any(record[:, :self.first_sample] != 0.0):
            self.log(f"{self.instance_name}: {where}: samples before first_sample = "
                     f"{self.first_sample} set to zero", Status.warning)
        record[:, :self.first_sample] = 0.0
        return record

    def _load_paths(self) -> PathModel | None:
        if not self.path_file:
            return None
        file, where = file_parameter("path_file", self.path_file)
        if not file.is_file():
            raise FmuError(f"{where}: no such file")
        try:
            model = PathModel.load(file)
        except ValueError as error:
            raise FmuError(f"{where}: {error}") from None
        plate = {key: float(getattr(self, key)) for key in PLATE_KEYS}
        problems = model.mismatches(
            self.sample_period, control_points(self, self.control_count), plate,
            self.receiver_radius, self.sound_speed, receiver_count=self.receiver_count,
            air_density=self.air_density,
            acoustic_frequency_limit=self.acoustic_frequency_limit)
        receivers = model.receivers
        outside = receivers[(receivers < 1) | (receivers > RECEIVER_SLOTS)]
        if outside.size:
            problems.append(f"receivers {outside.tolist()} are outside the {RECEIVER_SLOTS} "
                            f"pressure inputs (1 to {RECEIVER_SLOTS})")
        if model.path.shape[-1] < 1 or not np.all(np.isfinite(model.path)) \
                or not np.all(np.isfinite(model.weights)) or np.any(model.weights < 0.0):
            problems.append(f"path {model.path.shape} and weights must be finite, the path at "
                            f"least one sample long and the weights >= 0")
        if problems:
            raise FmuError(f"{where}: " + "; ".join(problems))
        return model

    # -- the model ----------------------------------------------------------------
    def start(self) -> None:
        length = self._length()
        assert length is not None, "check refuses a period of no whole number of samples"
        paths = self._load_paths()
        self._record = self._load_record(length)
        if paths is not None:
            self._receivers = paths.receivers.astype(int) - 1
            self._weights = paths.weights.copy()
            if self.mode == ADAPT:
                try:
                    self._lms = PeriodicLms(paths.paths, paths.weights, length,
                                            self.step_fraction, self.first_sample)
                except ValueError as error:
                    raise FmuError(f"path_file {self.path_file!r}: {error}") from None
        self._errors = np.zeros((self._receivers.size, length))
        first_period = _whole(self.record_start / self.sample_period)
        assert first_period is not None, "check refuses a record_start off the sample grid"
        self._first_period = first_period
        self._n = 0
        self._start, self._started_periods = None, 0
        self._iteration, self._energy = 0, 0.0
        self._last_impacts = int(self.impact_count)
        self._output, self._output_period = self._sample(1)

    def _locate(self, m: int) -> tuple[int, int] | None:
        """(period k, sample i) of grid point m, as known now; None outside any period."""
        length = self._record.shape[1]
        if self.align_to_impact:
            if self._start is None or not 0 <= m - self._start < length:
                return None
            return self._started_periods - 1, m - self._start
        if m < self._first_period:
            return None
        return divmod(m - self._first_period, length)

    def _sample(self, m: int) -> tuple[np.ndarray, int]:
        """The forces (CONTROL_SLOTS,) in N of grid point m (0 on the slots not in use) and
        its period (-1 before the first)."""
        forces = np.zeros(CONTROL_SLOTS)
        where = self._locate(m)
        if where is None:
            return forces, (self._started_periods - 1 if self.align_to_impact else -1)
        k, i = where
        if not (self.mode == PLAYBACK and 0 < self.periods <= k):
            forces[:self.control_count] = self._record[:, i]
        return forces, k

    def advance(self, time: float, step: float) -> None:
        T = self.sample_period
        if abs(step - T) > _GRID * T:
            raise FmuError(f"communication step {step!r} s differs from parameter "
                           f"sample_period = {T!r} s: the controller steps at its sample period")
        expected = self._t0 + self._n * T
        if abs(time - expected) > _TIME * T:
            raise FmuError(f"the step starts at t = {time!r} s, not at the communication "
                           f"point t0 + {self._n} sample_period = {expected!r} s")
        n = self._n
        last = self._record.shape[1] - 1
        impacts = int(self.impact_count)
        where = self._locate(n)
        if self.align_to_impact and impacts > self._last_impacts \
                and (where is None or where[1] == last):  # also at a record's last sample
            if where is not None:  # that sample still closes the period being played
                self._store(where[1])
            self._start, self._started_periods = n, self._started_periods + 1
            where = self._locate(n)
        self._last_impacts = impacts
        if where is not None:
            self._store(where[1])
        self._n = n + 1
        self._output, self._output_period = self._sample(n + 2)

    def _store(self, i: int) -> None:
        """Keep the pressures now as error sample i; the last one closes the period."""
        if self._receivers.size:
            self._errors[:, i] = self._pressure[self._receivers]
            if i == self._record.shape[1] - 1:
                self._end_of_period()

    def _end_of_period(self) -> None:
        """The errors of a period are complete: its energy, and in adapt mode the update."""
        self._energy = float(self._weights @ np.sum(self._errors**2, axis=1))
        if self._lms is not None and (self.periods == 0 or self._iteration < self.periods):
            self._lms.step_fraction = self.step_fraction
            self._record = self._lms.update(self._record, self._errors)
            self._iteration += 1

    def model_state(self) -> dict:
        return {"n": self._n, "record": self._record, "errors": self._errors,
                "start": self._start, "started_periods": self._started_periods,
                "iteration": self._iteration, "energy": self._energy,
                "last_impacts": self._last_impacts, "output": self._output,
                "output_period": self._output_period}

    def restore_model_state(self, state: dict) -> None:
        self._n, self._record, self._errors = state["n"], state["record"], state["errors"]
        self._start, self._started_periods = state["start"], state["started_periods"]
        self._iteration, self._energy = state["iteration"], state["energy"]
        self._last_impacts = state["last_impacts"]
        self._output, self._output_period = state["output"], state["output_period"]

