"""The top of the study's report: its answer on one screen.

Table 5.1 in the thesis's layout (impact positions as rows, control positions as
columns) with, per cell, the thesis's reduction, the thesis-literal and the corrected
exact optimum, the corrected effort-limited optimum and the corrected learned
co-simulation where learning ran more than one coupled run; then the verdict, a few
sentences made from those numbers; then a map of the positions and receivers.
Reductions in dB re the uncontrolled radiated energy (negative: quieter).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from fmus.physics.receivers import hemisphere
from orchestrator.impact.scenario import scenario_from_dict

from .acoustics import save_figure
from .cases import CONTROLS, IMPACTS

Row = Mapping[str, Any]
CLOSE = 1.0  # dB: "within" the thesis's figure
CELL = (  # (label, physics, row key): the lines of a summary cell, in order
    ("thesis", "correct", "thesis_table_5_1_db"),
    ("literal optimum", "thesis-literal", "exact_optimum_db"),
    ("corrected optimum", "correct", "exact_optimum_db"),
    ("effort-limited", "correct", "effort_penalty_db"),
    ("learned co-simulation", "correct", "learning_db"),
)
REASON_C4 = ("C4 (0.455, 0.585) m is the project's choice (the thesis gives no coordinates): "
             "every radiating mode has |phi| >= 0.21 there, the largest such minimum on the "
             "plate, and it is the control position nearest impact position 2")


def cell_values(rows: Mapping[str, Sequence[Row]], impact: int,
                control: int) -> dict[str, float]:
    """The summary cell of (impact, control): label -> dB, the learned co-simulation only
    where learning ran more than one coupled run."""
    found: dict[str, float] = {}
    for label, physics, key in CELL:
        row = next((r for r in rows.get(physics, ())
                    if (r["impact"], r["control"]) == (impact, control)), None)
        if row is None or (key == "learning_db" and int(row["learning_runs"]) < 2):
            continue
        found[label] = float(row[key])
    return found


def summary_table(rows: Mapping[str, Sequence[Row]]) -> str:
    """Table 5.1's layout in Markdown: one line per value in each cell (``<br>``)."""
    header = "| impact \\ control | " + " | ".join(f"C{c}" for c in sorted(CONTROLS)) + " |"
    lines = [header, "|---" * (len(CONTROLS) + 1) + "|"]
    for impact in sorted(IMPACTS):
        cells = []
        for control in sorted(CONTROLS):
            values = cell_values(rows, impact, control)
            cells.append("<br>".join(f"{label} {value:.1f}" for label, value in values.items()))
        lines.append(f"| P{impact} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def verdict(rows: Mapping[str, Sequence[Row]]) -> list[str]:
    """Plain sentences of what the study found, from its rows."""
    correct, literal = rows.get("correct", ()), rows.get("thesis-literal", ())
    sentences = []

    def span(values: Sequence[float]) -> str:
        low, high = f"{-max(values):.0f}", f"{-min(values):.0f}"
        return f"about {low} dB" if low == high else f"{low} to {high} dB"

    if correct:
        close = [r for r in correct
                 if abs(float(r["exact_optimum_db"]) - float(r["thesis_table_5_1_db"])) <= CLOSE]
        away = [r for r in correct if r["impact"] != r["control"]]
        within = (f"No case of the {len(correct)} is" if not close else
                  f"{len(close)} case{'s' * (len(close) != 1)} of the {len(correct)} "
                  f"{'is' if len(close) == 1 else 'are'}")
        sentences.append(f"{within} within {CLOSE:g} dB of the thesis's Table 5.1 with the "
                         f"physics corrected (exact optimum).")
        if away:
            sentences.append(
                f"With the physics corrected, one control force away from the impact point "
                f"removes {span([float(r['exact_optimum_db']) for r in away])} (exact "
                f"optimum of the linear model), against "
                f"{span([float(r['thesis_table_5_1_db']) for r in away])} in the thesis.")
    if literal:
        away = [r for r in literal if r["impact"] != r["control"]]
        if away:
            sentences.append(
                f"The thesis's own physics (thesis-literal) gives "
                f"{span([float(r['exact_optimum_db']) for r in away])} away from the impact "
                f"point.")
    if correct:
        at = [r for r in correct if r["impact"] == r["control"]]
        if at:
            sentences.append(
                f"At the impact point the linear model promises "
                f"{span([float(r['exact_optimum_db']) for r in at])}; played in the full "
                f"co-simulation, where the contact answers the force, it gives "
                f"{span([float(r['coupled_db']) for r in at])}, and "
                f"{span([float(r['learning_db']) for r in at])} after iterative learning.")
        apart = [r for r in correct if r["impact"] != r["control"]] or correct
        rms = [float(r["effort_rms_n"]) for r in apart]
        cost = [float(r["effort_penalty_db"]) - float(r["exact_optimum_db"]) for r in apart]
        where = " away from the impact point" if len(apart) < len(correct) else ""
        sentences.append(
            f"A force a user can build, the effort-limited optimum, needs{where} {min(rms):.0f} "
            f"to {max(rms):.0f} N rms for {min(cost):.2f} to {max(cost):.2f} dB less than the "
            f"unconstrained optimum, whose forces are a bound, not a design"
            + (f"; at the impact point it gives up "
               f"{span([float(r['exact_optimum_db']) - float(r['effort_penalty_db']) for r in at])}"
               f" of the bound's reduction." if at and where else "."))
    return sentences


def plate_map(path: str | Path, receivers: int) -> Path:
    """PNG: the plate with impact positions P1 to P3 and control positions C1 to C4, and
    the receivers' hemisphere seen from above (x, y in m)."""
    parameters = scenario_from_dict({}).parameters
    lx, ly = (float(parameters["plate"][k]) for k in ("length_x", "length_y"))
    radius = float(parameters["radiator"]["receiver_radius"])
    points = hemisphere(receivers, radius, (0.5 * lx, 0.5 * ly, 0.0)).positions
    figure = Figure(figsize=(10.0, 4.6), layout="constrained")
    plate, sphere = figure.subplots(1, 2)
    for ax in (plate, sphere):
        ax.plot([0, lx, lx, 0, 0], [0, 0, ly, ly, 0], color="black", linewidth=1.2,
                label="plate (simply supported)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    for impact, (x, y) in IMPACTS.items():
        plate.plot(x, y, "o", color="tab:red", markersize=9,
                   label="impact" if impact == 1 else None)
        plate.annotate(f"P{impact}", (x, y), textcoords="offset points", xytext=(8, 6))
    for control, (x, y) in CONTROLS.items():
        plate.plot(x, y, "x", color="tab:blue", markersize=10, markeredgewidth=2,
                   label="control" if control == 1 else None)
        plate.annotate(f"C{control}", (x, y), textcoords="offset points", xytext=(8, -14))
    plate.set_title("impact (P) and control (C) positions; C1-C3 = P1-P3")
    plate.legend(fontsize=8, loc="lower right")
    sphere.plot(points[:, 0], points[:, 1], ".", markersize=3, color="tab:gray",
                label=f"{receivers} receivers, radius {radius:g} m")
    sphere.plot(points[0, 0], points[0, 1], "*", markersize=12, color="tab:orange",
                label="receiver 1 (the WAV files')")
    sphere.set_title("receivers on the hemisphere, seen from above")
    sphere.legend(fontsize=8, loc="upper left")
    return save_figure(figure, path)


def summary_section(rows: Mapping[str, Sequence[Row]], receivers: int, folder: Path) -> str:
    """The report's first section: the table, the verdict and the plate map (written)."""
    figure = plate_map(folder / "plate-map.png", receivers)
    return ("## Summary\n\n"
            f"Reductions in dB re the uncontrolled radiated energy (negative: quieter); "
            f"impact positions P as rows, control positions C as columns, as the thesis's "
            f"Table 5.1. Learned co-simulation: where iterative learning ran more than one "
            f"coupled run.\n\n{summary_table(rows)}\n"
            + "".join(f"- {sentence}\n" for sentence in verdict(rows))
            + f"\n![plate map]({figure.name})\n\n{REASON_C4}.\n")
