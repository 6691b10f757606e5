"""manifest.json and `impactnoise replay`, run as a user runs them (subprocess)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from fmpy import read_model_description

from fmus.build import fmu_path, source_digest

ROOT = Path(__file__).resolve().parents[2]
# 4 ms: the sphere thrown at 1 m/s from 1 mm touches at 1 ms; 8 receivers at 1 m hear
# the plate from 1.4 ms on.
SHORT = """\
[run]
name = "replay-short"
stop_time = 4e-3
figures = false
receivers = [1, 2]
[contact]
drop_height = 1e-3
initial_velocity = 1.0
[radiator]
receiver_count = 8
receiver_radius = 1.0
"""


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("replay")
    (folder / "short.toml").write_text(SHORT)
    done = cli("run", str(folder / "short.toml"), "-o", str(folder / "out"), "--quiet")
    assert done.returncode == 0, done.stderr
    return folder / "out"


def copy(stored: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(stored, tmp_path / "copy"))


def test_manifest_records_scenario_fmus_and_environment(stored):
    manifest = json.loads((stored / "manifest.json").read_text())
    assert manifest["scenario"]["resolved"] == tomllib.loads((stored / "scenario.toml").read_text())
    assert manifest["scenario"]["given"] == tomllib.loads(SHORT)
    for component, model in (("contact", "SphereContact"), ("plate", "ModalPlate"),
                             ("radiator", "AcousticRadiator")):
        record = manifest["fmus"][component]
        assert record == {"model": model, "source_digest": source_digest(fmu_path(model)),
                          "guid": read_model_description(str(fmu_path(model))).guid}
    assert manifest["environment"]["numpy"] == np.__version__
    assert manifest["environment"]["scipy"] == scipy.__version__
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                         text=True)
    assert manifest["project"]["commit"] == (git.stdout.strip() if git.returncode == 0
                                             else "unknown")
    assert manifest["algorithm"]["fine_step"] == 1e-6
    assert manifest["execution"] == "fmi"


def test_a_replay_matches_bit_for_bit(stored, tmp_path):
    done = cli("replay", str(stored), "-o", str(tmp_path / "again"), "--quiet")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "same code, FMUs and environment" in done.stdout
    assert "(bit for bit)" in done.stdout
    assert done.stdout.rstrip().endswith("replay matches")
    for name in ("contact.csv", "acoustics.csv"):
        assert (tmp_path / "again" / name).read_bytes() == (stored / name).read_bytes()


def test_an_edited_sample_is_named_with_its_signal_and_time(stored, tmp_path):
    folder = copy(stored, tmp_path)
    path = folder / "contact.csv"  # the peak force, changed in its 12th digit
    lines = path.read_text().splitlines()
    column = lines[0].split(",").index('"contact.contact_force"')
    rows = [line.split(",") for line in lines[1:]]
    peak = int(np.argmax([float(row[column]) for row in rows]))
    rows[peak][column] = repr(float(rows[peak][column]) * (1.0 + 1e-12))
    path.write_text("\n".join([lines[0], *(",".join(row) for row in rows)]) + "\n")
    mat = scipy.io.loadmat(folder / "acoustics.mat")  # one sample of the radiated power
    names = ["".join(c).rstrip() for c in scipy.io.loadmat(
        folder / "acoustics.mat", chars_as_strings=False)["name"].T]
    row = mat["dataInfo"][1, names.index("radiator.power")] - 1
    sample = int(np.argmax(mat["data_2"][row]))
    mat["data_2"][row, sample] *= 2.0
    scipy.io.savemat(folder / "acoustics.mat", mat, format="4")

    done = cli("replay", str(folder), "--quiet")
    assert done.returncode == 1, done.stdout + done.stderr
    out = done.stdout
    assert (f"contact.csv: contact.contact_force first differs at t = {float(rows[peak][0])!r}"
            in out)
    at = float(mat["data_2"][0, sample])
    assert f"acoustics.mat: radiator.power first differs at t = {at!r}" in out
    assert "contact.mat: 8 signals, all match" in out
    assert "acoustics.csv: 7 signals, all match" in out
    assert out.rstrip().endswith("replay differs: 2 signal(s)")
    # within a stated tolerance the edited force passes; the doubled power does not
    loose = cli("replay", str(folder), "--quiet", "--tolerance", "1e-9")
    assert "contact.csv: 9 signals, all match" in loose.stdout
    assert loose.returncode == 1 and "radiator.power first differs" in loose.stdout


def test_changed_fmus_and_code_are_reported_before_comparing(stored, tmp_path):
    folder = copy(stored, tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["fmus"]["plate"]["source_digest"] = "000000000000"
    manifest["project"]["code_digest"] = "0" * 64
    manifest["environment"]["numpy"] = "0.0"
    (folder / "manifest.json").write_text(json.dumps(manifest))
    done = cli("replay", str(folder), "--quiet")
    out = done.stdout
    assert done.returncode == 0, out + done.stderr  # the results still agree
    changed = out.index("changed since the run:")
    assert out.index("FMU of 'plate' (ModalPlate): source digest 000000000000 -> "
                     f"{source_digest(fmu_path('ModalPlate'))}") > changed
    assert "code digest 000000000000 -> " in out
    assert f"numpy 0.0 -> {np.__version__}" in out
    assert "tolerance 1e-06 of each signal's largest magnitude" in out
    assert out.index("tolerance") < out.index("contact.csv:")


def test_a_folder_without_manifest_is_bad_input(tmp_path):
    done = cli("replay", str(tmp_path))
    assert done.returncode == 2
    assert f"{tmp_path / 'manifest.json'}: no such file" in done.stderr


def listing(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones included) and its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*")
            if p.is_file()}


def test_an_edited_scenario_toml_makes_the_replay_differ(stored, tmp_path):
    folder = copy(stored, tmp_path)
    path = folder / "scenario.toml"
    lines = path.read_text().splitlines(keepends=True)
    number = next(i for i, line in enumerate(lines) if line.startswith("drop_height = "))
    lines[number] = "drop_height = 0.002\n"
    path.write_text("".join(lines))
    done = cli("replay", str(folder), "--quiet")
    out = done.stdout
    assert done.returncode == 1, out + done.stderr
    assert "scenario.toml: differs from the replay's" in out
    assert (f"scenario.toml: line {number + 1} differs: stored 'drop_height = 0.002', "
            f"replayed 'drop_height = 0.001'; the stored file no longer holds the scenario "
            f"the manifest records") in out
    assert "contact.csv: 9 signals, all match" in out  # the manifest's scenario was run
    assert out.rstrip().endswith("replay differs: 0 signal(s), 1 in scenario.toml")


def test_an_edited_summary_value_is_named_by_its_key(stored, tmp_path):
    folder = copy(stored, tmp_path)
    summary = json.loads((folder / "summary.json").read_text())
    peak = summary["peak_contact_force_n"]
    impulse = summary["impact_list"][0]["impulse_n_s"]
    summary["peak_contact_force_n"] = peak * 1.01
    summary["impact_list"][0]["impulse_n_s"] = impulse * (1.0 + 1e-9)
    summary["wall_time_s"] = 1e6  # not compared
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    exact = cli("replay", str(folder), "--quiet", "--tolerance", "0")
    out = exact.stdout
    assert exact.returncode == 1, out + exact.stderr
    assert (f"summary.json: peak_contact_force_n: stored {peak * 1.01!r}, replayed {peak!r}"
            in out)
    assert (f"summary.json: impact_list[0].impulse_n_s: stored {impulse * (1.0 + 1e-9)!r}, "
            f"replayed {impulse!r}") in out
    assert "wall_time_s" not in out
    assert "summary.json: " in out and ", 2 differ (wall-clock times not compared)" in out
    assert out.rstrip().endswith("replay differs: 0 signal(s), 2 in summary.json")
    loose = cli("replay", str(folder), "--quiet", "--tolerance", "1e-6")
    assert loose.returncode == 1, loose.stdout + loose.stderr
    assert "peak_contact_force_n: stored" in loose.stdout
    assert "impulse_n_s" not in loose.stdout  # within 1e-6 of the stored value
    assert loose.stdout.rstrip().endswith("replay differs: 0 signal(s), 1 in summary.json")


def test_an_edited_fmu_guid_is_named_as_a_change_since_the_run(stored, tmp_path):
    folder = copy(stored, tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    guid = manifest["fmus"]["plate"]["guid"]
    manifest["fmus"]["plate"]["guid"] = "{00000000-0000-0000-0000-000000000000}"
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2))
    done = cli("replay", str(folder), "--quiet")
    out = done.stdout
    assert done.returncode == 0, out + done.stderr  # a rebuild looks the same: the results agree
    line = (f"FMU of 'plate' (ModalPlate): GUID {{00000000-0000-0000-0000-000000000000}} -> "
            f"{guid} (every build gives an FMU a new GUID: rebuilt, or the manifest edited)")
    changed = out.index("changed since the run:")
    assert out.index(f"  {line}\n") > changed
    assert "tolerance 1e-06 of each signal's largest magnitude" in out  # not bit for bit
    assert "FMUs: 3 run, 1 difference(s) from the manifest's records" in out
    assert f"changed since the run: manifest.json: {line}" in out
    assert out.index(f"changed since the run: manifest.json: {line}") > out.index("contact.csv:")
    assert out.rstrip().endswith("replay matches")


def test_fmu_records_a_build_cannot_explain_fail_the_replay(stored):
    from orchestrator.impact.manifest import changes, fmu_differences

    manifest = json.loads((stored / "manifest.json").read_text())
    fmus = {component: fmu_path(record["model"])
            for component, record in manifest["fmus"].items()}
    assert fmu_differences(manifest, fmus) == []
    manifest["fmus"]["contact"]["model"] = "OtherContact"  # same source digest: an edit
    manifest["fmus"]["plate"]["source_digest"] = "000000000000"  # other code: a change
    manifest["fmus"]["plate"]["model"] = "OldPlate"  # ... which may rename the model
    found = {(d.component, d.field): d for d in fmu_differences(manifest, fmus)}
    assert set(found) == {("contact", "model"), ("plate", "model"), ("plate", "source_digest")}
    assert not found["contact", "model"].explained
    assert "the same code builds the same model" in str(found["contact", "model"])
    assert found["plate", "model"].explained and found["plate", "source_digest"].explained
    code, _ = changes(manifest, fmus)
    assert not any("'contact'" in line for line in code)
    assert "FMU of 'plate' (ModalPlate): model OldPlate -> ModalPlate" in code


def test_replay_into_the_folder_it_checks_is_refused_and_leaves_it_as_it_was(stored, tmp_path):
    folder = copy(stored, tmp_path)
    (folder / "contact.csv").write_text("hand-edited\n")  # must not be overwritten into a match
    before, around = listing(folder), sorted(p.name for p in tmp_path.iterdir())
    done = cli("replay", str(folder), "-o", str(folder), "--quiet")
    assert done.returncode == 2, done.stdout + done.stderr
    error = done.stderr.strip()
    assert len(error.splitlines()) == 1
    assert error == (f"impactnoise: error: cannot write the replay of {folder} into {folder}: "
                     f"that is the folder, and a replay never writes into the folder it "
                     f"checks; choose an output folder outside it")
    assert done.stdout == ""  # refused at once: no preamble, no run
    assert listing(folder) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == around


def test_replay_into_a_folder_inside_the_one_it_checks_is_refused(stored, tmp_path):
    folder = copy(stored, tmp_path)
    before = listing(folder)
    inside = folder / "again"
    done = cli("replay", str(folder), "-o", str(inside), "--quiet")
    assert done.returncode == 2, done.stdout + done.stderr
    error = done.stderr.strip()
    assert len(error.splitlines()) == 1
    assert f"cannot write the replay of {folder} into {inside}: it is inside {folder}" in error
    assert listing(folder) == before and sorted(p.name for p in folder.iterdir()) == sorted(
        p.name for p in stored.iterdir())


def test_replay_into_a_folder_around_the_checked_one_is_refused(stored, tmp_path):
    from orchestrator.cosim.outputs import OutputError
    from orchestrator.impact.replay import replay

    folder = copy(stored, tmp_path)
    for around in (tmp_path, tmp_path / "copy" / ".." / "copy"):
        with pytest.raises(OutputError, match="a replay never writes into the folder it checks"):
            replay(folder, around, overwrite=True)
    assert listing(folder) == listing(stored)


def test_a_replay_output_holding_a_result_is_replaced_only_with_overwrite(stored, tmp_path):
    from orchestrator.cosim.outputs import OutputError
    from orchestrator.impact.replay import replay

    output = tmp_path / "kept"
    output.mkdir()
    (output / "old.csv").write_text("old\n")
    with pytest.raises(OutputError, match="already holds a result"):
        replay(stored, output, announce=lambda lines: pytest.fail("announced"))
    assert listing(output) == {"old.csv": b"old\n"}
    report = replay(stored, output, tolerance=1e-6, overwrite=True)
    assert report.matches, report.findings()
    assert not (output / "old.csv").exists()
    assert (output / "scenario.toml").read_bytes() == (stored / "scenario.toml").read_bytes()
    assert (output / "contact.csv").read_bytes() == (stored / "contact.csv").read_bytes()


def test_summaries_are_compared_key_by_key_without_wall_time():
    from orchestrator.impact.replay import compare_summary

    stored = {"wall_time_s": 1.0, "steps": {"fine": 4}, "peak": 2.0, "flag": True,
              "list": [{"a": 1.0}], "gone": None}
    replayed = {"wall_time_s": 9.0, "steps": {"fine": 4}, "peak": 2.0 * (1 + 1e-7), "flag": 1,
                "list": [{"a": 1.0}, {"a": 2.0}], "new": 0}
    found, count = compare_summary(stored, replayed, 1e-6)
    assert count == 5
    assert [str(d) for d in found] == [
        "summary.json: flag: stored True, replayed 1",
        "summary.json: list[1] is not stored; replayed {'a': 2.0}",
        "summary.json: gone = None is stored but was not replayed",
        "summary.json: new is not stored; replayed 0"]
    found, _ = compare_summary(stored, replayed, 0.0)
    assert "summary.json: peak: stored 2.0, replayed 2.0000002 (by 2e-07)" in map(str, found)
