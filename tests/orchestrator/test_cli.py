"""The impactnoise command, in-process: run, replay, export-ssp, validate, bad input."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from orchestrator.cli import main
from orchestrator.cosim.ssp import read_system
from orchestrator.impact.figures import FIGURES

# A 1 mm drop: contact at 14.3 ms, its sound at the 10 m receivers by 50 ms.
SHORT = """\
[run]
name = "short-drop"
stop_time = 0.05
[contact]
drop_height = 0.001
"""
RESULTS = ["acoustics.csv", "acoustics.mat", "contact.csv", "contact.mat", "manifest.json",
           "scenario.toml",
           "summary.json", *(f"{stem}.png" for stem in FIGURES
                             if stem != "controller")]  # drawn only with a controller


def write(folder: Path, text: str, name: str = "scenario.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The short scenario run once by the CLI: (output folder, what it printed)."""
    folder = tmp_path_factory.mktemp("cli")
    output = io.StringIO()
    with contextlib.redirect_stdout(output):
        status = main(["run", str(write(folder, SHORT, "short.toml")), "-o",
                       str(folder / "out"), "--quiet"])
    assert status == 0
    return folder / "out", output.getvalue()


def test_run_writes_results_and_prints_the_summary(short_run):
    out, printed = short_run
    assert sorted(p.name for p in out.iterdir()) == sorted(RESULTS)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["impacts"] == 1
    assert 100.0 < summary["peak_contact_force_n"] < 300.0
    assert summary["radiated_energy_j"] > 0.0
    for key in ("contact_duration_s", "rebound_velocity_m_s", "radiated_energy_db_re_1pj",
                "wall_time_s"):
        assert summary[key] is not None
    for label in ("contact duration", "peak force", "rebound velocity", "dB re 1 pJ",
                  "impacts", "wall time"):
        assert label in printed
    assert f"{summary['contact_duration_s'] * 1e6:.1f} us" in printed
    assert printed.rstrip().endswith(str(out))


def test_written_scenario_replays_the_run_exactly(short_run, tmp_path, capsys):
    out, _ = short_run
    assert main(["run", str(out / "scenario.toml"), "-o", str(tmp_path), "--quiet",
                 "--no-figures"]) == 0
    assert (tmp_path / "contact.csv").read_bytes() == (out / "contact.csv").read_bytes()
    assert (tmp_path / "acoustics.csv").read_bytes() == (out / "acoustics.csv").read_bytes()
    assert not list(tmp_path.glob("*.png"))
    assert str(tmp_path) in capsys.readouterr().out


@pytest.mark.parametrize(("table", "line", "expected"), [
    ("plate", "thickness = -0.01", "[plate] thickness = -0.01 is outside the allowed range"),
    ("contact", "drop_hieght = 0.05", "[contact] unknown parameter 'drop_hieght'"),
    ("run", "stop_time = 0", "[run] stop_time"),
    ("plate", "impact_x = 0.9", "[plate] parameters impact_x, impact_y = (0.9, 0.35) m must lie"),
    ("plate", "acoustic_frequency_limit = 5000.0", "selects 50 modes"),
    ("radiator", "receiver_radius = 0.05", "[radiator] parameter receiver_radius = 0.05 m"),
    ("run", "output_interval = 3e-4", "must be a whole multiple of macro_step"),
])
def test_bad_scenario_exits_2_with_one_line(tmp_path, capsys, table, line, expected):
    path = write(tmp_path, f"[{table}]\n{line}\n")
    assert main(["run", str(path), "-o", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert captured.err.startswith("impactnoise: error: ")
    assert expected in captured.err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv", [
    ["run", "no/such/scenario.toml"],
    ["export-ssp", "no/such/scenario.toml", "out.ssp"],
    ["validate", "no/such/model.fmu"],
])
def test_missing_file_exits_2(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("impactnoise: error: ") and err.count("\n") == 1
    assert "no/such/" in err


def test_bad_argument_exits_2(tmp_path, capsys):
    path = write(tmp_path, SHORT)
    assert main(["export-ssp", str(path), str(tmp_path / "x.ssp"), "--fixed-step", "-1"]) == 2
    assert "step must be a number > 0" in capsys.readouterr().err
    assert main(["frobnicate"]) == 2


@pytest.mark.parametrize(("flag", "base_step"), [([], 2e-4), (["--fixed-step"], 1e-6),
                                                 (["--fixed-step", "1e-5"], 1e-5)])
def test_export_ssp_reads_back(tmp_path, capsys, flag, base_step):
    target = tmp_path / "impact.ssp"
    assert main(["export-ssp", str(write(tmp_path, SHORT)), str(target), *flag]) == 0
    assert str(target) in capsys.readouterr().out
    system = read_system(target)
    assert [c.name for c in system.components] == ["contact", "plate", "radiator"]
    assert system.base_step_size == pytest.approx(base_step)


def test_validate_built_fmus(capsys):
    """Both versions by default: the six FMI 2.0 FMUs and the five FMI 3.0 ones."""
    assert main(["validate"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 11 and all(line.endswith(": OK") for line in lines)
    assert sum("/fmi3/" in line for line in lines) == 5


def test_build_fmus_without_force_prints_paths(capsys):
    assert main(["build-fmus", "--no-force", "--fmi-version", "2"]) == 0
    paths = capsys.readouterr().out.split()
    assert sorted(Path(p).name for p in paths) == [
        "AcousticRadiator.fmu", "ImpactSystem.fmu", "LmsController.fmu", "ModalPlate.fmu",
        "SphereContact.fmu", "SphereRadiator.fmu"]
