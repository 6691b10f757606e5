"""The control problem's paths, identified by co-simulation through the FMUs.

- Primary: the acoustic modes' states at every macro grid point t_n = n T of the
  uncontrolled impact co-simulation (the ModalPlate FMU's outputs), radiated by the
  AcousticRadiator FMU.
- Secondary: the ModalPlate FMU alone, driven at the control point by a unit hat
  force centred at grid point 1 (its ``active_force`` input, an end-of-step value:
  1 N at t_1, 0 elsewhere), then radiated the same way. The plate keeps only its
  acoustic modes here: every mode moves independently, so they move exactly as in
  the full plate.
- Radiation: the radiator FMU publishes, after every sample interval, its pressures at
  the Gauss-Legendre nodes of its own energy integral over that interval
  (``interval_pressure``), so a channel (receiver, node) carries the continuous-time
  pressure at that node and the weighted sum of squares is the radiator's own energy
  (docs/physics/control.md, "The cost"). A co-simulation records them as it runs; a
  modal history (the secondary path's) is radiated by the radiator FMU alone, one step
  per interval.
  The radiator uses only the modal states at grid points (between them each mode moves
  under the linear force that joins them), so both give the same pressures.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tempfile
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmus.acoustic_radiator import read_pressure_record
from fmus.build import ensure_fmu
from fmus.control.pathfile import PLATE_KEYS, PathModel
from fmus.control.quadratic import Channels
from fmus.modal_plate import ACOUSTIC_MODE_SLOTS, ACTIVE_FORCES, CONTROL_POINTS
from fmus.physics.plate import Plate, PlateModes, plate_modes
from fmus.physics.radiation import gauss_count
from fmus.physics.receivers import hemisphere
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.cosim.slave import Slave
from orchestrator.impact.multirate import ImpactAlgorithm
from orchestrator.impact.result import RunResult
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import Scenario, scenario_from_dict

_RECEIVER_BLOCK = 32  # receivers read at once from a kept record (full size: 13 MB)
MODAL_OUTPUTS = tuple(f"modal_{kind}[{k}]" for kind in ("displacement", "velocity")
                      for k in range(1, ACOUSTIC_MODE_SLOTS + 1))


@dataclass(frozen=True)
class ModalHistory:
    """Acoustic modal displacement and velocity (n+1, 24) in m and m/s at t_n = n T."""

    sample_period: float
    q: np.ndarray
    v: np.ndarray

    @property
    def intervals(self) -> int:
        return self.q.shape[0] - 1


@dataclass(frozen=True)
class Pressures:
    """Radiated pressures of a modal history: ``nodes`` (R, n, G) Pa at t_n + ``offsets``
    (G,) s with quadrature ``node_weights`` (G,) s; ``grid`` (R, n+1) Pa at t_n;
    receiver ``areas`` (R,) m^2 and ``positions`` (R, 3) m; air ``impedance`` Pa s/m;
    ``energy`` J, the radiator FMU's own output at the end.

    Kept in a record ``file`` (``cosimulate`` and ``radiate`` with ``records``), nodes and
    grid are read-only maps of it: ``node_block`` then reads a block of receivers through
    a map of its own, so what was read does not stay resident, and a pickle of these
    Pressures names the file instead of copying the pressures."""

    nodes: np.ndarray
    offsets: np.ndarray
    node_weights: np.ndarray
    grid: np.ndarray
    areas: np.ndarray
    positions: np.ndarray
    impedance: float
    energy: float
    file: Path | None = None

    def __reduce__(self) -> str | tuple:
        if self.file is None:
            return super().__reduce__()
        return _kept_pressures, (self.file, self.offsets, self.node_weights, self.areas,
                                 self.positions, self.impedance, self.energy)

    def node_block(self, first: int, last: int) -> np.ndarray:
        """``nodes[first:last]`` (last - first, n, G) in Pa, a copy."""
        nodes = self.nodes
        if self.file is None or not isinstance(nodes, np.memmap):
            return np.array(nodes[first:last])
        block = np.memmap(self.file, dtype=nodes.dtype, mode="r",
                          offset=nodes.offset + first * nodes.strides[0],
                          shape=(last - first, *nodes.shape[1:]))
        return np.array(block)

    def discard(self) -> None:
        """Remove the record file, if kept (the maps already open stay valid: POSIX)."""
        if self.file is not None:
            with contextlib.suppress(PermissionError):  # Windows: mapped; goes with its folder
                self.file.unlink(missing_ok=True)

    def quadrature_energy(self) -> float:
        """sum_r dA_r sum_n sum_g w_g p^2 / (rho0 c0), J: the radiated energy (Gauss nodes)."""
        per_node = np.einsum("rng,g->r", self.nodes**2, self.node_weights)
        return float(self.areas @ per_node) / self.impedance

    def resampled(self, k: int) -> np.ndarray:
        """Pressures (R, n k) in Pa every T / k from t_0: the grid points, and in between
        the Lagrange interpolant through each interval's quadrature nodes and its end.
        Within an interval the radiator's pressure is a sum of damped exponentials of the
        acoustic modes (below half a cycle per interval), which these nodes resolve to
        about 1e-8 of its amplitude (tests/study/test_paths.py)."""
        count, intervals, inner = self.nodes.shape
        period = float(np.sum(self.node_weights))
        points = np.append(self.offsets, period)  # interpolation nodes in an interval, s
        targets = period * np.arange(1, k) / k
        weights = np.array([1.0 / np.prod(p - np.delete(points, i))
                            for i, p in enumerate(points)])  # barycentric weights
        gaps = targets[:, None] - points[None, :]  # (k - 1, G + 1)
        on_node = gaps == 0.0
        terms = weights / np.where(on_node, 1.0, gaps)
        lagrange = np.where(on_node.any(axis=1, keepdims=True), on_node,
                            terms / terms.sum(axis=1, keepdims=True))
        out = np.empty((count, intervals, k))
        out[:, :, 0] = self.grid[:, :intervals]
        for first in range(0, count, _RECEIVER_BLOCK):
            last = min(first + _RECEIVER_BLOCK, count)
            out[first:last, :, 1:] = (
                self.node_block(first, last) @ lagrange[:, :inner].T
                + self.grid[first:last, 1:, None] * lagrange[None, None, :, inner])
        return out.reshape(count, -1)

    def samples(self) -> np.ndarray:
        """The pressures of uniformly spaced nodes (``radiate(..., nodes=k)``) with the grid
        points, in time order: (R, n k) Pa every T / k, from t_0."""
        count, intervals, inner = self.nodes.shape
        out = np.empty((count, intervals, inner + 1))
        out[:, :, 0] = self.grid[:, :intervals]
        out[:, :, 1:] = self.nodes
        return out.reshape(count, -1)


@dataclass(frozen=True)
class CoSimulation:
    """An impact co-simulation: its result, its acoustic modal states and (if recorded)
    the radiated ``pressures`` at every macro grid point and quadrature node."""

    result: RunResult
    history: ModalHistory | None
    pressures: Pressures | None = None

    @property
    def pressure(self) -> np.ndarray | None:
        """Every receiver's pressure (R, n+1) in Pa at every macro grid point, if recorded."""
        return None if self.pressures is None else self.pressures.grid

    @property
    def radiated(self) -> Pressures:
        """``pressures`` of a run that recorded them (``cosimulate(..., pressures=True)``)."""
        assert self.pressures is not None, "the co-simulation recorded no pressures"
        return self.pressures


def acoustic_modes(scenario: Scenario) -> PlateModes:
    """The scenario's acoustic modes (below ``acoustic_frequency_limit``), in the order of
    the ModalPlate FMU's modal outputs and the radiator's modal inputs."""
    parameters = scenario.parameters["radiator"]
    plate = Plate(**{name: float(parameters[name]) for name in (
        "length_x", "length_y", "thickness", "density", "youngs_modulus", "poisson_ratio",
        "loss_factor")}, thesis_literal=bool(parameters["thesis_literal"]))
    return plate_modes(plate, 2.0 * math.pi * float(parameters["acoustic_frequency_limit"]))


def quadrature_nodes(scenario: Scenario) -> int:
    """Rows of the radiator FMU's ``interval_pressure`` in use: the nodes of its energy
    rule, for the scenario's acoustic modes (checked against the FMU when radiated)."""
    omega = float(acoustic_modes(scenario).omega.max())
    return gauss_count(2.0 * omega * float(scenario.parameters["radiator"]["sample_period"]))


def cosimulate(scenario: Scenario, pressures: bool = False,
               algorithm: ImpactAlgorithm | None = None, modal: bool = True,
               records: Path | None = None) -> CoSimulation:
    """Run the scenario's impact system (with ``algorithm``, the scenario's by default),
    recording the acoustic modal states at every macro grid point (unless ``modal`` is
    False: ``history`` is then None) and, with ``pressures``, the radiator FMU's
    pressures (its ``pressure_record_file``): read into memory, or, with a ``records``
    folder, kept there and mapped (``Pressures.file``; the caller removes it)."""
    T = scenario.run["macro_step"]
    observers = [MemoryObserver([f"plate.{name}" for name in MODAL_OUTPUTS], T)] if modal else []

    def history() -> ModalHistory | None:
        return modal_history(scenario, observers[0].time, observers[0].values) if modal else None

    if not pressures:
        result = run_scenario(scenario, observers=observers, algorithm=algorithm)
        return CoSimulation(result, history())
    with _record_file(records) as record:
        given = {table: dict(values) for table, values in scenario.given.items()}
        given.setdefault("radiator", {})["pressure_record_file"] = str(record)
        result = run_scenario(scenario_from_dict(given, scenario.source), observers=observers,
                              algorithm=algorithm)
        radiated = recorded_pressures(scenario, record,
                                      float(result.summary["radiated_energy_j"]),
                                      kept=records is not None)
    return CoSimulation(dataclasses.replace(result, scenario=scenario), history(), radiated)


@contextmanager
def _record_file(records: Path | None) -> Iterator[Path]:
    """A new file name for a pressure record (0.2 GB at full size): in ``records``, where
    it stays, or in a temporary folder removed after the block."""
    if records is not None:
        records.mkdir(parents=True, exist_ok=True)
        yield records / f"pressures-{uuid.uuid4().hex}.npz"  # new: the radiator overwrites none
        return
    with tempfile.TemporaryDirectory(prefix="impactnoise-pressures-") as folder:
        yield Path(folder) / "pressures.npz"


def recorded_pressures(scenario: Scenario, file: Path, energy: float,
                       kept: bool = False) -> Pressures:
    """The Pressures of a radiator FMU's ``pressure_record_file`` (``energy`` J, its
    energy output at the end): copies in memory, or, ``kept``, read-only maps of the
    file, which must then stay until they are dropped (``Pressures.file``)."""
    record = read_pressure_record(file, mapped=kept)
    grid, nodes, offsets, weights = (record[k] for k in ("grid", "nodes", "offsets", "weights"))
    if offsets.size != quadrature_nodes(scenario):
        raise ValueError(f"radiator: {offsets.size} quadrature nodes, "
                         f"{quadrature_nodes(scenario)} expected")
    parameters = scenario.parameters["radiator"]
    count = grid.shape[0]
    receivers = hemisphere(count, float(parameters["receiver_radius"]),
                           (0.5 * float(parameters["length_x"]),
                            0.5 * float(parameters["length_y"]), 0.0))
    impedance = float(parameters["air_density"]) * float(parameters["sound_speed"])
    return Pressures(nodes, offsets, weights, grid, np.array(receivers.weights),
                     np.array(receivers.positions), impedance, energy,
                     Path(file) if kept else None)


def _kept_pressures(file: Path, offsets: np.ndarray, node_weights: np.ndarray,
                    areas: np.ndarray, positions: np.ndarray, impedance: float,
                    energy: float) -> Pressures:
    """Pressures kept in ``file``, mapped again (how they are unpickled)."""
    record = read_pressure_record(file, mapped=True)
    return Pressures(record["nodes"], offsets, node_weights, record["grid"], areas, positions,
                     impedance, energy, file)


def secondary_history(scenario: Scenario, duration: float | None = None,
                      point: int = 1) -> ModalHistory:
    """The acoustic modes' response to a unit hat force centred at t_1 at the scenario's
    control point ``point`` (1 to [plate] control_count), over ``duration`` s (the
    scenario's stop time by default)."""
    count = int(scenario.parameters["plate"]["control_count"])
    if not 1 <= point <= count:
        raise ValueError(f"control point {point} must be 1 to [plate] control_count = {count}")
    duration = scenario.run["stop_time"] if duration is None else duration
    steps = round(duration / scenario.run["macro_step"])
    unit = np.zeros((count, steps))
    unit[point - 1, 0] = 1.0
    return forced_history(scenario, active_force=unit)


def forced_history(scenario: Scenario, active_force: np.ndarray | None = None,
                   contact_force: np.ndarray | None = None) -> ModalHistory:
    """The acoustic modes of the ModalPlate FMU alone, driven at its impact point and its
    first A control points by force records (N), ``active_force`` (M,) for the first or
    (A, M): sample n is the force at t_(n+1), linear in between (the plate's end-of-step
    inputs), for as many macro steps as the records hold."""
    T = scenario.run["macro_step"]
    active = np.zeros((1, 0)) if active_force is None else np.atleast_2d(
        np.asarray(active_force, dtype=float))
    contact = np.zeros(0) if contact_force is None else np.asarray(contact_force, dtype=float)
    steps = max(active.shape[1], contact.size)
    forces = np.zeros((steps, 1 + active.shape[0]))
    forces[:contact.size, 0] = contact
    forces[:active.shape[1], 1:] = active.T
    parameters = dict(scenario.parameters["plate"])
    parameters["mode_frequency_limit"] = parameters["acoustic_frequency_limit"]
    with Slave(ensure_fmu("ModalPlate"), "plate") as plate:
        plate.set_values(parameters)
        plate.initialize(0.0)
        outputs = plate.handle(MODAL_OUTPUTS)
        inputs = plate.handle(["contact_force", *ACTIVE_FORCES[:active.shape[0]]])
        rows = [outputs.get().copy()]
        for n in range(steps):
            inputs.set(forces[n])
            plate.do_step(n * T, T)
            rows.append(outputs.get().copy())
    return modal_history(scenario, np.arange(steps + 1) * T, np.array(rows))


def modal_history(scenario: Scenario, time: np.ndarray, values: np.ndarray) -> ModalHistory:
    """The ModalHistory of recorded MODAL_OUTPUTS (``values`` (n+1, 48), columns in that
    order) at ``time`` (s), which must be the macro grid n T."""
    T = scenario.run["macro_step"]
    if not np.allclose(time, np.arange(time.size) * T, rtol=0.0, atol=1e-9 * T):
        raise ValueError("modal history: samples are not on the macro grid n T")
    half = values.shape[1] // 2
    return ModalHistory(T, values[:, :half], values[:, half:])


def radiate(scenario: Scenario, history: ModalHistory, nodes: int | None = None,
            records: Path | None = None) -> Pressures:
    """Pressures of ``history`` at every receiver through the AcousticRadiator FMU (its
    ``pressure_record_file``): at the grid points and the Gauss nodes of its energy rule
    (``nodes`` None), or at the grid points and the k - 1 points j T / k of every
    interval (``nodes`` = k, then ``samples``; the FMU stepped to each). ``records``: as
    in ``cosimulate``."""
    parameters = dict(scenario.parameters["radiator"])
    count = int(parameters["receiver_count"])
    T = history.sample_period
    offsets = T * np.arange(1, nodes) / nodes if nodes else np.zeros(0)
    uniform = np.empty((count, history.intervals, offsets.size))
    with _record_file(records) as record:
        parameters["pressure_record_file"] = str(record)
        with Slave(ensure_fmu("AcousticRadiator"), "radiator") as radiator:
            radiator.set_values(parameters)
            radiator.initialize(0.0, history.intervals * T)
            inputs = radiator.handle(MODAL_OUTPUTS)
            pressure = radiator.handle([f"pressure[{r}]" for r in range(1, count + 1)])
            for n in range(history.intervals):
                inputs.set(np.concatenate([history.q[n], history.v[n]]))
                t = n * T
                for j, u in enumerate(offsets):
                    radiator.do_step(t, n * T + u - t)
                    t = n * T + u
                    uniform[:, n, j] = pressure.get()
                radiator.do_step(t, (n + 1) * T - t)
            energy = float(radiator.get("energy"))
            radiator.terminate()
        radiated = recorded_pressures(scenario, record, energy, kept=records is not None)
    if not nodes:
        return radiated
    return dataclasses.replace(radiated, nodes=uniform, offsets=offsets,
                               node_weights=np.full(offsets.size, T / nodes))


def channels(primary: Pressures | None, secondary: Pressures, origin: int = 0) -> Channels:
    """The Gauss-node channels of a record whose sample 0 is grid point ``origin``.

    Channel c = (receiver r, node g): primary d_c(n) = p(t_(origin+n) + u_g), path
    h_c(m) = the secondary pressure m intervals after its hat's centre (t_1). Without
    a ``primary``, the paths alone (primary records of 0 samples)."""
    count, _, nodes = secondary.nodes.shape
    weights = np.outer(secondary.areas, secondary.node_weights).ravel() / secondary.impedance
    records = np.zeros((count * nodes, 0)) if primary is None else NodeRecords(primary, origin)
    return Channels(records, NodeRecords(secondary, 1), weights,
                    np.repeat(np.arange(count), nodes))


class NodeRecords:
    """The channels' records (R G, n - start) in Pa from interval ``start`` (channel
    r G + g is receiver r at node g), a chunk of channels at a time (``rows``), not
    held whole (0.2 GB at full size): read through ``Pressures.node_block``."""

    def __init__(self, pressures: Pressures, start: int) -> None:
        self.pressures, self.start = pressures, start
        count, intervals, per = pressures.nodes.shape
        self.shape = (count * per, intervals - start)

    def __array__(self, dtype: np.dtype | None = None, copy: bool | None = None) -> np.ndarray:
        """Every record at once (C, n - start), for a reader that needs them whole."""
        return self.rows(np.arange(self.shape[0])).astype(dtype or float, copy=False)

    def rows(self, channels: np.ndarray) -> np.ndarray:
        """The records (len(channels), n - start) in Pa of channels r G + g."""
        per = self.pressures.nodes.shape[2]
        first, last = int(channels.min()) // per, int(channels.max()) // per + 1
        block = np.empty((last - first, per, self.shape[1]))
        block[...] = self.pressures.node_block(first, last)[:, self.start:, :].transpose(0, 2, 1)
        return block.reshape(-1, self.shape[1])[channels - first * per]


def path_model(scenario: Scenario, secondary: Pressures | Sequence[Pressures],
               receivers: list[int] | None = None) -> PathModel:
    """The sampled secondary paths for the LMS controller FMU (receivers 1-based, all by
    default): path[r, m] = pressure at grid point m after the hat's centre; with one
    ``secondary`` per control point of the scenario (its [plate] control_count), path[r,
    a, m] that of control point a + 1."""
    several = not isinstance(secondary, Pressures)
    each = list(secondary) if not isinstance(secondary, Pressures) else [secondary]
    plate = scenario.parameters["plate"]
    if len(each) != int(plate["control_count"]):
        raise ValueError(f"{len(each)} secondary paths for [plate] control_count = "
                         f"{plate['control_count']} control points")
    secondary = each[0]
    count = secondary.grid.shape[0]
    chosen = np.arange(1, count + 1) if receivers is None else np.asarray(receivers, dtype=int)
    if chosen.min() < 1 or chosen.max() > count:
        raise ValueError(f"receivers {receivers} must be within 1..{count}")
    T = scenario.run["macro_step"]
    radiator = scenario.parameters["radiator"]
    points = tuple((float(plate[x]), float(plate[y])) for x, y in CONTROL_POINTS[:len(each)])
    grids = np.stack([p.grid[chosen - 1, 1:] for p in each], axis=1)  # (R, A, L)
    return PathModel(
        path=grids if several else grids[:, 0], receivers=chosen,
        weights=secondary.areas[chosen - 1] * T / secondary.impedance, sample_period=T,
        control_point=points if several else points[0],
        plate={k: float(plate[k]) for k in PLATE_KEYS},
        receiver_radius=float(radiator["receiver_radius"]),
        sound_speed=float(radiator["sound_speed"]),
        receiver_count=int(radiator["receiver_count"]),
        air_density=float(radiator["air_density"]),
        acoustic_frequency_limit=float(radiator["acoustic_frequency_limit"]))
