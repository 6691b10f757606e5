"""AcousticRadiator FMU: the Rayleigh integral with retarded time, in modal form.

Inputs are the modal displacements and velocities of the plate's acoustic modes
(the ModalPlate FMU's outputs of the same names) at the START of each communication
step; the outputs at its end depend only on inputs at least ~28 ms older (the
sound's travel time to 10 m), so a parallel (Jacobi) coupling loses nothing. The
radiator rebuilds the plate's mode set from the same plate parameters, so give it
the plate's values (an orchestrator does: see orchestrator/impact/scenario.py).
Pressure is positive for compression; receivers lie on a hemisphere of radius
``receiver_radius`` above the plate centre (fmus/physics/receivers.py).
"""

from __future__ import annotations

import math
import os
import struct
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fmus.fmi_slave import POSITIVE, DefaultExperiment, PhysicsSlave, file_parameter
from fmus.modal_plate import ACOUSTIC_MODE_SLOTS, declare_plate, declared_plate
from fmus.physics.materials import Air
from fmus.physics.plate import plate_modes
from fmus.physics.radiation import LEVEL_FLOOR, Radiator, ReceiverSound, gauss_count
from fmus.physics.receivers import hemisphere

RECEIVER_SLOTS = 513  # pressure outputs, fixed when the FMU is built
QUADRATURE_SLOTS = 12  # nodes of the interval pressures: f_max T up to 0.97


def declare_sound_outputs(slave: PhysicsSlave, sound: Callable[[], ReceiverSound | None]
                          ) -> None:
    """Declare the outputs power, energy and their levels of ``slave``, read from the
    model ``sound()`` (zero, and the level floor, before it is built)."""
    o = slave.output
    for name, unit, text, rest in (
            ("power", "W", "Instantaneous radiated power sum dA p^2 / (rho0 c0)", 0.0),
            ("energy", "J", "Radiated energy since the start", 0.0),
            ("power_level", "dB", "Radiated power level re 1 pW", LEVEL_FLOOR),
            ("energy_level", "dB", "Radiated energy level re 1 pJ", LEVEL_FLOOR)):
        o(name, unit, text, _sound_output(sound, name, rest))


def _sound_output(sound: Callable[[], ReceiverSound | None], name: str, rest: float
                  ) -> Callable[[], float]:
    """A getter of the attribute ``name`` of ``sound()``, ``rest`` before it is built."""
    def get() -> float:
        return getattr(sound(), name) if sound() is not None else rest
    return get


def _row(values: Callable[[], np.ndarray], row: int) -> Callable[[], np.ndarray]:
    """A getter of row ``row`` of the array ``values()``."""
    return lambda: values()[row]


class AcousticRadiator(PhysicsSlave):
    description = ("Sound radiated by the modes of a baffled plate: Rayleigh integral with "
                   "retarded time, to receivers on a hemisphere (SI units)")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(0.0, 1.0, 2e-4)
        air = Air()
        declare_plate(self, "The thesis's physics: bending stiffness with (1 - nu) and no "
                            "retarded time")
        p = self.parameter
        p("acoustic_frequency_limit", 2.5e3, "Hz",
          f"Radiating modes: those below this frequency (at most {ACOUSTIC_MODE_SLOTS})",
          POSITIVE)
        self.integer("receiver_count", RECEIVER_SLOTS,
                     f"Number of receivers on the hemisphere (at most {RECEIVER_SLOTS})", low=1)
        p("receiver_radius", 10.0, "m", "Radius of the receiver hemisphere", POSITIVE)
        p("air_density", air.density, "kg/m3", "Air density rho0", POSITIVE)
        p("sound_speed", air.sound_speed, "m/s", "Speed of sound c0", POSITIVE)
        p("element_size", 0.02, "m", "Largest side of a plate element of the Rayleigh sum",
          POSITIVE)
        p("sample_period", 2e-4, "s", "Internal sample period of the modal history", POSITIVE)
        self.string("pressure_record_file", "", "If not empty: an .npz file written at "
                    "fmi2Terminate with every receiver's pressure at every sample point and at "
                    "the quadrature nodes of every completed sample interval (the values of "
                    "pressure and interval_pressure; relative names against the working "
                    "directory). Needs communication points on every sample point and steps "
                    "of at most sample_period")
        n = ACOUSTIC_MODE_SLOTS
        self._q = np.zeros(n)
        self._v = np.zeros(n)
        self.input_block("modal_displacement", "m",
                         "Modal displacement of acoustic mode k at the start of the step", self._q)
        self.input_block("modal_velocity", "m/s",
                         "Modal velocity of acoustic mode k at the start of the step", self._v)
        self.radiator: Radiator | None = None
        self.record: PressureRecord | None = None
        self._pressure = np.zeros(RECEIVER_SLOTS)
        self._modes_f = np.zeros(n)
        self._positions = np.zeros((3, RECEIVER_SLOTS))
        self.output_block("pressure", RECEIVER_SLOTS, "Pa", "Sound pressure at receiver; "
                          "computed when read", self.pressures)
        self._interval = np.zeros((QUADRATURE_SLOTS, RECEIVER_SLOTS))
        self._interval_of = -2  # the completed interval held in _interval
        self._rule = np.zeros((2, QUADRATURE_SLOTS))
        self.output_block("interval_pressure", QUADRATURE_SLOTS * RECEIVER_SLOTS, "Pa",
                          "Pressure at quadrature node g (row) of the last completed sample "
                          "interval [t_n, t_n + sample_period], at receiver r (column); "
                          "computed when read", self._interval_values, causality="local",
                          width=RECEIVER_SLOTS)
        self.count("quadrature_count", "Nodes of the Gauss-Legendre rule of the energy "
                   "integral over one sample interval (rows of interval_pressure in use)",
                   lambda: int(np.count_nonzero(self._rule[1])))
        for row, (name, text) in enumerate((("quadrature_offset", "Time of node g after the "
                                              "start of its sample interval"),
                                             ("quadrature_weight", "Weight of node g"))):
            self.output_block(name, QUADRATURE_SLOTS, "s", text,
                              _row(lambda: self._rule, row), causality="calculatedParameter")
        declare_sound_outputs(self, lambda: self.radiator)
        self.output_block("acoustic_mode_frequency", n, "Hz",
                          "Undamped frequency of radiating mode k (0 for an unused slot)",
                          lambda: self._modes_f, causality="calculatedParameter")
        for axis, row in zip("xyz", range(3), strict=True):
            self.output_block(f"receiver_{axis}", RECEIVER_SLOTS, "m",
                              f"Receiver {axis} coordinate in the plate frame",
                              _row(lambda: self._positions, row), causality="local")

    def check(self) -> list[str]:
        problems = []
        if self.receiver_count > RECEIVER_SLOTS:
            problems.append(f"parameter receiver_count = {self.receiver_count!r} exceeds the "
                            f"{RECEIVER_SLOTS} receivers this FMU publishes")
        count = plate_modes(declared_plate(self), 2.0 * math.pi * self.acoustic_frequency_limit
                            ).count
        if not 1 <= count <= ACOUSTIC_MODE_SLOTS:
            problems.append(f"parameter acoustic_frequency_limit = "
                            f"{self.acoustic_frequency_limit!r} Hz selects {count} modes; "
                            f"allowed 1 to {ACOUSTIC_MODE_SLOTS}")
        if self.max_step() < self.sample_period:
            half_diagonal = 0.5 * math.hypot(self.length_x, self.length_y)
            travel = 2 * self.sound_speed * self.sample_period
            problems.append(f"parameter receiver_radius = {self.receiver_radius!r} m must be at "
                            f"least {half_diagonal + travel:.4g} m: the plate's half diagonal, "
                            f"{half_diagonal:.4g} m, plus 2 sample periods of sound travel, "
                            f"{travel:.4g} m")
        nodes = gauss_count(4.0 * math.pi * self.acoustic_frequency_limit * self.sample_period)
        if nodes > QUADRATURE_SLOTS:
            problems.append(f"parameters acoustic_frequency_limit = "
                            f"{self.acoustic_frequency_limit!r} Hz and sample_period = "
                            f"{self.sample_period!r} s need {nodes} quadrature nodes per "
                            f"interval; this FMU publishes at most {QUADRATURE_SLOTS} "
                            f"(acoustic_frequency_limit * sample_period up to 0.97)")
        return problems

    def max_step(self) -> float:
        """A safe upper bound (s) on the communication step: the outputs at t + h need no
        input after t while the sound takes longer than h + T to reach any receiver."""
        half_diagonal = 0.5 * math.hypot(self.length_x, self.length_y)
        travel = (self.receiver_radius - half_diagonal) / self.sound_speed
        return (math.floor(travel / self.sample_period) - 1) * self.sample_period

    def start(self) -> None:
        modes = plate_modes(declared_plate(self), 2.0 * math.pi * self.acoustic_frequency_limit)
        receivers = hemisphere(int(self.receiver_count), self.receiver_radius,
                               (0.5 * self.length_x, 0.5 * self.length_y, 0.0))
        self.radiator = Radiator(
            modes, receivers, Air(self.air_density, self.sound_speed),
            element_size=self.element_size, sample_period=self.sample_period,
            retarded_time=not self.thesis_literal)
        self._modes_f[:modes.count] = modes.frequency
        self._positions[:, :receivers.count] = receivers.positions.T
        offsets, weights = self.radiator.quadrature_rule()
        self._rule[:, :offsets.size] = offsets, weights
        self.record = PressureRecord(self.radiator, self._stop_time) \
            if self.pressure_record_file else None

    def pressures(self) -> np.ndarray:
        """The pressure outputs (RECEIVER_SLOTS,) in Pa, zeros in the unused slots."""
        if self.radiator is not None:
            self._pressure[:self.radiator.receivers.count] = self.radiator.pressure
        return self._pressure

    def _interval_values(self) -> np.ndarray:
        """interval_pressure, node-major, evaluated once per completed interval."""
        radiator = self.radiator
        if radiator is not None and radiator.completed_interval != self._interval_of:
            p = radiator.interval_pressure()
            self._interval[:p.shape[0], :p.shape[1]] = p
            self._interval_of = radiator.completed_interval
        return self._interval.reshape(-1)

    def _model(self) -> Radiator:
        """The radiator, built by ``start``: the FMU steps and saves states only after it."""
        assert self.radiator is not None, "the radiator is built at initialisation"
        return self.radiator

    def advance(self, time: float, step: float) -> None:
        radiator = self._model()
        k = radiator.modes.count
        radiator.step(step, self._q[:k], self._v[:k])
        if self.record is not None:
            self.record.add()

    def model_state(self) -> dict:
        return {"radiator": self._model().get_state(),
                "recorded": None if self.record is None else self.record.intervals}

    def restore_model_state(self, state: dict) -> None:
        self._model().set_state(state["radiator"])
        self._interval_of = -2  # evaluated again from the restored state when read
        if self.record is not None:
            self.record.truncate(state["recorded"])

    def finish(self) -> None:
        if self.record is not None:
            self.record.write(*file_parameter("pressure_record_file",
                                              self.pressure_record_file))
            self.record = None  # written: pythonfmu's reference cycles would keep it for a GC


class PressureRecord:
    """The radiator's pressures kept for one file at the end of a run: ``grid`` (R, n+1)
    Pa at the sample points t_0 .. t_n and ``nodes`` (R, n, G) Pa at the quadrature nodes
    of intervals 0 .. n-1 (receiver-major: each receiver's record is contiguous), the
    values the outputs pressure and interval_pressure take there. FMI 2 moves one scalar
    a value reference, so an importer that needs all of them every interval (a
    controller's identification, say) gets them here at a small fraction of the cost of
    reading them."""

    def __init__(self, radiator: Radiator, stop_time: float | None) -> None:
        self.radiator = radiator
        count = radiator.receivers.count
        nodes = radiator.quadrature_rule()[0].size
        span = None if stop_time is None else stop_time - radiator.start_time
        capacity = 1024 if span is None else max(1, math.ceil(span / radiator.sample_period
                                                             - 1e-6))
        self.grid = np.zeros((count, capacity + 1))  # t_0: the plate at rest, no sound
        self.nodes = np.zeros((count, capacity, nodes))
        self.intervals = 0

    def add(self) -> None:
        """Keep the interval just completed (after a step that ends on its end point)."""
        radiator = self.radiator
        done = radiator.completed_interval + 1
        if done == self.intervals:
            return
        position = (radiator.time - radiator.start_time) / radiator.sample_period
        if done != self.intervals + 1 or abs(position - done) > 1e-6:
            raise ValueError(
                f"pressure_record_file: the step to t = {radiator.time!r} s does not end on "
                f"the sample point it completes or passes more than one; record with "
                f"communication points on every sample point t_n = n sample_period and "
                f"steps of at most sample_period")
        if done > self.nodes.shape[1]:
            self.grid = np.concatenate([self.grid, np.zeros_like(self.grid[:, 1:])], axis=1)
            self.nodes = np.concatenate([self.nodes, np.zeros_like(self.nodes)], axis=1)
        self.nodes[:, done - 1] = radiator.interval_pressure().T
        self.grid[:, done] = radiator.pressure
        self.intervals = done

    def truncate(self, intervals: int) -> None:
        """Go back to the first ``intervals`` intervals (an FMU state restored)."""
        if intervals > self.intervals:
            raise ValueError(f"pressure_record_file: a state {intervals} intervals in cannot be "
                             f"restored after the record went back to {self.intervals}")
        self.intervals = intervals

    def write(self, path: Path, where: str) -> None:
        """Write the .npz to ``path`` (named ``where`` in a message) through a temporary
        file: a reader never sees half of it."""
        offsets, weights = self.radiator.quadrature_rule()
        n = self.intervals
        temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(temporary, "wb") as file:
                np.savez(file, grid=self.grid[:, :n + 1], nodes=self.nodes[:, :n],
                         offsets=offsets, weights=weights,
                         sample_period=self.radiator.sample_period,
                         start_time=self.radiator.start_time)
            os.replace(temporary, path)
        except OSError as error:
            temporary.unlink(missing_ok=True)
            raise ValueError(f"{where}: cannot write it ({error.strerror})") from None


def read_pressure_record(path: str | Path, mapped: bool = False) -> dict[str, np.ndarray]:
    """The arrays of a ``pressure_record_file`` (any .npz), as ``np.load`` gives them;
    with ``mapped``, those stored uncompressed (as np.savez writes them) are read-only
    memory maps of their place in the file instead of copies: nothing is read until
    used, and a map outlives the file's removal (POSIX)."""
    if not mapped:
        with np.load(path) as packed:
            return {name: packed[name] for name in packed.files}
    arrays: dict[str, np.ndarray] = {}
    with np.load(path) as packed, zipfile.ZipFile(path) as archive, open(path, "rb") as raw:
        for info in archive.infolist():
            name = info.filename.removesuffix(".npy")
            if info.compress_type != zipfile.ZIP_STORED:
                arrays[name] = packed[name]
                continue
            raw.seek(info.header_offset)
            local = raw.read(30)  # the member's local header; its name and extra field follow
            name_length, extra_length = struct.unpack("<HH", local[26:30])
            raw.seek(info.header_offset + 30 + name_length + extra_length)
            version = np.lib.format.read_magic(raw)
            header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                      else np.lib.format.read_array_header_2_0)
            shape, fortran, dtype = header(raw)
            if dtype.hasobject or 0 in shape or not shape:
                arrays[name] = packed[name]
                continue
            arrays[name] = np.memmap(raw, dtype=dtype, mode="r", offset=raw.tell(),
                                     shape=shape, order="F" if fortran else "C")
    return arrays
