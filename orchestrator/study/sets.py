"""The study report's section on several control forces: the best sets of 1, 2 and 3
points found by the placement sweep's search (``actuators.search``), per impact position,
at the best points and at the thesis's control positions, with and without the effort
penalty; the best pair and triple drawn on each impact's placement map, and what a second
and a third force buy. Reductions in dB re the uncontrolled radiated energy (negative:
quieter)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from .cases import CONTROLS, IMPACTS

SIZES = (1, 2, 3)


def parse_points(text: str) -> list[tuple[float, float]]:
    """The points of a ``best_m_points`` column, "(x, y) (x, y)" in m."""
    return [(float(x), float(y)) for x, y in
            (pair.strip("()").split(",") for pair in text.replace(") (", ")|(").split("|"))]


def _searched(rows: Mapping[str, Mapping], effort: float) -> list[Mapping]:
    return sorted((row for row in rows.values() if row.get("site") == "search"
                   and row["effort"] == effort), key=lambda row: row["impact"])


def _table(rows: Sequence[Mapping]) -> str:
    head = ("| impact | best 1 point | best 2 points | best 3 points | at C: 1 | at C: 2 | "
            "at C: 3 |\n|---|---|---|---|---|---|---|\n")
    lines = []
    for row in rows:
        best = [f"{row[f'best_{m}_db']:.1f}<br>{row[f'best_{m}_points']}" for m in SIZES]
        controls = [f"{row[f'controls_{m}_db']:.1f}<br>{row[f'controls_{m}_sites']}"
                    for m in SIZES]
        lines.append(f"| P{row['impact']} {IMPACTS[row['impact']]} | " + " | ".join(
            best + controls) + " |")
    return head + "\n".join(lines) + "\n"


def _gains(rows: Sequence[Mapping], key: str) -> str:
    """What a second and a third force add to the reduction, in dB (the range over the
    impacts; negative: the energy rises, only the penalised cost falls)."""
    def span(values: list[float]) -> str:
        low, high = (round(v, 1) + 0.0 for v in (min(values), max(values)))
        return f"{low:.1f} dB" if low == high else f"{low:.1f} to {high:.1f} dB"

    second = [row[f"{key}_1_db"] - row[f"{key}_2_db"] for row in rows]
    third = [row[f"{key}_2_db"] - row[f"{key}_3_db"] for row in rows]
    return f"a second force adds {span(second)} of reduction and a third {span(third)}"


def _cosimulated(rows: Sequence[Mapping], label: str) -> str:
    lines = ["| impact | best pair (m) | linear model | co-simulated | learned (runs) |",
             "|---|---|---|---|---|"]
    lines += [f"| P{row['impact']} | {row['best_2_points']} | {row['best_2_db']:.1f} | "
              f"{row['cosimulated_2_db']:.1f} | {row['learned_2_db']:.1f} "
              f"({row['learned_2_runs']}) |" for row in rows
              if row.get("cosimulated_2_db") is not None]
    return (f"\nThe best pair{label}, played by the controller FMU in the full "
            "co-simulation (the contact recomputed at 1 us against the plate the forces "
            "move), then learned there as the single force is (each run's contact-driven "
            "sound is the next primary), beside the linear model's reduction:\n\n"
            + "\n".join(lines) + "\n")


def section(rows: Mapping[str, Mapping], sweep_folder: Path, folder: Path) -> str:
    """The markdown section of the search ``rows`` (a placement sweep's table, its
    ``search`` rows with both efforts) whose maps are in ``sweep_folder``; links are
    relative to ``folder``."""
    free, limited = _searched(rows, 0.0), _searched(rows, 0.1)
    if not free or not limited:
        return ""
    grid = free[0]["grid"]
    figures = {row["impact"]: sweep_folder / f"placement-impact-{row['impact']}.png"
               for row in free}
    maps = "\n".join(f"![placement map, impact position {impact}]"
                      f"({os.path.relpath(path, folder)})"
                      for impact, path in figures.items() if path.exists())
    names = ", ".join(f"C{c} {xy}" for c, xy in CONTROLS.items())
    return (
        "## Several control forces\n\n"
        f"The exact optimum of 1, 2 and 3 forces played together, on the linear model: at "
        f"the best points of a {grid[0]} x {grid[1]} grid of cell centres and the control "
        f"positions (each in place of its cell's centre), and at the best subset of the "
        f"thesis's control positions ({names}). "
        "Pairs are searched exhaustively, triples by greedy steps and exchange "
        "(docs/physics/control.md, \"Several forces\"). Each cell gives the reduction and "
        "the points (m).\n\n"
        f"**With the effort penalty** (each force's weight a tenth of its own T_aa(0), as "
        f"the single force's), at the best points {_gains(limited, 'best')}; at the control "
        f"positions {_gains(limited, 'controls')}.\n\n" + _table(limited)
        + _cosimulated(limited, " with the effort penalty") +
        f"\n**Unconstrained** (the bound; its forces can reach hundreds of kN that cancel "
        f"each other's sound), at the best points {_gains(free, 'best')}:\n\n"
        + _table(free) +
        "\nThe maps: the single force's exact optimum at each grid point, the best pair "
        "(squares) and triple (triangles) unconstrained.\n\n" + maps + "\n")
