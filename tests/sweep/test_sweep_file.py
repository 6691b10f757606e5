"""Bad sweep files are refused before anything runs, with one line naming the fault."""

from __future__ import annotations

import pytest

from orchestrator.cli import main


@pytest.mark.parametrize(("text", "message"), [
    ("[sweep]\nkind = \"placement\"\n[placement]\ngrid = [5 5]\n[x]\n",
     "not valid TOML: Unclosed array (at line 4, column 11)"),
    ("[placement]\n", "no [sweep] table"),
    ("[sweep]\nkind = \"grid\"\n", "[sweep] kind = 'grid'; allowed: ['placement', 'scenario']"),
    ("[sweep]\nkind = \"placement\"\ncores = 2\n", "[sweep] unknown key(s) ['cores']"),
    ("[sweep]\nkind = \"placement\"\n[grid]\n", "unknown table(s) ['grid'] for kind 'placement'"),
    ("[sweep]\nkind = \"placement\"\nworkers = -1\n", "[sweep] workers = -1 must be a whole"),
    ("[sweep]\nkind = \"placement\"\nworker_memory = \"1GB\"\n",
     "[sweep] worker_memory = '1GB' must be a number of GB in 0..1024 (0: no limit)"),
    ("[sweep]\nkind = \"placement\"\nworker_memory = -0.5\n",
     "[sweep] worker_memory = -0.5 must be a number of GB in 0..1024"),
    ("[sweep]\nkind = \"placement\"\nformat = \"xlsx\"\n",
     "[sweep] format = 'xlsx'; allowed: ['parquet', 'csv']"),
    ("[sweep]\nkind = \"placement\"\n[placement]\ngrid = [20]\n",
     "[placement] grid = [20] must be [nx, ny], whole numbers in 0..200"),
    ("[sweep]\nkind = \"placement\"\n[placement]\nimpacts = [4]\n",
     "[placement] impacts = [4] must be distinct impact positions among [1, 2, 3]"),
    ("[sweep]\nkind = \"placement\"\n[placement]\npoints = [[0.9, 0.3]]\n",
     "[placement] points = [[0.9, 0.3]] must be a list of [x, y] in m inside the plate "
     "(0, 0.8) x (0, 0.7)"),
    ("[sweep]\nkind = \"placement\"\n[placement]\nphysics = \"exact\"\n",
     "[placement] physics = 'exact'; allowed: ['correct', 'thesis-literal']"),
    ("[sweep]\nkind = \"scenario\"\n[grid]\n\"plate.impact_x\" = [0.2, 0.9]\n",
     "[grid] 0002-plate.impact_x=0.9 {'plate.impact_x': 0.9}: [plate] parameters impact_x, "
     "impact_y = (0.9, 0.35) m must lie inside the plate"),
    ("[sweep]\nkind = \"scenario\"\n[[case]]\ndrop_height = 0.1\n",
     "[[case]] 0001-drop_height=0.1: key 'drop_height' must be \"table.key\""),
    ("[sweep]\nkind = \"scenario\"\n", "no case: give [grid] lists or [[case]] tables"),
    ("[sweep]\nkind = \"placement\"\nscheduler = \"tcp://10.0.0.1:8786\"\n",
     "[sweep] scheduler is not read from a sweep file (a Dask client unpickles what its "
     "scheduler sends): remove it and pass --scheduler ADDRESS instead"),
    ("[sweep]\nkind = \"scenario\"\n[grid]\n\"plate.impact_x\" = " + str([0.1] * 1000)
     + "\n\"plate.impact_y\" = " + str([0.2] * 1000) + "\n",
     "[grid] (1000 x 1000) and 0 [[case]] table(s) make 1,000,000 cases, more than a sweep "
     "runs (at most 200,000); split it into several sweeps"),
])
def test_bad_sweep_file_is_named_with_its_table_and_key(tmp_path, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "-o", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"impactnoise: error: {path}: ") and message in error, error
    assert error.count("\n") == 1 and not (tmp_path / "out").exists()


def test_missing_sweep_file(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: no such sweep file" in capsys.readouterr().err


@pytest.mark.parametrize(("name", "kind", "cases"), [("placement_map.toml", "placement", 1218),
                                                     ("drop_heights.toml", "scenario", 4)])
def test_shipped_sweep_files_are_valid(name, kind, cases):
    from pathlib import Path

    from orchestrator.sweep.config import load_sweep
    from orchestrator.sweep.driver import sweep_plan

    plan = sweep_plan(load_sweep(Path(__file__).parents[2] / "scenarios" / name))
    assert (plan.kind, len(plan.cases)) == (kind, cases)  # 404 points and 2 searches per impact
