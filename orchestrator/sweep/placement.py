"""The actuator placement map: what the exact optimum achieves with the control force at
any point of the plate, for each of the thesis's impact positions (reductions in dB re
the uncontrolled radiated energy of the record; negative: quieter).

A point's secondary path is the sum of the acoustic modes' radiated unit responses
weighted by their shapes there, so the correlations of those modal paths (the ``Basis``)
are computed once, and a point costs a K x K contraction and a Toeplitz solve; at a
control position it is the thesis study's exact optimum. The derivation:
docs/physics/control.md, "The actuator placement map".
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.fft
from distributed import Client, Future

from fmus.control.optimum import exact_optimum
from fmus.control.quadratic import QuadraticForm
from fmus.physics.plate import PlateModes
from orchestrator.impact.scenario import Scenario
from orchestrator.study import cases, paths, thesis
from orchestrator.study.identification import reduction_db, rms

from .config import Sweep, SweepError, check_count, check_keys
from .engine import CaseResult, Plan, npy_bytes, share, submit

REFERENCE = 4  # the thesis control position whose mode shapes drive every radiating mode
RECEIVER_CHUNK = 17  # receivers per correlation task at most, in equal chunks (513: 31)
FREQUENCY_BLOCK = 256  # frequencies per product block: (256, Q, Q) complex, 9 MB at Q = 48
RANK_TOLERANCE = 1e-12  # a mode path's node components dropped: below this of the largest (2-norm)
SIZES = {"full": cases.FULL, "quick": cases.QUICK}
SETTINGS = {"physics": "correct", "size": "full", "grid": [20, 20], "impacts": [1, 2, 3],
            "controls": True, "points": []}
BASIS_FILE = "basis.npz"


@dataclass(frozen=True)
class Primary:
    """An impact's uncontrolled co-simulation as its record's channels: ``nodes`` (R, G, n)
    Pa, receiver r's pressure at quadrature node g of the intervals from grid point
    ``origin`` (the record's first) on; ``receiver_weights`` (R,) m^2 / (Pa s/m), area over
    the air's impedance, and ``node_weights`` (G,) s, the channels' energy weights."""

    nodes: np.ndarray
    receiver_weights: np.ndarray
    node_weights: np.ndarray
    origin: int

    @classmethod
    def of(cls, pressures: paths.Pressures, origin: int) -> Primary:
        """The record of ``pressures`` from grid point ``origin`` on."""
        return cls(np.ascontiguousarray(pressures.nodes[:, origin:, :].transpose(0, 2, 1)),
                   pressures.areas / pressures.impedance, pressures.node_weights, origin)

    def receivers(self, rows: slice) -> Primary:
        """The record of the receivers ``rows`` alone (a copy: a view would keep the
        whole record in memory as long as the part is held)."""
        return dataclasses.replace(self, nodes=self.nodes[rows].copy(),
                                   receiver_weights=self.receiver_weights[rows].copy())


@dataclass(frozen=True)
class ModePath:
    """A mode's radiated pressures at the radiator's quadrature nodes, factored: receiver r,
    node g, interval n is sum_a ``basis``[g, a] ``coefficients``[r, a, n] Pa (``basis``
    (G, A) orthonormal columns, ``coefficients`` (R, A, n))."""

    basis: np.ndarray
    coefficients: np.ndarray

    @classmethod
    def of(cls, pressures: paths.Pressures) -> ModePath:
        """The factors of ``pressures.nodes``: the principal node components whose 2-norm
        over every receiver and interval exceeds RANK_TOLERANCE of the largest's (what is
        dropped is measured, not estimated: the pressures are their components in an
        orthonormal basis of the nodes)."""
        count, intervals, nodes = pressures.nodes.shape
        flat = pressures.nodes.reshape(-1, nodes)
        basis = np.linalg.eigh(flat.T @ flat)[1][:, ::-1]  # (G, G), largest component first
        components = flat @ basis
        norms = np.sqrt(np.einsum("ij,ij->j", components, components))
        rank = max(1, int(np.count_nonzero(norms > RANK_TOLERANCE * norms.max())))
        coefficients = components[:, :rank].reshape(count, intervals, rank).transpose(0, 2, 1)
        return cls(np.ascontiguousarray(basis[:, :rank]), np.ascontiguousarray(coefficients))

    def receivers(self, rows: slice) -> ModePath:
        """The path of the receivers ``rows`` alone (a copy, as ``Primary.receivers``)."""
        return dataclasses.replace(self, coefficients=self.coefficients[rows].copy())


@dataclass(frozen=True)
class Correlations:
    """Sums over channels: ``cross`` (N, K, K) J/N^2 = X_kl(tau); ``linear`` (I, N, K) J/N =
    B_k(j) per impact; ``e0`` (I,) J, the uncontrolled energy of each impact's record."""

    cross: np.ndarray
    linear: np.ndarray
    e0: np.ndarray

    def __add__(self, other: Correlations) -> Correlations:
        return Correlations(self.cross + other.cross, self.linear + other.linear,
                            self.e0 + other.e0)


@dataclass(frozen=True)
class Basis:
    """What every case reads: the acoustic ``modes``, the ``impacts`` (thesis numbers) and
    their records' first grid points ``origins`` (at t = n T, ``sample_period`` T in s),
    and their ``correlations``."""

    modes: PlateModes
    impacts: tuple[int, ...]
    origins: tuple[int, ...]
    sample_period: float
    correlations: Correlations

    @property
    def length(self) -> int:
        """Record length N (samples)."""
        return self.correlations.cross.shape[0]

    def form(self, impact: int, x: float, y: float) -> QuadraticForm:
        """The energy (J) of impact ``impact`` as a function of the force record at (x, y) m,
        summed over receivers (one row)."""
        i = self.impacts.index(impact)
        phi = self.modes.shapes(x, y)
        c = self.correlations
        r = c.cross.reshape(c.cross.shape[0], -1) @ np.outer(phi, phi).ravel()
        return QuadraticForm(r[None], (c.linear[i] @ phi)[None], c.e0[i:i + 1])

    def save(self, path: Path) -> None:
        """Write to ``path`` (.npz), atomically."""
        temporary = path.with_name(f".{path.name}.tmp.npz")
        np.savez(temporary, impacts=self.impacts, origins=self.origins,
                 sample_period=self.sample_period,
                 **{f"modes_{k}": v for k, v in dataclasses.asdict(self.modes).items()},
                 **{f"correlations_{k}": v
                    for k, v in dataclasses.asdict(self.correlations).items()})
        os.replace(temporary, path)

    @classmethod
    def load(cls, path: Path) -> Basis:
        """Read what ``save`` wrote."""
        with np.load(path) as data:
            fields = {name: data[name] for name in data.files}
        modes = {k.removeprefix("modes_"): (float(v) if v.ndim == 0 else v)
                 for k, v in fields.items() if k.startswith("modes_")}
        sums = {k.removeprefix("correlations_"): v for k, v in fields.items()
                if k.startswith("correlations_")}
        return cls(PlateModes(**modes),  # type: ignore[arg-type]  # arrays and floats by name
                   tuple(int(i) for i in fields["impacts"]),
                   tuple(int(i) for i in fields["origins"]), float(fields["sample_period"]),
                   Correlations(**sums))


def modal_responses(reference: Scenario) -> paths.ModalHistory:
    """The acoustic modes' responses (n+1, K) to a unit modal hat force centred at t_1."""
    history = paths.secondary_history(reference)
    modes = paths.acoustic_modes(reference)
    plate = reference.parameters["plate"]
    phi = modes.shapes(float(plate["control_x"]), float(plate["control_y"]))
    if np.min(np.abs(phi)) < 0.1:
        raise ValueError(f"placement: the reference point ({plate['control_x']}, "
                         f"{plate['control_y']}) m barely drives a radiating mode "
                         f"(|phi| = {np.min(np.abs(phi)):.3g} < 0.1)")
    count = modes.count
    return paths.ModalHistory(history.sample_period, history.q[:, :count] / phi,
                              history.v[:, :count] / phi)


def mode_path(reference: Scenario, responses: paths.ModalHistory, k: int) -> ModePath:
    """The radiated pressures of mode k's unit response alone (the radiator FMU), factored."""
    q = np.zeros((responses.q.shape[0], len(paths.MODAL_OUTPUTS) // 2))
    v = np.zeros_like(q)
    q[:, k], v[:, k] = responses.q[:, k], responses.v[:, k]
    return ModePath.of(paths.radiate(reference, paths.ModalHistory(responses.sample_period, q, v)))


def impact_primary(scenario: Scenario) -> Primary:
    """An impact co-simulated uncontrolled, as the thesis study does (its primary paths)."""
    run = paths.cosimulate(scenario, pressures=True, modal=False)
    return Primary.of(run.radiated, thesis.onset_grid(run, scenario.run["macro_step"]))


def correlations(modes: list[ModePath], primaries: list[Primary], length: int) -> Correlations:
    """The correlations of the channels (receiver r, node g) of some receivers, for records
    of ``length``. Mode k's channel is sum_a V_ga z_ra(n) (its ``ModePath``), so with
    w_r = area / impedance and w_g the node weights

        X_kl(tau) = sum_r w_r sum_(a of k, b of l) M_ab sum_n z_ra(n) z_rb(n + tau),
        M = V^T diag(w_g) V,

    over the Q components a of every mode (spectra of Q series per receiver, not K G);
    B_k the same with the primary's channels taken onto V diag(w_g)."""
    first = primaries[0]
    receiver = first.receiver_weights  # (R,) m^2 / (Pa s/m)
    basis = np.concatenate([m.basis for m in modes], axis=1)  # (G, Q)
    owner = np.repeat(np.arange(len(modes)), [m.basis.shape[1] for m in modes])
    blocks = (owner == np.arange(len(modes))[:, None]).astype(float)  # (K, Q) 1: a of k
    onto = first.node_weights[:, None] * basis  # (G, Q) s
    mass = basis.T @ onto  # M (Q, Q)
    z = np.concatenate([m.coefficients[:, :, 1:] for m in modes], axis=1)  # (R, Q, L)
    d = [p.nodes for p in primaries]  # (R, G, n) each
    size = scipy.fft.next_fast_len(max(max(x.shape[2] for x in d), z.shape[2] + length - 1),
                                   real=True)
    frequencies = size // 2 + 1
    spectra = np.ascontiguousarray(scipy.fft.rfft(z, size, axis=2).transpose(2, 0, 1))  # F R Q
    del z
    primary = np.empty((frequencies, receiver.size, len(d), basis.shape[0]), dtype=complex)
    for i, x in enumerate(d):
        primary[:, :, i, :] = scipy.fft.rfft(x, size, axis=2).transpose(2, 0, 1)
    cross = np.empty((frequencies, len(modes), len(modes)), dtype=complex)
    linear = np.empty((len(d), frequencies, len(modes)), dtype=complex)
    for f in range(0, frequencies, FREQUENCY_BLOCK):  # the (F, Q, Q) products a block at a time
        band = slice(f, f + FREQUENCY_BLOCK)
        weighted = spectra[band].conj() * receiver[:, None]
        products = spectra[band].transpose(0, 2, 1) @ weighted  # (f, Q, Q)
        products *= mass
        cross[band] = blocks @ (products @ blocks.T)
        by_node = weighted.transpose(0, 2, 1) @ primary[band].reshape(
            weighted.shape[0], receiver.size, -1)  # (f, Q, I G)
        linear[:, band] = np.einsum("fqig,gq->ifq", by_node.reshape(
            weighted.shape[0], owner.size, len(d), -1), onto) @ blocks.T  # (I, f, K)
    e0 = np.array([receiver @ (np.sum(x * x, axis=2) @ first.node_weights) for x in d])
    return Correlations(scipy.fft.irfft(cross, size, axis=0)[:length],
                        scipy.fft.irfft(linear, size, axis=1)[:, :length], e0)


def basis(client: Client, size: cases.Size, physics: str, impacts: list[int]) -> Future:
    """The basis of the placement map on ``client``'s cluster: one plate run, a radiator
    run per mode and an impact co-simulation per impact at once, then the correlations
    receiver chunk by chunk, summed pairwise. Every task's key is a digest of its
    function and inputs (``submit``): sweeps sharing a scheduler share only equal tasks."""
    reference = thesis.case_scenario(size, physics, 1, REFERENCE)
    # the impact co-simulations, the longest tasks, first: no worker waits on one at the end
    primaries = [submit(client, impact_primary, thesis.case_scenario(size, physics, i, i),
                        priority=1) for i in impacts]
    responses = submit(client, modal_responses, reference, priority=1)
    modes = [submit(client, mode_path, reference, responses, k)
             for k in range(paths.acoustic_modes(reference).count)]
    origins = [submit(client, _origin, p) for p in primaries]
    receivers = int(reference.parameters["radiator"]["receiver_count"])
    length = round(size.record / reference.run["macro_step"])
    parts = []
    for chunk in np.array_split(np.arange(receivers), math.ceil(receivers / RECEIVER_CHUNK)):
        rows = slice(int(chunk[0]), int(chunk[-1]) + 1)
        parts.append(submit(
            client, correlations, [submit(client, _receivers, m, rows) for m in modes],
            [submit(client, _receivers, p, rows) for p in primaries], length))
    while len(parts) > 1:
        parts = [submit(client, _add, *parts[i:i + 2]) if i + 1 < len(parts) else parts[i]
                 for i in range(0, len(parts), 2)]
    return submit(client, Basis, paths.acoustic_modes(reference), tuple(impacts),
                  submit(client, tuple, origins), reference.run["macro_step"], parts[0])


def evaluate(basis: Basis, case: dict) -> CaseResult:
    """The exact optimum with the control force at the case's point (x_m, y_m): its record
    (N) starts at ``record_start_s``, every ``sample_period``."""
    form = basis.form(case["impact"], case["x_m"], case["y_m"])
    record = exact_optimum(form, 0)
    energy = form.energy(record)
    start = basis.origins[basis.impacts.index(case["impact"])] * basis.sample_period
    return CaseResult({"reduction_db": reduction_db(energy, float(form.e0[0])),
                       "controlled_energy_j": energy, "uncontrolled_energy_j": float(form.e0[0]),
                       "force_rms_n": rms(record), "force_peak_n": float(np.abs(record).max()),
                       "record_start_s": start}, {"record.npy": npy_bytes(record)})


def plan(sweep: Sweep, say: Callable[[str], None] = lambda _: None) -> Plan:
    """The placement sweep of a sweep file's [placement] table (checked here); says how
    many cases it has (more than MAX_CASES are refused)."""
    given = sweep.tables.get("placement", {})
    check_keys(sweep, "placement", given, SETTINGS)
    settings = {**SETTINGS, **given}
    where = f"{sweep.path}: [placement]"
    physics = settings["physics"]
    if physics not in cases.PHYSICS:
        raise SweepError(f"{where} physics = {physics!r}; allowed: {sorted(cases.PHYSICS)}")
    if settings["size"] not in SIZES:
        raise SweepError(f"{where} size = {settings['size']!r}; allowed: {sorted(SIZES)}")
    grid = settings["grid"]
    if not (isinstance(grid, list) and len(grid) == 2 and all(
            isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= 200 for n in grid)):
        raise SweepError(f"{where} grid = {grid!r} must be [nx, ny], whole numbers in 0..200 "
                         f"(0: no grid)")
    impacts = settings["impacts"]
    if not (isinstance(impacts, list) and impacts and set(impacts) <= set(cases.IMPACTS)
            and len(set(impacts)) == len(impacts)):
        raise SweepError(f"{where} impacts = {impacts!r} must be distinct impact positions "
                         f"among {sorted(cases.IMPACTS)}")
    if not isinstance(settings["controls"], bool):
        raise SweepError(f"{where} controls = {settings['controls']!r} must be true or false")
    size = SIZES[settings["size"]]
    plate = thesis.case_scenario(size, physics, 1, 1).parameters["plate"]
    lx, ly = float(plate["length_x"]), float(plate["length_y"])
    points = settings["points"]
    if not isinstance(points, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(
                isinstance(c, int | float) and not isinstance(c, bool) for c in p)
            and 0 < p[0] < lx and 0 < p[1] < ly for p in points):
        raise SweepError(f"{where} points = {points!r} must be a list of [x, y] in m inside "
                         f"the plate (0, {lx:g}) x (0, {ly:g})")
    count = grid[0] * grid[1] + len(cases.CONTROLS) * settings["controls"] + len(points)
    check_count(sweep, count * len(impacts), f"[placement] grid {grid}, {len(impacts)} "
                f"impact position(s) and {count - grid[0] * grid[1]} more point(s)")
    if count:
        say(f"placement sweep {sweep.name}: {count * len(impacts)} cases planned ({count} "
            f"points x {len(impacts)} impact positions)")
    sites = placement_sites(grid, (lx, ly), settings["controls"], points)
    if not sites:
        raise SweepError(f"{where}: no point to evaluate (grid [0, 0], no controls, no points)")
    planned = {f"impact-{i}-{name}": {"impact": i, **site}
               for i in sorted(impacts) for name, site in sites.items()}

    def prepare(client: Client, shared: Path) -> Future:
        path = shared / BASIS_FILE
        if path.exists():
            return share(client, "placement-basis", Basis.load(path))
        future = basis(client, size, physics, sorted(impacts))
        computed = future.result()
        computed.save(path)
        return share(client, "placement-basis", computed)

    return Plan("placement", planned, evaluate, prepare, describe,
                {"settings": settings, "cases": planned},
                lambda folder, rows: placement_maps(folder, rows, (lx, ly), grid),
                {"settings": settings})


def placement_sites(grid: list[int], plate: tuple[float, float], controls: bool,
                    points: list[list[float]]) -> dict[str, dict]:
    """Named control points: the grid's cell centres, the thesis's control positions and
    the given points (x_m, y_m in m; grid_x, grid_y the cell, null off the grid)."""
    (nx, ny), (lx, ly) = grid, plate
    sites = {f"grid-{i:03d}-{j:03d}": {"site": "grid", "x_m": (i + 0.5) * lx / nx,
                                       "y_m": (j + 0.5) * ly / ny, "grid_x": i, "grid_y": j}
             for i in range(nx) for j in range(ny)}
    if controls:
        sites.update({f"control-{c}": {"site": f"control {c}", "x_m": x, "y_m": y,
                                       "grid_x": None, "grid_y": None}
                      for c, (x, y) in cases.CONTROLS.items()})
    sites.update({f"point-{n}": {"site": f"point {n}", "x_m": float(x), "y_m": float(y),
                                 "grid_x": None, "grid_y": None}
                  for n, (x, y) in enumerate(points, start=1)})
    return sites


def describe(row: dict) -> str:
    return f"({row['x_m']:.3f}, {row['y_m']:.3f}) m: {row['reduction_db']:.2f} dB"


def placement_maps(folder: Path, rows: dict[str, dict], plate: tuple[float, float],
                   grid: list[int]) -> list[str]:
    """A heat map per impact position whose grid is complete (placement-impact-<i>.png),
    and the best point of each (best.json); returns what to print."""
    from matplotlib.figure import Figure

    lines, best = [], {}
    nx, ny = grid
    for impact in sorted({row["impact"] for row in rows.values()}):
        mine = [row for row in rows.values() if row["impact"] == impact]
        cells = [row for row in mine if row["site"] == "grid"]
        top = min(mine, key=lambda row: row["reduction_db"])
        best[impact] = top
        lines.append(f"impact {impact}: best point {top['site']} ({top['x_m']:.3f}, "
                     f"{top['y_m']:.3f}) m, {top['reduction_db']:.2f} dB re uncontrolled")
        if not cells or len(cells) < nx * ny:
            continue
        values = np.full((ny, nx), math.nan)
        for row in cells:
            values[row["grid_y"], row["grid_x"]] = row["reduction_db"]
        figure = Figure(figsize=(7.0, 5.5), layout="constrained")
        axes = figure.add_subplot()
        mesh = axes.pcolormesh(np.linspace(0, plate[0], nx + 1), np.linspace(0, plate[1], ny + 1),
                               values, cmap="viridis")
        figure.colorbar(mesh, ax=axes, label="exact optimum's reduction, dB re uncontrolled "
                                             "radiated energy")
        for row in mine:
            if row["site"].startswith("control"):
                axes.plot(row["x_m"], row["y_m"], "o", mfc="none", mec="white", mew=1.5)
                axes.annotate(f"C{row['site'].split()[1]} {row['reduction_db']:.1f} dB",
                              (row["x_m"], row["y_m"]), xytext=(5, 5),
                              textcoords="offset points", color="white", fontsize=8)
        axes.plot(top["x_m"], top["y_m"], "*", color="orange", markersize=14,
                  label=f"best: {top['reduction_db']:.1f} dB")
        axes.plot(*cases.IMPACTS[impact], "x", color="red", markersize=10, mew=2,
                  label=f"impact position {impact}")
        axes.set(xlabel="x (m)", ylabel="y (m)", aspect="equal",
                 title=f"Control force placement, impact position {impact} "
                       f"{cases.IMPACTS[impact]} m")
        axes.legend(loc="upper right", fontsize=8)
        path = folder / f"placement-impact-{impact}.png"
        figure.savefig(path, dpi=120)
        lines.append(f"impact {impact}: map {path}")
    (folder / "best.json").write_text(json.dumps(best, indent=2) + "\n")
    return lines


def _origin(primary: Primary) -> int:
    return primary.origin


def _receivers(value: ModePath | Primary, rows: slice) -> ModePath | Primary:
    """The part of ``value`` at the receivers ``rows``."""
    return value.receivers(rows)


def _add(a: Correlations, b: Correlations) -> Correlations:
    return a + b
