"""Slave: safe extraction, typed get/set, bulk handles, FMU state, errors and clean-up."""

from __future__ import annotations

import stat
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description

from fmus.build import ensure_fmu
from orchestrator.cosim import slave as slave_module
from orchestrator.cosim.errors import FmuFileError, ModelError, SimulationError
from orchestrator.cosim.slave import Slave, input_free_outputs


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



def test_model_structure_dependencies_absent_empty_and_listed(tmp_path, monkeypatch):
    inputs = '<ScalarVariable name="u" valueReference="0" causality="input"><Real start="0"/>'
    outputs = "".join(f'<ScalarVariable name="{n}" valueReference="{k}" causality="output">'
                      "<Real/></ScalarVariable>" for k, n in enumerate("xyz", 1))
    path = tmp_path / "modelDescription.xml"
    path.write_text(f"""<fmiModelDescription fmiVersion="2.0" modelName="m" guid="g">
        <CoSimulation modelIdentifier="m"/>
        <ModelVariables>{inputs}</ScalarVariable>{outputs}</ModelVariables>
        <ModelStructure><Outputs><Unknown index="2" dependencies=""/>
        <Unknown index="3" dependencies="1"/><Unknown index="4"/></Outputs>
        </ModelStructure></fmiModelDescription>""")
    # empty: depends on no input; listed: on those; absent: on every input (FMI 2.0)
    md = read_model_description(str(path), validate=False)
    assert input_free_outputs(md) == {"x"}
    monkeypatch.setattr(slave_module, "_ABSENT_IS_NONE", False)  # an fmpy before 0.3.28
    assert input_free_outputs(md) == frozenset()


class _CountingLibrary:
    """The FMU binary of a slave, counting the fmi2Get*/fmi2Set* calls made through it."""

    def __init__(self, library) -> None:
        self._library = library
        self.calls: list[str] = []

    def __getattr__(self, name):
        function = getattr(self._library, name)
        if not name.startswith(("fmi2Get", "fmi2Set")):
            return function

        def counted(*args):
            self.calls.append(name)
            return function(*args)
        return counted


def test_handles_read_only_what_a_step_or_a_set_may_have_changed():
    with Slave(ensure_fmu("SphereContact"), "contact") as s:
        s.initialize(0.0)
        library = s._dll = _CountingLibrary(s._dll)
        state = s.handle(["contact_force", "sphere_position"])  # depend on no input
        ahead = s.handle(["time_to_contact"])  # depends on plate_free_displacement
        plate = s.handle(["plate_free_displacement"])
        wide = s.handle(["contact_force", "sphere_position", "sphere_velocity"])
        force = s.handle(["contact_force"])
        force.within(wide)
        first = (state.get().copy(), ahead.get().copy())
        assert len(library.calls) == 2
        state.get(), ahead.get()  # nothing changed: no call
        assert len(library.calls) == 2
        plate.set([0.002])  # the plate 2 mm lower (down is positive): reached later
        assert library.calls[-1] == "fmi2SetReal" and len(library.calls) == 3
        assert state.get().tolist() == first[0].tolist() and len(library.calls) == 3
        assert ahead.get()[0] > first[1][0] and len(library.calls) == 4
        s.do_step(0.0, 1e-4)
        assert force.get()[0] == wide.values[0] and len(library.calls) == 5  # one read, both
        assert wide.get() is wide.values and len(library.calls) == 5
        assert state.get().tolist() == [s.get("contact_force"), s.get("sphere_position")]
