"""The Python API writes a run's folder by the same rules as the command line."""

from __future__ import annotations

import pytest

from orchestrator import api
from orchestrator.cosim.outputs import OutputError

SHORT = """\
[run]
name = "api"
stop_time = 0.004
figures = false
receivers = [1]
[contact]
drop_height = 0.001
"""


def test_api_run_writes_whole_and_never_over_a_result(tmp_path):
    scenario = tmp_path / "api.toml"
    scenario.write_text(SHORT)
    result = api.run(scenario, folder=tmp_path / "out")
    assert result.folder == tmp_path / "out"
    assert {path.name for path in result.files} >= {"contact.csv", "summary.json"}
    assert all(path.exists() for path in result.files)
    first = (result.folder / "contact.csv").read_bytes()
    (result.folder / "note.txt").write_text("a user's file")
    with pytest.raises(OutputError, match="already holds a result"):
        api.run(scenario, folder=tmp_path / "out")
    assert (result.folder / "note.txt").exists()
    again = api.run(scenario, folder=tmp_path / "out", overwrite=True)
    assert (again.folder / "contact.csv").read_bytes() == first  # the same run again
    assert not (again.folder / "note.txt").exists()  # replaced whole, nothing mixed in
