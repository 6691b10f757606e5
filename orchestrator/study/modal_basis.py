"""The modal basis of actuator placement: a point's secondary path is the sum of the
acoustic modes' radiated unit responses weighted by their shapes there, so the
correlations of those modal paths with each other and with each impact's primary (the
``Basis``) are computed once, and the quadratic form of one force, or of several, at any
points is a small contraction of them. Derivation: docs/physics/control.md ("The
actuator placement map", "Several forces").
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.fft

from fmus.control.multichannel import BlockForm
from fmus.control.quadratic import QuadraticForm
from fmus.physics.plate import PlateModes
from orchestrator.impact.scenario import Scenario

from . import paths, thesis

REFERENCE = 4  # the thesis control position whose mode shapes drive every radiating mode
FREQUENCY_BLOCK = 256  # frequencies per product block: (256, Q, Q) complex, 9 MB at Q = 48
RANK_TOLERANCE = 1e-12  # a mode path's node components dropped: below this of the largest (2-norm)


@dataclass(frozen=True)
class Primary:
    """An impact's uncontrolled co-simulation as its record's channels: ``nodes`` (R, G, n)
    Pa, receiver r's pressure at quadrature node g of the intervals from grid point
    ``origin`` (the record's first) on; ``receiver_weights`` (R,) m^2 / (Pa s/m), area over
    the air's impedance, and ``node_weights`` (G,) s, the channels' energy weights;
    ``radiated`` the radiator FMU's energy of the whole run (J, the coupled runs' reference)."""

    nodes: np.ndarray
    receiver_weights: np.ndarray
    node_weights: np.ndarray
    origin: int
    radiated: float = float("nan")

    @classmethod
    def of(cls, pressures: paths.Pressures, origin: int, radiated: float = float("nan")
           ) -> Primary:
        """The record of ``pressures`` from grid point ``origin`` on."""
        return cls(np.ascontiguousarray(pressures.nodes[:, origin:, :].transpose(0, 2, 1)),
                   pressures.areas / pressures.impedance, pressures.node_weights, origin,
                   radiated)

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
    """Sums over channels: ``cross`` (N, K, K) J/N^2 = X_kl(tau) = sum w z_k(n + tau) z_l(n);
    ``linear`` (I, N, K) J/N =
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
    their ``correlations`` and the radiator's energy of each uncontrolled run
    (``uncontrolled``, J)."""

    modes: PlateModes
    impacts: tuple[int, ...]
    origins: tuple[int, ...]
    sample_period: float
    correlations: Correlations
    uncontrolled: tuple[float, ...]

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

    def shapes(self, points: list[tuple[float, float]] | np.ndarray) -> np.ndarray:
        """The acoustic mode shapes (P, K) at ``points`` (P, 2) in m."""
        return np.array([self.modes.shapes(float(x), float(y)) for x, y in points])

    def block_form(self, impact: int, points: list[tuple[float, float]] | np.ndarray,
                   length: int | None = None) -> BlockForm:
        """The energy (J) of impact ``impact`` with a force at each of ``points`` (m, 2) m,
        for records of ``length`` samples (the whole record by default): R_ab(tau) =
        phi_a' X(tau)' phi_b, b_a = phi_a . B."""
        i = self.impacts.index(impact)
        phi = self.shapes(points)
        n = self.length if length is None else length
        c = self.correlations
        return BlockForm(np.einsum("ak,tlk,bl->tab", phi, c.cross[:n], phi),
                         phi @ c.linear[i, :n].T, float(c.e0[i]))

    def save(self, path: Path) -> None:
        """Write to ``path`` (.npz), atomically."""
        temporary = path.with_name(f".{path.name}.tmp.npz")
        np.savez(temporary, impacts=self.impacts, origins=self.origins,
                 sample_period=self.sample_period, uncontrolled=self.uncontrolled,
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
                   Correlations(**sums), tuple(float(e) for e in fields["uncontrolled"]))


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
    return Primary.of(run.radiated, thesis.onset_grid(run, scenario.run["macro_step"]),
                      run.result.summary["radiated_energy_j"])


def correlations(modes: list[ModePath], primaries: list[Primary], length: int) -> Correlations:
    """The correlations of the channels (receiver r, node g) of some receivers, for records
    of ``length``. Mode k's channel is sum_a V_ga z_ra(n) (its ``ModePath``), so with
    w_r = area / impedance and w_g the node weights

        X_kl(tau) = sum_r w_r sum_(a of k, b of l) M_ab sum_n z_ra(n + tau) z_rb(n),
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
