"""Slave: safe extraction, typed get/set, bulk handles, FMU state, errors and clean-up."""

from __future__ import annotations

import stat
import zipfile

import numpy as np
import pytest

from orchestrator.errors import FmuFileError, ModelError, SimulationError
from orchestrator.slave import Slave


def test_typed_get_set_and_handles(fmus):
    with Slave(fmus["Faulty"], "f") as s:
        s.set_values({"fail_time": 2, "use_exception": True})
        s.initialize(0.0)
        s.set("n", 7)
        s.set("u", 0.25)
        assert s.get_values(["n", "use_exception", "fail_time"]) == {
            "n": 7,
            "use_exception": True,
            "fail_time": 2.0,
        }
        out = s.handle(["y"])
        for i in range(4):
            s.do_step(i * 0.5, 0.5)
        assert out.get()[0] == pytest.approx(0.5)
        ints = s.handle(["steps"])
        assert ints.get().tolist() == [4]


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("n", 1.5, "f.n: expected a Integer value, got float 1.5"),
        ("u", True, "f.u: expected a Real value, got bool True"),
        ("use_exception", 1, "f.use_exception: expected a Boolean value, got int 1"),
        ("y", 1.0, "f.y: cannot set a variable of causality output"),
        ("nope", 1.0, "f: no variable named 'nope'"),
    ],
)
def test_set_rejects_bad_values(fmus, name, value, message):
    with Slave(fmus["Faulty"], "f") as s, pytest.raises(ModelError, match=message):
        s.set(name, value)


def test_handle_checks_type(fmus):
    with Slave(fmus["Faulty"], "f") as s, pytest.raises(ModelError, match="f.n: is of type"):
        s.handle(["y", "n"])


def test_state_rollback(fmus):
    with Slave(fmus["Mass"], "mass") as s:
        s.initialize(0.0)
        force, out = s.handle(["F"]), s.handle(["x", "v"])
        force.set([2.0])
        s.do_step(0.0, 0.1)
        state = s.get_state()
        before = out.get().copy()
        s.do_step(0.1, 0.1)
        assert not np.array_equal(out.get(), before)
        s.set_state(state)
        np.testing.assert_array_equal(out.get(), before)
        s.free_state(state)
        s.get_state()  # left for close() to free


def test_fmi_error_names_component_call_time_and_log(fmus):
    with Slave(fmus["Faulty"], "bad") as s:
        s.set("fail_time", 0.3)
        s.initialize(0.0)
        with pytest.raises(SimulationError) as info:
            for i in range(10):
                s.do_step(i * 0.1, 0.1)
    err = info.value
    assert (err.component, err.call, err.time, err.status) == (
        "bad",
        "fmi2DoStep",
        0.30000000000000004,
        3,
    )
    assert "bad: fmi2DoStep returned fmi2Error at t=0.30000000000000004 s" in str(err)
    assert "deliberate failure at t=0.3" in str(err)


def test_fmu_exception_is_an_error_with_traceback_in_log(fmus):
    """The error shim answers fmi2Error, not fmi2Fatal, for an exception in the slave."""
    with Slave(fmus["Faulty"], "bad") as s:
        s.set_values({"fail_time": 0.0, "use_exception": True})
        s.initialize(0.0)
        with pytest.raises(SimulationError, match="bad: fmi2DoStep returned fmi2Error at t=0.0 s"):
            s.do_step(0.0, 0.1)
        assert "RuntimeError" in s.log[-1]


def test_close_is_idempotent_and_frees(fmus):
    s = Slave(fmus["Mass"], "mass")
    folder = s._tmpdir
    s.initialize()
    s.close()
    s.close()
    assert not folder.exists()


def test_missing_fmu(tmp_path):
    path = tmp_path / "nothere.fmu"
    with pytest.raises(FmuFileError, match=f"file not found: {path}"):
        Slave(path, "x")


def test_corrupt_fmu(tmp_path):
    path = tmp_path / "corrupt.fmu"
    path.write_bytes(b"this is not a zip file")
    with pytest.raises(FmuFileError, match=f"{path}: not a valid zip archive"):
        Slave(path, "x")


def test_fmu_without_model_description(tmp_path):
    path = tmp_path / "empty.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("resources/readme.txt", "no model description")
    with pytest.raises(FmuFileError, match=f"{path}: no modelDescription.xml in the archive"):
        Slave(path, "x")


def _copy_with_entry(src, dest, info):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item))
        zout.writestr(info, "evil")


@pytest.mark.parametrize("entry", ["../evil.txt", "/tmp/evil.txt", "resources/../../evil.txt"])
def test_path_traversal_entry_refused(fmus, tmp_path, entry):
    path = tmp_path / "pkg" / "evil.fmu"
    path.parent.mkdir()
    _copy_with_entry(fmus["Mass"], path, zipfile.ZipInfo(entry))
    with pytest.raises(FmuFileError, match=f"unsafe archive entry '{entry}' refused"):
        Slave(path, "x")
    assert not (tmp_path / "evil.txt").exists()


def test_symlink_entry_refused(fmus, tmp_path):
    info = zipfile.ZipInfo("resources/link")
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    path = tmp_path / "link.fmu"
    _copy_with_entry(fmus["Mass"], path, info)
    with pytest.raises(FmuFileError, match="unsafe archive entry 'resources/link' refused"):
        Slave(path, "x")

