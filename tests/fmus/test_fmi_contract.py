"""The FMI 2.0 contract of every FMU, called as an importer may call it: misuse answers
fmi2Error with a logged message, parameters keep their variability, outputs stay finite,
an FMU state is complete, and several instances stepped from several threads let the
process exit cleanly."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

MODELS = ("SphereContact", "ModalPlate", "AcousticRadiator", "LmsController", "SphereRadiator")
ERROR = 3  # fmi2Error


class Raw:
    """One FMU instance through FMPy's thin FMI 2.0 wrapper, its log kept."""

    def __init__(self, path, name="raw"):
        self.md = read_model_description(str(path))
        self.folder = extract(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log: list[str] = []
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.folder,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(loggingOn=True, callbacks=None)
        self.fmu.fmi2SetDebugLogging(self.fmu.component, True, 0, None)

    def init(self, **values):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(**values)
        self.fmu.exitInitializationMode()

    def set(self, **values):
        for name, value in values.items():
            var = self.vars[name]
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                      "Boolean": self.fmu.setBoolean}[var.type]
            setter([var.valueReference], [value])

    def get(self, name):
        var = self.vars[name]
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                  "Boolean": self.fmu.getBoolean}[var.type]
        return getter([var.valueReference])[0]

    def outputs(self) -> np.ndarray:
        """Every output of every type, as floats."""
        return np.array([float(self.get(v.name)) for v in self.md.modelVariables
                         if v.causality == "output" and v.type in ("Real", "Integer", "Boolean")])


def error_of(call) -> FMICallException:
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == ERROR, "fmi2Error, not a Discard or a Fatal"
    return info.value


@pytest.fixture
def raw(fmu):
    made = []

    def make(model, name="raw"):
        made.append(Raw(fmu(model), name))
        return made[-1]

    yield make
    for instance in made:
        try:
            instance.fmu.freeInstance()
        except Exception:  # noqa: BLE001 - a refused instance is still freed by the shim
            pass


@pytest.mark.parametrize("model", MODELS)
def test_step_before_initialisation_is_an_error(raw, model):
    fmu = raw(model)
    error_of(lambda: fmu.fmu.doStep(0.0, 1e-6))


@pytest.mark.parametrize("model", MODELS)
def test_communication_point_must_continue_the_last_step(raw, model):
    fmu = raw(model)
    fmu.init()
    fmu.fmu.doStep(0.0, 2e-4)
    fmu.fmu.doStep(2e-4, 2e-4)  # continues: fine
    error_of(lambda: fmu.fmu.doStep(123.0, 2e-4))


@pytest.mark.parametrize("model, name, value", [
    ("ModalPlate", "thickness", 0.01), ("SphereContact", "sphere_radius", 0.03),
    ("AcousticRadiator", "receiver_radius", 20.0), ("LmsController", "period", 0.5)])
def test_fixed_parameter_after_initialisation_is_refused(raw, model, name, value):
    fmu = raw(model)
    fmu.init()
    before = fmu.get(name)
    error_of(lambda: fmu.set(**{name: value}))
    assert value != before


@pytest.mark.parametrize("model, name", [
    ("ModalPlate", "contact_force"), ("SphereContact", "plate_free_displacement"),
    ("AcousticRadiator", "modal_velocity[3]"), ("SphereRadiator", "contact_force")])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_input_is_refused_naming_it(raw, model, name, value, capsys):
    fmu = raw(model)
    fmu.init()
    error_of(lambda: fmu.set(**{name: value}))
    assert f"input {name} = {value!r} is not a finite number" in capsys.readouterr().out


@pytest.mark.parametrize("model", MODELS)
def test_an_unknown_value_reference_is_an_error_naming_it_and_the_fmu_s(raw, model, capsys):
    fmu = raw(model)
    fmu.init()
    reals = sorted(v.valueReference for v in fmu.md.modelVariables if v.type == "Real")
    wrong = max(v.valueReference for v in fmu.md.modelVariables) + 7
    error_of(lambda: fmu.fmu.getReal([reals[0], wrong]))
    out = capsys.readouterr().out
    assert (f"value reference(s) {wrong} name no Real variable of this FMU ({len(reals)} Real "
            f"variables, value references {reals[0]}..{reals[-1]})") in out, out
    assert "Fatal" not in out and "fatal" not in out
    fmu.fmu.reset()  # usable again after fmi2Reset, as fmi2Error asks
    fmu.init()
    error_of(lambda: fmu.fmu.setInteger([wrong], [1]))
    assert f"value reference(s) {wrong} name no Integer variable" in capsys.readouterr().out
    fmu.fmu.reset()
    fmu.init()
    fmu.fmu.doStep(0.0, 2e-4)


@pytest.mark.parametrize("model", MODELS)
def test_a_rounding_sliver_at_the_stop_time_is_accepted_and_moves_nothing(raw, model):
    """OMSimulator's last step may be 8.7e-19 s: accepted, every output unchanged; a
    step that truly differs from the sample period is still refused."""
    fmu = raw(model)
    fmu.init()
    t = 0.0
    for _ in range(5):
        fmu.fmu.doStep(t, 2e-4)
        t += 2e-4
    before = fmu.outputs()
    fmu.fmu.doStep(t, 8.7e-19)
    fmu.fmu.doStep(t + 8.7e-19, 5.9e-17)
    np.testing.assert_array_equal(fmu.outputs(), before)
    if model == "LmsController":  # it steps at its sample period only
        error_of(lambda: fmu.fmu.doStep(t + 8.7e-19 + 5.9e-17, 1.5e-4))


def test_a_step_in_contact_longer_than_it_can_be_integrated_is_refused(raw, capsys):
    """The plain SSP's 0.2 ms steps at a fixed-step importer: the contact FMU takes the
    step into contact (an importer that can roll back redoes it at 1 us), then refuses
    the next (a 13 % short impact otherwise), saying what to do."""
    contact = raw("SphereContact")
    contact.init(drop_height=1e-4)  # the plate reached after 4.5 ms of free fall
    t = 0.0
    while not contact.get("in_contact"):  # free flight, then into contact: taken
        contact.fmu.doStep(t, 2e-4)
        t += 2e-4
    assert t == pytest.approx(4.6e-3)
    error_of(lambda: contact.fmu.doStep(t, 2e-4))
    out = capsys.readouterr().out
    assert "communication step 0.0002 s in contact is longer than max_contact_step = " \
           "1e-05 s" in out and "export-ssp --fixed-step" in out
    fine = raw("SphereContact", "fine")
    fine.init(drop_height=1e-4)
    t = 0.0
    for _ in range(22):
        fine.fmu.doStep(t, 2e-4)
        t += 2e-4
    for _ in range(1000):  # at 1 us through the contact: accepted
        fine.fmu.doStep(t, 1e-6)
        t += 1e-6
    assert fine.get("impact_count") == 1 and not fine.get("in_contact")


@pytest.mark.parametrize("model", (*MODELS, "ImpactSystem"))
def test_a_wrong_guid_is_refused_at_instantiation_with_a_message(fmu, model, capsys):
    md = read_model_description(str(fmu(model)))
    slave = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}",
                      unzipDirectory=extract(str(fmu(model))),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="wrong")
    with pytest.raises(Exception, match="[Ff]ailed to instantiate"):
        slave.instantiate(loggingOn=False, callbacks=None)
    assert (f"GUID {{00000000-0000-0000-0000-000000000000}} is not this FMU's ({md.guid})"
            in capsys.readouterr().out)


def test_built_fmus_are_world_readable(fmu):
    """As any file written under the user's umask (0644 under 022), not mkstemp's 0600."""
    import os

    umask = os.umask(0o022)
    os.umask(umask)
    for model in (*MODELS, "ImpactSystem"):
        assert fmu(model).stat().st_mode & 0o777 == 0o666 & ~umask, model


def test_failure_latch_cannot_be_cleared(raw):
    fmu = raw("ModalPlate")
    fmu.init()
    error_of(lambda: fmu.fmu.doStep(0.0, -1.0))  # a failure: latched
    error_of(lambda: fmu.fmu.setBoolean([0], [False]))


def test_input_outside_its_range_is_refused_and_outputs_stay_finite(raw):
    plate = raw("ModalPlate")
    plate.init()
    error_of(lambda: plate.set(prediction_step=0.0))
    contact = raw("SphereContact", "contact")
    assert math.isfinite(contact.get("time_to_contact"))  # before initialisation
    contact.init(drop_height=1e-5)
    assert np.all(np.isfinite(contact.outputs()))


@pytest.mark.parametrize("model", MODELS)
def test_every_output_is_finite_before_and_after_initialisation(raw, model):
    fmu = raw(model)
    assert np.all(np.isfinite(fmu.outputs()))
    fmu.init()
    fmu.fmu.doStep(0.0, 2e-4)
    assert np.all(np.isfinite(fmu.outputs()))


STATE_CASES = {  # model -> (parameters, inputs of the run, steps and inputs of a detour)
    "SphereContact": ({"drop_height": 1e-6, "initial_velocity": 0.5, "drop_period": 2e-3,
                       "max_impacts": 1, "max_contact_step": 1e-3},  # a 0.2 ms step in contact
                      {"plate_compliance": 1e-9}, (900, {"plate_compliance": 2e-9})),  # 4.5 ms
    "ModalPlate": ({}, {"contact_force": 50.0, "active_force": -20.0},
                   (40, {"contact_force": 900.0, "active_force": 300.0})),
    "SphereRadiator": ({"receiver_radius": 1.0, "receiver_count": 8}, {"contact_force": 500.0},
                       (900, {"contact_force": 1000.0})),  # heard at 1 m after 2.9 ms
}


@pytest.mark.parametrize("model", sorted(STATE_CASES))
def test_state_saved_then_detoured_restores_every_output_exactly(raw, model):
    """Save a state; step on with other inputs (the sphere impacts, is caught and released
    in the detour); restore; the run from the saved state then repeats exactly, every
    output of every type, whatever the detour changed."""
    parameters, inputs, (detour_steps, detour) = STATE_CASES[model]
    fmu = raw(model)
    fmu.init(**parameters)
    fmu.set(**inputs)
    t = 0.0
    for _ in range(5):
        fmu.fmu.doStep(t, 1e-6)
        t += 1e-6
    state = fmu.fmu.getFMUstate()

    def run(start):
        rows, time = [], start
        for k, h in enumerate((1e-6, 1e-6, 2e-4, 1e-6)):
            fmu.set(**{name: value * (1 + 0.1 * k) for name, value in inputs.items()})
            fmu.fmu.doStep(time, h)
            time += h
            rows.append(fmu.outputs())
        return np.array(rows)

    first = run(t)
    fmu.fmu.setFMUstate(state)
    fmu.set(**detour)
    time, seen = t, []
    for _ in range(detour_steps):  # 5 us steps: the releases at k drop_period fall on them
        fmu.fmu.doStep(time, 5e-6)
        time += 5e-6
        seen.append(fmu.outputs())
    assert not np.array_equal(seen[-1], first[0])  # the detour changed what is observed
    fmu.fmu.setFMUstate(state)
    second = run(t)
    fmu.fmu.freeFMUstate(state)
    np.testing.assert_array_equal(first, second)


THREADS = """
import sys, threading
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
md = read_model_description(path)
refs = {v.name: v.valueReference for v in md.modelVariables}

def work(name, x):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([refs["impact_x"]], [x])
    fmu.exitInitializationMode()
    fmu.setReal([refs["contact_force"]], [10.0])
    for n in range(200):
        fmu.doStep(n * 1e-6, 1e-6)
    assert fmu.getReal([refs["impact_displacement"]])[0] > 0.0
    fmu.terminate()
    fmu.freeInstance()

threads = [threading.Thread(target=work, args=(f"plate{i}", 0.3 + 0.1 * i)) for i in range(2)]
for thread in threads:
    thread.start()
for thread in threads:
    thread.join()
"""


def test_two_instances_in_two_threads_then_the_process_exits_cleanly(fmu):
    """Two ModalPlate instances stepped at once from two threads, 20 processes in a row."""
    script = textwrap.dedent(THREADS)
    for k in range(20):
        run = subprocess.run([sys.executable, "-c", script, str(fmu("ModalPlate"))],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, (k, run.returncode, run.stderr[-2000:])


IN_INITIALISATION = {"SphereContact": {"drop_height": 1e-6, "initial_velocity": 0.5,
                                       "max_contact_step": 1e-3},  # 0.2 ms steps in contact
                     "ModalPlate": {"contact_force": 50.0},
                     "AcousticRadiator": {"modal_velocity[1]": 1e-3}}


def saved_in_initialisation(fmu: Raw, model: str):
    """Set up, enter initialisation mode, set the model's values; the state saved there."""
    fmu.fmu.setupExperiment(startTime=0.0)
    fmu.fmu.enterInitializationMode()
    fmu.set(**IN_INITIALISATION.get(model, {}))
    return fmu.fmu.getFMUstate()


def initialised_run(fmu: Raw, h: float) -> np.ndarray:
    """Exit initialisation mode, then five steps of h s: every output after each."""
    fmu.fmu.exitInitializationMode()
    rows, t = [], 0.0
    for _ in range(5):
        fmu.fmu.doStep(t, h)
        t += h
        rows.append(fmu.outputs())
    return np.array(rows)


@pytest.mark.parametrize("model", MODELS)
def test_state_saved_in_initialisation_mode_restores_it(raw, model):
    """Saved before exitInitializationMode: restoring it later takes the FMU back there,
    its outputs as they were and its steps refused until it is initialised again."""
    fmu = raw(model)
    state = saved_in_initialisation(fmu, model)
    before = fmu.outputs()
    first = initialised_run(fmu, 2e-4)
    fmu.fmu.setFMUstate(state)
    assert np.array_equal(fmu.outputs(), before)
    fmu.fmu.freeFMUstate(state)
    assert np.any(first != before) or model in ("AcousticRadiator",  # the sound: 28 ms away
                                                "SphereRadiator")
    error_of(lambda: fmu.fmu.doStep(1e-3, 2e-4))  # not initialised again yet


@pytest.mark.parametrize("model", ["SphereContact", "ModalPlate"])
def test_initialising_again_after_restoring_a_pre_initialisation_state(raw, model):
    """Initialising again from the restored state repeats the first run exactly."""
    fmu = raw(model)
    state = saved_in_initialisation(fmu, model)
    first = initialised_run(fmu, 1e-6)
    fmu.fmu.setFMUstate(state)
    second = initialised_run(fmu, 1e-6)
    fmu.fmu.freeFMUstate(state)
    assert np.any(first != 0.0)
    np.testing.assert_array_equal(first, second)
