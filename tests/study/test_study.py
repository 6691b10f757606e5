"""The thesis study as users run it, ``impactnoise study thesis``, at reduced size, and the
acceptance figures it must hold (at full size: ``-m slow``)."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.study import cases
from orchestrator.study.cases import FULL, TABLE_5_1
from orchestrator.study.thesis import run_study


def read_rows(path: Path) -> dict[tuple[int, int], dict[str, float]]:
    with path.open(newline="") as file:
        return {(int(row["impact"]), int(row["control"])):
                {k: float(v) for k, v in row.items() if k not in ("physics",)}
                for row in csv.DictReader(file)}


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("study")
    assert main(["study", "thesis", "--quick", "-o", str(folder)]) == 0
    return folder


def test_every_case_of_both_physics_is_reported(study):
    for physics in ("correct", "thesis-literal"):
        assert set(read_rows(study / physics / "table.csv")) == set(TABLE_5_1)
    text = (study / "report.md").read_text()
    assert "## Comparison with the thesis's Table 5.1" in text
    for (impact, control), value in TABLE_5_1.items():  # Table 5.1 beside ours, differences
        assert f"| {impact} | {control} | {value:.1f} |" in text.replace("*", "")


def test_the_report_opens_with_the_summary_in_table_5_1_layout(study):
    """The first table of report.md is the summary: impacts as rows, controls as columns,
    every cell's numbers those of the table files; then the verdict and the plate map."""
    text = (study / "report.md").read_text()
    first_table = re.search(r"^\|.*(?:\n\|.*)*", text, re.MULTILINE)
    assert first_table is not None and text.index("## Summary") < first_table.start()
    lines = first_table.group(0).splitlines()
    assert lines[0] == "| impact \\ control | C1 | C2 | C3 | C4 |" and len(lines) == 2 + 3
    rows = {physics: read_rows(study / physics / "table.csv")
            for physics in ("correct", "thesis-literal")}
    for impact, line in enumerate(lines[2:], start=1):
        cells = [cell.strip() for cell in line.strip("|").split("|")][1:]
        assert len(cells) == 4
        for control, cell in enumerate(cells, start=1):
            values = dict(re.fullmatch(r"(.+) (-?\d+\.\d)", part).groups()
                          for part in cell.split("<br>"))
            correct, literal = rows["correct"][(impact, control)], \
                rows["thesis-literal"][(impact, control)]
            expected = {"thesis": TABLE_5_1[(impact, control)],
                        "literal optimum": literal["exact_optimum_db"],
                        "corrected optimum": correct["exact_optimum_db"],
                        "effort-limited": correct["effort_penalty_db"]}
            if correct["learning_runs"] > 1:
                expected["learned co-simulation"] = correct["learning_db"]
            assert set(values) == set(expected), (impact, control)
            for label, value in expected.items():
                assert float(values[label]) == pytest.approx(value, abs=0.051), label
    summary = text[text.index("## Summary"):text.index("## The study")]
    assert "within 1 dB of the thesis" in summary and "N rms" in summary
    assert "![plate map](plate-map.png)" in summary and "C4 (0.455, 0.585) m" in summary
    assert (study / "plate-map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_each_case_links_its_figures_and_lists_where_control_adds_sound(study):
    """Per case and physics: the time, force (impact zoom, record, spectra) and band
    figures exist and are linked; no band passes the radiator's highest kept frequency
    (2.5 kHz: the last band is 2 kHz); every band where control adds more than 3 dB,
    read from the band table, is listed in report.md."""
    text = (study / "report.md").read_text()
    acoustics = text[text.index("## Acoustics"):text.index("## Wall time")]
    for physics in ("correct", "thesis-literal"):
        listed = acoustics[acoustics.index(f"### {physics}"):]
        for impact, control in TABLE_5_1:
            stem = f"{physics}/case-{impact}-{control}"
            for suffix in ("time", "force", "bands", "directivity", "error"):
                assert f"]({stem}-{suffix}.png)" in text, (stem, suffix)
                assert (study / f"{stem}-{suffix}.png").read_bytes()[:4] == b"\x89PNG"
            bands = (study / f"{stem}-bands.md").read_text()
            body = [line.split("|")[1:-1] for line in bands.splitlines()
                    if re.match(r"\| \d", line)]
            centres = [float(cells[0]) for cells in body]
            assert centres[-1] == 2000.0 and max(centres) * 10 ** 0.05 <= 2500.0
            for cells in body:
                if float(cells[3]) > 3.0:  # controlled minus uncontrolled, dB
                    assert f"{float(cells[0]):g} Hz (+" in listed.split("\n### ")[0], (stem, cells)


def test_lms_and_accelerated_reach_the_optimum_off_the_impact_point(study):
    """Correct physics, non-collocated: the thesis's LMS after 100 iterations within 1.5 dB
    of the exact optimum, conjugate gradient within 0.25 dB in at most 100 iterations."""
    rows = read_rows(study / "correct" / "table.csv")
    for (impact, control), row in rows.items():
        assert row["exact_optimum_db"] <= row["accelerated_db"] + 1e-9
        assert row["exact_optimum_db"] <= row["thesis_lms_db"] + 1e-9
        if impact != control:
            assert row["thesis_lms_db"] - row["exact_optimum_db"] < 1.5
            assert row["accelerated_db"] - row["exact_optimum_db"] < 0.25


def test_learning_is_never_worse_than_the_first_coupled_verification(study):
    """The final learned run against the first coupled run (the verification): better where
    the contact responds to the force (collocated), the same to the 0.1 dB at which learning
    stops elsewhere."""
    for physics in ("correct", "thesis-literal"):
        for (impact, control), row in read_rows(study / physics / "table.csv").items():
            assert 0.0 <= row["onset_lag_us"] < 200.0  # record sample 0: the grid point at
            # or after the contact's onset
            if impact == control:
                assert row["learning_db"] < row["coupled_db"] - 1.0
                assert row["exact_optimum_db"] < -15.0
            else:
                assert row["learning_db"] <= row["coupled_db"] + 0.1


def test_late_start_and_limits_cost_reduction(study):
    for (impact, control), row in read_rows(study / "correct" / "table.csv").items():
        for key in ("latency_0.2ms_db", "latency_1ms_db", "effort_penalty_db", "peak_limited_db"):
            assert row[key] >= row["exact_optimum_db"] - 1e-9, (impact, control, key)
        assert row["latency_1ms_db"] >= row["latency_0.2ms_db"] - 1e-9


@pytest.mark.slow
def test_collocated_case_at_full_size(tmp_path):
    """Impact and control at position 1, a 1 s record, 513 receivers, the thesis's plate:
    iterative learning reaches at least 20 dB, better than the first coupled run, near the
    linear model's optimum for the uncontrolled contact force."""
    study = run_study(tmp_path, "correct", FULL, cases=[(1, 1)], say=lambda s: None)
    row = study.cases[0].row()
    assert row["learning_db"] <= -20.0
    assert row["learning_db"] <= row["coupled_db"]
    assert abs(row["learning_db"] - row["exact_optimum_db"]) < 1.0


def test_the_html_report_embeds_every_figure_and_breaks_no_reference(study):
    """report.html: every image a PNG data URI that decodes, every in-page link to a figure
    that exists, every other link to a file of the study; the same tables as report.md."""
    import base64
    from html.parser import HTMLParser

    class Read(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.images: list[str] = []
            self.links: list[str] = []
            self.ids: set[str] = set()
            self.rows = 0

        def handle_starttag(self, tag, attrs):
            found = dict(attrs)
            if tag == "img":
                self.images.append(found["src"])
            if tag == "a":
                self.links.append(found["href"])
            if "id" in found:
                self.ids.add(found["id"])
            self.rows += tag == "tr"

    page = Read()
    page.feed((study / "report.html").read_text())
    assert len(page.images) >= 3 + 5 * 24  # plate map, two summaries, figures per case
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    for href in page.links:
        if href.startswith("#"):
            assert href[1:] in page.ids, href
        else:
            assert (study / href).is_file(), href
    markdown_rows = sum(line.startswith("|") and not line.startswith("|---")
                        and not line.startswith("| ---")
                        for line in (study / "report.md").read_text().splitlines())
    assert page.rows == markdown_rows


def test_the_report_gives_one_two_and_three_forces_per_impact(study):
    """The section on several forces: every impact's best sets with and without the effort
    penalty, as the study's placement sweep found them, and the maps it drew."""
    import pyarrow.parquet as pq

    text = (study / "report.md").read_text()
    part = text[text.index("## Several control forces"):text.index("## Figures per case")]
    table = {row["case"]: row for row in
             pq.read_table(study / "several-forces" / "results.parquet").to_pylist()}
    for impact in (1, 2, 3):
        for effort in ("0", "0.1"):
            row = table[f"search-impact-{impact}-effort-{effort}"]
            cells = [f"{row[f'best_{m}_db']:.1f}<br>{row[f'best_{m}_points']}" for m in (1, 2, 3)]
            assert f"| P{impact} {cases.IMPACTS[impact]} | " + " | ".join(cells) in part
            assert row["best_1_db"] >= row["best_2_db"] - 1e-9 or effort == "0.1"
        assert (study / "several-forces" / f"placement-impact-{impact}.png").exists()
        assert f"](several-forces/placement-impact-{impact}.png)" in part
    assert "a second force adds" in part and "and a third" in part
