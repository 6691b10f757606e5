"""The best sets of 1, 2 and 3 actuator points on the modal basis, by the exact optimum of
several forces (reductions in dB re the uncontrolled radiated energy; negative: quieter).

Every set is first screened on the first SCREEN_RECORD s of its force records: the exact
optimum with the records zero beyond, a force that can be played, so its energy is an
upper bound of the whole record's optimum. The FINALISTS best screened sets are then
solved on the whole record and the best of those is the answer. Single points and pairs
are screened exhaustively (every site, every pair of sites); triples by a greedy step
from each of the STARTS best pairs and local exchange (a point of the set replaced by any
other site, while that lowers the screened energy). Derivation and the measured screen error:
docs/physics/control.md ("Several forces").
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from fmus.control.multichannel import BlockToeplitz, levinson, solve

from .identification import reduction_db
from .modal_basis import Basis

SCREEN_RECORD = 0.02  # s of force record on which every set is screened
FINALISTS = 8  # the screened best, solved on the whole record
STARTS = 8  # the screened best pairs from which the triple search starts
BATCH = 2000  # sets screened at once: about 0.6 MB each at 3 forces and 100 samples


@dataclass(frozen=True)
class Choice:
    """A set of actuator points (indices into the sites) and its exact optimum on the whole
    record: ``energy`` in J, ``records`` (m, N) in N; ``screened`` its energy on the
    screen (J), ``rank`` its place among the screened finalists (0: the screen's best)."""

    sites: tuple[int, ...]
    energy: float
    screened: float
    rank: int
    records: np.ndarray

    def reduction_db(self, uncontrolled: float) -> float:
        """10 log10(E / E_uncontrolled), dB."""
        return reduction_db(self.energy, uncontrolled)


class Screen:
    """The correlations of an impact at P sites for the first ``length`` samples:
    R_pq(tau) of any two sites (n, P, P) in J/N^2 and b_p (P, n) in J/N; ``effort`` the
    weight of each force as a fraction of its own R_aa(0)."""

    def __init__(self, basis: Basis, impact: int, shapes: np.ndarray, length: int,
                 effort: float) -> None:
        c, i = basis.correlations, basis.impacts.index(impact)
        self.pairs = np.einsum("pk,tlk,ql->tpq", shapes, c.cross[:length], shapes)
        self.linear = shapes @ c.linear[i, :length].T
        self.e0 = float(c.e0[i])
        self.effort = effort

    def energies(self, sets: np.ndarray) -> np.ndarray:
        """The screened energy (S,) in J of S sets (S, m) of sites: one Levinson pass (its
        residual is about 1e-10 of b, enough to rank)."""
        out = np.empty(len(sets))
        for start in range(0, len(sets), BATCH):
            chosen = sets[start:start + BATCH]
            r = self.pairs[:, chosen[:, :, None], chosen[:, None, :]].transpose(1, 0, 2, 3)
            beta = self.effort * np.einsum("saa->sa", r[:, 0])
            b = self.linear[chosen]
            penalised = r.copy()
            penalised[:, 0] += beta[:, :, None] * np.eye(chosen.shape[1])
            x = levinson(penalised, -b)
            out[start:start + BATCH] = self.e0 + np.sum(x * (2.0 * b + BlockToeplitz(r)(x)),
                                                        axis=(1, 2))
        return out


def screen_length(basis: Basis) -> int:
    """Samples of the screen: SCREEN_RECORD s, at most the record."""
    return min(basis.length, max(1, round(SCREEN_RECORD / basis.sample_period)))


def exact(basis: Basis, impact: int, points: np.ndarray, effort: float) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """The energies (S,) in J and records (S, m, N) in N of the exact optimum with forces at
    each of S sets of ``points`` (S, m, 2) m, each force penalised by ``effort`` of its own
    R_aa(0); the sets are solved together (one recursion)."""
    forms = [basis.block_form(impact, chosen) for chosen in points]
    r = np.stack([form.r for form in forms])
    b = np.stack([form.b for form in forms])
    penalised = r.copy()
    penalised[:, 0] += np.stack([np.diag(form.efforts(effort)) for form in forms])
    records = solve(penalised, -b)
    energies = forms[0].e0 + np.sum(records * (2.0 * b + BlockToeplitz(r)(records)), axis=(1, 2))
    return energies, records


def finalists(basis: Basis, impact: int, sites: np.ndarray, sets: np.ndarray,
              screened: np.ndarray, effort: float) -> Choice:
    """The best of the FINALISTS best screened ``sets`` (S, m), solved exactly."""
    order = np.argsort(screened, kind="stable")[:FINALISTS]
    energies, records = exact(basis, impact, sites[sets[order]], effort)
    rank = int(np.argmin(energies))
    k = order[rank]
    return Choice(tuple(int(s) for s in sets[k]), float(energies[rank]), float(screened[k]),
                  rank, records[rank])


def search(basis: Basis, impact: int, sites: np.ndarray, actuators: int = 3,
           effort: float = 0.0) -> list[Choice]:
    """The best set of 1, 2, ... ``actuators`` (at most 3) of the ``sites`` (P, 2) m for
    impact ``impact``, each force penalised by ``effort`` (a fraction of its R_aa(0))."""
    if not 1 <= actuators <= 3:
        raise ValueError(f"actuators = {actuators!r} must be 1, 2 or 3")
    sites = np.asarray(sites, dtype=float)
    count = len(sites)
    if len(np.unique(sites, axis=0)) < count:  # two forces at one point are one force
        raise ValueError("actuator search: the sites must be distinct points")
    if count < actuators:
        raise ValueError(f"{actuators} actuators need at least as many sites, got {count}")
    screen = Screen(basis, impact, basis.shapes(sites), screen_length(basis), effort)
    found = []
    for m in range(1, min(actuators, 2) + 1):  # exhaustive
        sets = np.array(list(itertools.combinations(range(count), m)), dtype=int)
        pair_energies = screen.energies(sets)
        found.append(finalists(basis, impact, sites, sets, pair_energies, effort))
    if actuators == 3:
        tried: dict[tuple[int, ...], float] = {}

        def screened(sets: list[tuple[int, ...]]) -> list[float]:
            new = sorted({s for s in sets if s not in tried})
            if new:
                tried.update(zip(new, screen.energies(np.array(new, dtype=int)), strict=True))
            return [tried[s] for s in sets]

        pairs = np.array(list(itertools.combinations(range(count), 2)), dtype=int)
        for pair in pairs[np.argsort(pair_energies, kind="stable")[:STARTS]]:
            current = min((tuple(sorted((*pair, s))) for s in range(count) if s not in pair),
                          key=lambda s: screened([s])[0])
            while True:  # exchange: the best single replacement, while it lowers the screen
                moves = [tuple(sorted((*(p for p in current if p != out), s)))
                         for out in current for s in range(count) if s not in current]
                energies = screened(moves)
                k = int(np.argmin(energies))
                if not energies[k] < tried[current]:
                    break
                current = moves[k]
        sets = np.array(list(tried), dtype=int)
        found.append(finalists(basis, impact, sites, sets, np.array(list(tried.values())),
                               effort))
    return found


def best_subsets(basis: Basis, impact: int, sites: np.ndarray, actuators: int,
                 effort: float) -> list[Choice]:
    """The best set of 1, 2, ... ``actuators`` of a few ``sites`` (such as the thesis's
    control positions), every subset solved exactly."""
    sites = np.asarray(sites, dtype=float)
    found = []
    for m in range(1, actuators + 1):
        sets = np.array(list(itertools.combinations(range(len(sites)), m)), dtype=int)
        energies, records = exact(basis, impact, sites[sets], effort)
        k = int(np.argmin(energies))
        found.append(Choice(tuple(int(s) for s in sets[k]), float(energies[k]), float("nan"),
                            0, records[k]))
    return found
