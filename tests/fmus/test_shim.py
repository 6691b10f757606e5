"""The fmi2Error shim (fmus/shim.py, fmus/native/fmi2_error_shim.c) in front of pythonfmu."""

from __future__ import annotations

import gc
import shutil
import subprocess
import sys
import textwrap
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from ctypes import byref, c_double, c_uint, c_void_p
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException, calloc, free, printLogMessage
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy
from fmpy.validation import validate_fmu
from pythonfmu.builder import FmuBuilder

from fmus.build.shim import INNER_LIBRARY_NAME, compile_shim, install_error_shim

SLAVE = Path(__file__).resolve().parent / "shim_slave" / "shim_slave.py"
GAIN, FAIL_MODE, Y = 0, 1, 2  # value references in ShimSlave
OK, ERROR, FATAL = 0, 3, 4
FMI2_CS_FUNCTIONS = """GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance
    SetupExperiment EnterInitializationMode ExitInitializationMode Terminate Reset GetReal
    GetInteger GetBoolean GetString SetReal SetInteger SetBoolean SetString GetFMUstate
    SetFMUstate FreeFMUstate SerializedFMUstateSize SerializeFMUstate DeSerializeFMUstate
    GetDirectionalDerivative SetRealInputDerivatives GetRealOutputDerivatives DoStep CancelStep
    GetStatus GetRealStatus GetIntegerStatus GetBooleanStatus GetStringStatus""".split()


def _build(dest: Path) -> Path:
    return Path(
        FmuBuilder.build_FMU(
            SLAVE, dest=dest, needsExecutionTool="false", canGetAndSetFMUstate="true"
        )
    )


@pytest.fixture(scope="module")
def work_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("shim_build")


@pytest.fixture(scope="module")
def plain_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _build(tmp_path_factory.mktemp("plain"))


@pytest.fixture(scope="module")
def shimmed_fmu(tmp_path_factory: pytest.TempPathFactory, work_dir: Path, plain_fmu: Path) -> Path:
    fmu = tmp_path_factory.mktemp("shimmed") / plain_fmu.name
    shutil.copy(plain_fmu, fmu)
    install_error_shim(fmu, work_dir)
    return fmu


class Session:
    """An fmpy FMU2Slave whose logger records (status, category, message)."""

    def __init__(self, slave: FMU2Slave, messages: list[tuple[int, str, str]]) -> None:
        self.slave = slave
        self.messages = messages

    def init(self, gain: float = 2.0, fail_mode: int = 0) -> None:
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.setReal([GAIN], [gain])
        self.slave.setInteger([FAIL_MODE], [fail_mode])
        self.slave.exitInitializationMode()

    def run(self, t0: float, t1: float, dt: float = 0.1) -> float:
        for k in range(round((t1 - t0) / dt)):
            self.slave.doStep(t0 + k * dt, dt)
        return self.slave.getReal([Y])[0]


# FMPy's logger proxy (fmpy.logging.addLoggerProxy) formats messages printf-style, as C
# importers do, but keeps one target for the whole process: every proxied logger, FMPy's
# default one included, forwards to the Python logger it was given last. That logger is
# therefore this one, alive as long as the process; a session points it at its own record
# and, when it ends, back at FMPy's printLogMessage.
_log_target = [printLogMessage]


def _forward(env: c_void_p, name: bytes, status: int, category: bytes, message: bytes) -> None:
    _log_target[0](env, name, status, category, message)


_PROXIED_LOGGER = fmi2CallbackLoggerTYPE(_forward)


@contextmanager
def session(
    fmu: Path,
    logging_on: bool = False,
    messages: list[tuple[int, str, str]] | None = None,
    free_at_end: bool = True,
    default_callbacks: bool = False,
) -> Iterator[Session]:
    """Instantiate ``fmu`` (extracted to a temporary directory); free it afterwards.

    With ``default_callbacks`` the instance gets FMPy's (which print each message) and
    ``messages`` stays empty.

    A garbage collection after fmi2FreeInstance surfaces Python reference-count damage
    (pythonfmu's double release after an exception) inside the test that caused it.
    """
    md = read_model_description(fmu)
    unzipped = extract(fmu)
    messages = [] if messages is None else messages

    def log(env: c_void_p, name: bytes, status: int, category: bytes, message: bytes) -> None:
        messages.append((status, (category or b"").decode(), message.decode()))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _PROXIED_LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(callbacks))  # printf-style formatting, as C importers do
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzipped,
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="shim_test",
    )
    if not default_callbacks:
        _log_target[0] = log
    try:
        slave.instantiate(callbacks=None if default_callbacks else callbacks,
                          loggingOn=logging_on)
        yield Session(slave, messages)
        if free_at_end:
            slave.freeInstance()  # also after errors: must not crash
            gc.collect()
    finally:
        _log_target[0] = printLogMessage
        shutil.rmtree(unzipped, ignore_errors=True)


def test_layout_and_validation(shimmed_fmu: Path, plain_fmu: Path) -> None:
    with zipfile.ZipFile(shimmed_fmu) as shimmed, zipfile.ZipFile(plain_fmu) as plain:
        names = shimmed.namelist()
        inner = f"binaries/linux64/{INNER_LIBRARY_NAME}"
        assert sorted(names) == sorted([*plain.namelist(), inner])
        pythonfmu_so = plain.read("binaries/linux64/ShimSlave.so")
        assert shimmed.read(inner) == pythonfmu_so
        assert shimmed.read("binaries/linux64/ShimSlave.so") != pythonfmu_so
        for name in names:
            if not name.startswith("binaries/linux64/"):
                assert shimmed.read(name) == plain.read(name), name
        shim = shimmed.read("binaries/linux64/ShimSlave.so")
    for function in FMI2_CS_FUNCTIONS:
        assert b"fmi2" + function.encode() + b"\0" in shim, function
    assert validate_fmu(str(shimmed_fmu)) == []


def test_install_is_idempotent(shimmed_fmu: Path, work_dir: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.fmu"
    shutil.copy(shimmed_fmu, again)
    install_error_shim(again, work_dir)
    with zipfile.ZipFile(shimmed_fmu) as first, zipfile.ZipFile(again) as second:
        assert first.namelist() == second.namelist()
        assert all(first.read(n) == second.read(n) for n in first.namelist())


def test_compile_is_cached_and_names_missing_compiler(
    work_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    library = compile_shim(work_dir)
    mtime = library.stat().st_mtime_ns
    assert compile_shim(work_dir) == library and library.stat().st_mtime_ns == mtime
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(RuntimeError, match="no-such-compiler-xyz"):
        compile_shim(tmp_path)
    assert compile_shim(work_dir) == library  # cached build needs no compiler


def test_normal_run_and_fmu_state(shimmed_fmu: Path) -> None:
    with session(shimmed_fmu) as s:
        s.init(gain=2.0)
        assert s.run(0.0, 0.3) == pytest.approx(0.6)
        state = s.slave.getFMUstate()
        assert s.run(0.3, 0.6) == pytest.approx(1.2)
        s.slave.setFMUstate(state)
        assert s.slave.getReal([Y])[0] == pytest.approx(0.6)
        assert s.run(0.3, 1.0) == pytest.approx(2.0)
        s.slave.freeFMUstate(state)
        s.slave.terminate()
    assert [m for m in s.messages if m[0] >= ERROR] == []


def test_default_logger_outlives_a_session(shimmed_fmu: Path) -> None:
    """After a session with its own logger has ended, an instance on FMPy's default
    callbacks logs its error to stdout, in the same process, and the process exits 0."""
    script = textwrap.dedent(f"""
        import gc, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from fmpy.fmi1 import FMICallException
        from test_shim import session
        with session({str(shimmed_fmu)!r}) as s:
            s.init(gain=2.0)
            s.run(0.0, 0.3)
        gc.collect()
        with session({str(shimmed_fmu)!r}, logging_on=True, default_callbacks=True) as s:
            try:
                s.init(gain=-1.0)
            except FMICallException as failure:
                print("status", failure.status)
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=Path(__file__).parents[2], timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "'gain'" in run.stdout and f"status {ERROR}" in run.stdout


def test_bad_parameter_is_error_and_logged(shimmed_fmu: Path) -> None:
    with session(shimmed_fmu, logging_on=False) as s:
        with pytest.raises(FMICallException) as failure:
            s.init(gain=-1.0)
        assert failure.value.status == ERROR
        assert "ExitInitializationMode" in failure.value.function
    errors = [m for m in s.messages if "'gain'" in m[2]]
    assert len(errors) == 1
    status, category, message = errors[0]
    assert (status, category) == (ERROR, "logStatusError")
    assert "ValueError" in message and "(100% sure)" in message  # '%' survives printf
    assert all(m[0] != FATAL for m in s.messages)


def test_failing_step_is_error_then_reset(shimmed_fmu: Path) -> None:
    with session(shimmed_fmu) as s:
        s.init(gain=2.0, fail_mode=1)
        state = s.slave.getFMUstate()
        with pytest.raises(FMICallException) as failure:
            s.run(0.0, 1.0)
        assert failure.value.status == ERROR
        assert any(st == ERROR and "'fail_mode' at t=0.5" in m for st, _, m in s.messages)
        # pythonfmu has dropped the Python slave: calls using it are refused, not crashed
        for call in (lambda: s.slave.getReal([Y]), lambda: s.slave.setFMUstate(state)):
            with pytest.raises(FMICallException) as refused:
                call()
            assert refused.value.status == ERROR
        assert "not possible after the earlier error" in s.messages[-1][2]
        s.slave.freeFMUstate(state)
        s.slave.reset()  # a fresh pythonfmu instance
        s.init(gain=3.0)
        assert s.run(0.0, 1.0) == pytest.approx(3.0)


def test_null_component_and_unshimmed_contrast(shimmed_fmu: Path, plain_fmu: Path) -> None:
    with session(shimmed_fmu) as s:
        dll = s.slave.dll
        assert dll.fmi2DoStep(None, c_double(0.0), c_double(0.1), 1) == ERROR
        assert dll.fmi2GetReal(None, (c_uint * 1)(Y), 1, (c_double * 1)()) == ERROR
        dll.fmi2FreeInstance(None)
    # What the shim fixes: pythonfmu says fmi2Fatal (and the instance must not be freed:
    # its fmi2FreeInstance would release the Python slave a second time).
    with session(plain_fmu, free_at_end=False) as s:
        with pytest.raises(FMICallException) as failure:
            s.init(gain=-1.0)
        assert failure.value.status == FATAL


def test_missing_inner_library_fails_instantiate(shimmed_fmu: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(shimmed_fmu) as src, zipfile.ZipFile(broken, "w") as dst:
        for info in src.infolist():
            if not info.filename.endswith(INNER_LIBRARY_NAME):
                dst.writestr(info, src.read(info))
    messages: list[tuple[int, str, str]] = []
    with pytest.raises(Exception, match="Failed to instantiate"):
        with session(broken, messages=messages):
            pass
    assert len(messages) == 1
    status, _, message = messages[0]
    assert status == ERROR and "cannot load" in message and INNER_LIBRARY_NAME in message


def test_libcosim_loads_and_steps(shimmed_fmu: Path) -> None:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    results = {}
    for fail_mode in (0, 1):
        execution = CosimExecution.from_step_size(step_size=int(0.1e9))
        observer = CosimObserver.create_last_value()
        execution.add_observer(observer)
        index = execution.add_local_slave(CosimLocalSlave(str(shimmed_fmu), f"s{fail_mode}"))
        execution.real_initial_value(index, GAIN, 2.0)
        execution.integer_initial_value(index, FAIL_MODE, fail_mode)
        ok = execution.step(10)
        results[fail_mode] = ok, observer.last_real_values(index, [Y])[0]
        del execution, observer
    assert results[0][0] and results[0][1] == pytest.approx(2.0)
    assert not results[1][0] and results[1][1] == pytest.approx(1.0)
