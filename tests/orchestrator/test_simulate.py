"""``impactnoise simulate``: any FMU or SSP through the generic fixed-step master, each
result checked against an independent computation."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.cosim.simulate import simulate
from orchestrator.cosim.ssp import write_ssp


def read_csv(path):
    with path.open(newline="") as file:
        rows = list(csv.reader(file, quoting=csv.QUOTE_NONNUMERIC))
    return rows[0], rows[1:]


def test_two_fmu_system_matches_the_analytic_oscillator(msd_system, msd_exact, tmp_path):
    """The mass and the spring-damper of the fixtures as an SSP, Gauss-Seidel at 1 ms."""
    ssp = write_ssp(msd_system, tmp_path / "msd.ssp")
    assert main(["simulate", str(ssp), "--stop", "2", "--algorithm", "gauss-seidel",
                 "--output-variables", "mass.x", "-o", str(tmp_path / "out")]) == 0
    header, rows = read_csv(tmp_path / "out" / "results.csv")
    assert header == ["time", "mass.x"]
    t, x = np.array(rows).T
    assert t[-1] == pytest.approx(2.0) and len(t) == 2001  # the SSP's base step, 1 ms
    # first-order coupling at 1 ms: measured 3.1e-3 m; Jacobi's 9.3e-3 would fail
    assert np.max(np.abs(x - msd_exact(t))) < 5e-3
    assert (tmp_path / "out" / "results.mat").is_file()


def test_outputs_keep_their_types(fmus, tmp_path):
    result = simulate(fmus["Counter"], stop=0.5, step=0.1, folder=tmp_path)
    assert result.values["Counter.n"] == [0, 1, 2, 3, 4, 5]
    assert result.values["Counter.even"] == [True, False, True, False, True, False]
    assert result.values["Counter.label"] == [f"step {n}" for n in range(6)]
    assert result.values["Counter.t"] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    text = (tmp_path / "results.csv").read_text().splitlines()
    assert text[0] == '"time","Counter.n","Counter.even","Counter.label","Counter.t"'
    assert text[3].split(",")[1:4] == ["2", "1", '"step 2"']  # integers stay integers


@pytest.mark.parametrize("interpolation", ["step", "linear"])
def test_inputs_replayed_from_csv(fmus, tmp_path, interpolation):
    """Faulty integrates its input by explicit Euler: y(t_n) = sum over k < n of
    u(t_k) h, u taken from the CSV at each step's start."""
    series = tmp_path / "u.csv"
    series.write_text('"time","u"\n0.0,1.0\n0.25,3.0\n0.5,-2.0\n')
    result = simulate(fmus["Faulty"], stop=1.0, step=0.05, inputs=series,
                      interpolation=interpolation, outputs=["y"])
    t = np.arange(21) * 0.05
    if interpolation == "step":
        u = np.select([t < 0.25, t < 0.5], [1.0, 3.0], -2.0)
    else:
        u = np.interp(t, [0.0, 0.25, 0.5], [1.0, 3.0, -2.0])
    expected = np.concatenate([[0.0], np.cumsum(u[:-1] * 0.05)])
    assert result.values["Faulty.y"] == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_stop_and_step_come_from_the_fmu_then_from_the_stated_defaults(fmus):
    from fmus.build import ensure_fmu
    radiator = simulate(ensure_fmu("AcousticRadiator"), outputs=["energy"])
    assert radiator.sources == {"stop": "the system's DefaultExperiment",
                                "step": "the FMUs' DefaultExperiment"}
    assert (radiator.stop_time, radiator.step_size, len(radiator.time)) == (1.0, 2e-4, 5001)
    counter = simulate(fmus["Counter"])  # gives neither
    assert counter.sources == {"stop": "the default (1 s)", "step": "the default (500 steps)"}
    assert counter.values["Counter.n"][-1] == 500


@pytest.mark.parametrize("make, expected", [
    (lambda d: (d / "notes.txt").write_text("x") and d / "notes.txt",
     "expected an FMU (.fmu) or an SSP archive (.ssp), not a .txt file"),
    (lambda d: (d / "broken.ssp").write_bytes(b"PK\x03\x04 not really") and d / "broken.ssp",
     "not a zip archive"),
])
def test_wrong_files_get_one_line_and_status_2(tmp_path, capsys, make, expected):
    assert main(["simulate", str(make(tmp_path))]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and len(err.splitlines()) == 1


def test_unknown_variable_gets_one_line_and_status_2(fmus, tmp_path, capsys):
    assert main(["simulate", str(fmus["Counter"]), "--output-variables", "nothing",
                 "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "nothing" in err and len(err.splitlines()) == 1


def test_an_fmu_that_asks_to_terminate_ends_the_run_cleanly(fmus, tmp_path, capsys):
    """fmi2Discard with fmi2Terminated at t = 0.3 s: the results up to then, and a word."""
    assert main(["simulate", str(fmus["Stopper"]), "--stop", "1", "--step", "0.1",
                 "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "ended early: Stopper asks to terminate at t = 0.3" in out
    header, rows = read_csv(tmp_path / "results.csv")
    t, reached = np.array(rows).T
    assert t == pytest.approx([0.0, 0.1, 0.2, 0.3]) and reached == pytest.approx(t)


def test_libcosim_bridge_refuses_a_non_real_variable_without_aborting(fmus, tmp_path):
    from orchestrator.cosim.errors import ModelError
    from orchestrator.cosim.interop import run_in_libcosim
    from orchestrator.cosim.ssp import Component, System

    ssp = write_ssp(System("counter", [Component("counter", fmus["Counter"])],
                           base_step_size=0.1), tmp_path / "counter.ssp")
    with pytest.raises(ModelError, match="counter.n is not a Real"):
        run_in_libcosim(ssp, 0.5, 0.1, ["counter.n"])
    assert run_in_libcosim(ssp, 0.5, 0.1, ["counter.t"])["counter.t"][1][-1] == pytest.approx(0.4)


def test_the_plain_ssp_at_its_base_step_is_refused_at_the_contact_not_run_wrong(tmp_path,
                                                                               capsys):
    """A fixed-step importer that honours the plain SSP's 0.2 ms base step (not the
    --fixed-step one) would get an impact 13 % short: the contact FMU takes the step into
    contact (an importer that rolls back redoes it), then refuses the next, saying what
    to use; what came before is kept."""
    scenario = tmp_path / "drop.toml"
    scenario.write_text('[run]\nstop_time = 0.01\n[contact]\ndrop_height = 1e-4\n'
                        '[radiator]\nreceiver_count = 4\n')
    ssp = tmp_path / "drop.ssp"
    assert main(["export-ssp", str(scenario), str(ssp)]) == 0
    capsys.readouterr()
    assert main(["simulate", str(ssp), "--step", "2e-4", "--output-variables",
                 "contact.contact_force", "-o", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert "contact: fmi2DoStep returned fmi2Error at t=0.0046 s" in error
    assert "in contact is longer than max_contact_step = 1e-05 s" in error
    assert "--fixed-step" in error
    header, rows = read_csv(tmp_path / "out.incomplete" / "results.csv")  # kept, marked
    t, force = np.array(rows).T
    assert t[-1] == pytest.approx(0.0046) and np.all(force[:-1] == 0.0) and force[-1] > 0.0


REFERENCE_FMUS = Path(__file__).resolve().parents[2].parent / "shared" / "tools" / "reference-fmus"
needs_reference_fmus = pytest.mark.skipif(
    not (REFERENCE_FMUS / "fmi2").is_dir(),
    reason=f"the FMI Reference FMUs are not at {REFERENCE_FMUS}")


@needs_reference_fmus
def test_the_stair_reference_fmu_keeps_the_sample_at_which_it_asks_to_terminate(tmp_path,
                                                                                capsys):
    """Stair counts up every 0.2 s and asks to terminate at t = 9 s: its reference output
    ends with t = 9.0, counter = 10, and so does ours."""
    assert main(["simulate", str(REFERENCE_FMUS / "fmi2" / "Stair.fmu"), "-o",
                 str(tmp_path / "out")]) == 0
    assert "Stair asks to terminate at t = 9.0 s" in capsys.readouterr().out
    _, rows = read_csv(tmp_path / "out" / "results.csv")
    with (REFERENCE_FMUS / "references" / "Stair_out.csv").open(newline="") as file:
        reference = [[float(v) for v in row] for row in list(csv.reader(file))[1:]]
    np.testing.assert_allclose(np.array(rows), np.array(reference), rtol=0, atol=1e-12)
    assert rows[-1] == pytest.approx([9.0, 10])


@needs_reference_fmus
def test_enumeration_inputs_are_read_from_a_csv(tmp_path):
    series = tmp_path / "inputs.csv"
    series.write_text("time,Enumeration_input,Int32_input\n0,1,0\n0.5,2,3\n")
    result = simulate(REFERENCE_FMUS / "fmi2" / "Feedthrough.fmu", stop=1.0, step=0.1,
                      inputs=series, outputs=["Enumeration_output", "Int32_output"])
    # set at the start of each step, read after it: the output follows one sample later
    assert result.values["Feedthrough.Enumeration_output"] == [1] * 6 + [2] * 5
    assert result.values["Feedthrough.Int32_output"] == [0] * 6 + [3] * 5


def test_an_ssp_whose_base_step_the_contact_would_refuse_is_not_written(tmp_path, capsys):
    scenario = tmp_path / "drop.toml"
    scenario.write_text("[contact]\ndrop_height = 1e-4\n")
    ssp = tmp_path / "drop.ssp"
    assert main(["export-ssp", str(scenario), str(ssp), "--fixed-step", "2e-5"]) == 2
    assert "--fixed-step 2e-05 s must be at most [contact] max_contact_step = 1e-05 s" in \
        capsys.readouterr().err
    assert not ssp.exists()
