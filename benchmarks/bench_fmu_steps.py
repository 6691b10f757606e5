"""Cost of one doStep, and of a set + doStep + get of the coupling variables, per FMU.

Run: python benchmarks/bench_fmu_steps.py. Each FMU runs through orchestrator.slave
(fmpy's ctypes binding, pythonfmu inside) at 1 us and at 0.2 ms steps. The baseline,
timed in the same run, is the cheapest call into a pythonfmu FMU: fmi2GetReal of one
variable through a cached handle (its ``read``: the call itself, whatever the handle's
cache would skip; the sets and gets below are timed so too). Figures are medians of
single calls, in microseconds, and the mean of set + doStep + get: the radiator
evaluates forced intervals in blocks, one step in a block's length carrying the
block's cost, which only the mean shows. The radiator runs forced at every step (an
active force) and ringing freely (an impact's tail), read at all 513 receivers or at
3, with its power and energy.

Floors, timed in the same run: the doStep of a pythonfmu FMU that does nothing (built
here from IDLE_SOURCE: the call's own cost), each model's own step in numpy with no FMI
(PlateDynamics.step, Radiator.step, fed the FMU's inputs; the "model us" columns: the
step's median, and the mean of it and the reads of the outputs the FMU is read for),
and the set and get of the case's values with no step between (the FMI transfer alone).
The last table sets each per-step goal beside the measured ratio and that floor: the
idle doStep and the model's step, plus the transfer for a set + doStep + get.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmus.build import ensure_fmu  # noqa: E402
from fmus.physics.materials import Plate  # noqa: E402
from fmus.physics.plate import PlateDynamics, plate_modes  # noqa: E402
from fmus.physics.radiation import Radiator  # noqa: E402
from fmus.physics.receivers import hemisphere  # noqa: E402
from orchestrator.slave import Handle, Slave  # noqa: E402

STEPS = (1e-6, 2e-4)  # s
CALLS = {1e-6: 2000, 2e-4: 1000}  # timed calls per case and step size
PLATE_PREDICTION = ["contact_free_displacement", "contact_free_velocity", "contact_compliance",
                    "contact_velocity_compliance"]
SPHERE_INPUTS = ["plate_free_displacement", "plate_free_velocity", "plate_compliance",
                 "plate_velocity_compliance"]
SPHERE_OUTPUTS = ["contact_force", "indentation", "sphere_velocity"]
ACOUSTIC = 24  # acoustic modes
MODAL = [f"modal_{kind}[{k}]" for kind in ("displacement", "velocity")
         for k in range(1, ACOUSTIC + 1)]


@dataclass
class Case:
    """One FMU in one regime: the inputs written (rows cycled), the outputs read, and
    optionally a state rolled back to (untimed) every ``span`` steps."""

    label: str
    slave: Slave
    inputs: Handle
    rows: np.ndarray
    outputs: Handle
    rollback: object | None = None
    span: int = 0
    time: float = 0.0
    model: Callable[[float, int], None] | None = None  # the model's own step i of h s
    model_reads: Callable[[], None] | None = None  # and its reads of the outputs read

    def measure_model(self, h: float, calls: int) -> tuple[float, float] | None:
        """Median us of the model's own step (numpy, no FMI) and mean us of the step and
        its reads, if it has a model."""
        if self.model is None:
            return None
        step, trip = np.empty(calls), np.empty(calls)
        for i in range(calls):
            t0 = time.perf_counter()
            self.model(h, i)
            t1 = time.perf_counter()
            if self.model_reads is not None:
                self.model_reads()
            step[i], trip[i] = t1 - t0, time.perf_counter() - t0
        return float(np.median(step) * 1e6), float(np.mean(trip) * 1e6)

    def transfer(self, calls: int = 500) -> float:
        """Median us of the set and the get of the case's values with no step between."""
        def both() -> None:
            self.inputs.write()
            self.outputs.read()
        return median_us(both, calls)

    def measure(self, h: float, calls: int) -> tuple[float, float, float]:
        """Median us of do_step alone and of set + do_step + get, and the latter's mean."""
        step, trip = np.empty(calls), np.empty(calls)
        start_time = self.time
        for i in range(calls):
            if self.rollback is not None and i % self.span == 0:
                self.slave.set_state(self.rollback)
                self.time = start_time
            t0 = time.perf_counter()
            self.inputs.values[:] = self.rows[i % len(self.rows)]
            self.inputs.write()
            t1 = time.perf_counter()
            self.slave.do_step(self.time, h)
            t2 = time.perf_counter()
            self.outputs.read()
            t3 = time.perf_counter()
            self.time += h
            step[i], trip[i] = t2 - t1, t3 - t0
        return (float(np.median(step) * 1e6), float(np.median(trip) * 1e6),
                float(np.mean(trip) * 1e6))


def median_us(call, calls: int = 5000) -> float:
    spent = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        call()
        spent[i] = time.perf_counter() - start
    return float(np.median(spent) * 1e6)


def open_slave(model: str, name: str, **parameters) -> Slave:
    slave = Slave(ensure_fmu(model), name)
    slave.set_values(parameters)
    slave.initialize(0.0)
    return slave


def sphere_cases(plate: Slave, h: float) -> list[Case]:
    """The sphere in free flight (1 m drop) and in contact (from first touch, rolled
    back while the contact lasts), fed the resting plate's prediction for step h."""
    plate.set("prediction_step", h)
    prediction = plate.handle(PLATE_PREDICTION).get().copy()[None, :]
    flying = open_slave("SphereContact", f"flight{h:g}", drop_height=1.0)
    touching = open_slave("SphereContact", f"contact{h:g}", drop_height=0.0,
                          initial_velocity=math.sqrt(2 * 9.81 * 0.05))
    return [
        Case("SphereContact, free flight", flying, flying.handle(SPHERE_INPUTS), prediction,
             flying.handle(SPHERE_OUTPUTS)),
        Case("SphereContact, in contact", touching, touching.handle(SPHERE_INPUTS), prediction,
             touching.handle(SPHERE_OUTPUTS), touching.get_state(), max(1, round(3e-4 / h))),
    ]


RECEIVERS = {"513 receivers": [f"pressure[{k}]" for k in range(1, 514)],
             "3 receivers": ["pressure[1]", "pressure[257]", "pressure[513]"]}
FREE_AFTER = 160  # 0.2 ms steps after the last force before the sound rings freely


def radiator_case(h: float, forced: bool, read: str) -> Case:
    """513 receivers fed a plate (24 modes) under a random force at the impact point for
    30 ms of warm-up (the sound has reached every receiver), then still forced (an
    active force: every sample interval forced) or ringing freely (the impact's tail,
    160 steps on: no forced interval left); the power, energy and ``read`` pressures
    read after every step."""
    modes = plate_modes(Plate(), 2.0 * math.pi * 2500.0)
    plate = PlateDynamics(modes, [(0.4, 0.35)])
    warm = 150 if forced else 150 + FREE_AFTER
    rng = np.random.default_rng(1)
    force = np.concatenate([rng.standard_normal(150), np.zeros(warm - 150),
                            rng.standard_normal(CALLS[h]) * forced])
    rows = []
    for f in force:
        rows.append(np.concatenate([plate.q, plate.v]))
        plate.step(h if len(rows) > warm else 2e-4, [f])
    radiator = open_slave("AcousticRadiator", f"radiator{h:g}{forced}{read}")
    inputs = radiator.handle(MODAL)
    warm_up = Case("warm-up", radiator, inputs, np.array(rows[:warm]), inputs)
    warm_up.measure(2e-4, warm)
    twin = Radiator(modes, hemisphere())
    for row in rows[:warm]:
        twin.step(2e-4, row[:ACOUSTIC], row[ACOUSTIC:])
    timed = np.array(rows[warm:])

    def model(step: float, i: int) -> None:  # the same steps, in numpy
        row = timed[i % len(timed)]
        twin.step(step, row[:ACOUSTIC], row[ACOUSTIC:])

    def reads() -> None:
        _ = twin.power, twin.energy, twin.pressure

    kind = "forced" if forced else "free"
    return Case(f"AcousticRadiator, {kind}, {read}", radiator, inputs, timed,
                radiator.handle([*RECEIVERS[read], "power", "energy"]), time=warm_up.time,
                model=model, model_reads=reads)


IDLE_SOURCE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Idle(Fmi2Slave):
    """An FMU whose step does nothing: what any pythonfmu doStep costs at the least."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def idle_step_us(folder: Path, calls: int = 5000) -> float:
    """Median us of the doStep of the Idle FMU (built into ``folder`` by pythonfmu's
    builder), timed as Case.measure times a doStep."""
    from pythonfmu.builder import FmuBuilder

    source = folder / "idle.py"
    source.write_text(IDLE_SOURCE)
    with Slave(FmuBuilder.build_FMU(source, dest=folder), "idle") as idle:
        idle.initialize(0.0)
        spent, t, h = np.empty(calls), 0.0, 2e-4
        for i in range(calls):
            start = time.perf_counter()
            idle.do_step(t, h)
            spent[i] = time.perf_counter() - start
            t += h
    return float(np.median(spent) * 1e6)


def plate_model(plate: Slave, forces: np.ndarray) -> tuple[Callable[[float, int], None],
                                                           Callable[[], None]]:
    """The plate FMU's own step in numpy (PlateDynamics.step of its modes and its two
    force points, contact and active, the contact force cycled through ``forces``) and
    the reads of what the plate case reads: the prediction for the step and the 24
    acoustic modes' q and q'."""
    modes = plate_modes(Plate(), 2.0 * math.pi * plate.get("mode_frequency_limit"))
    dynamics = PlateDynamics(modes, [(plate.get("impact_x"), plate.get("impact_y")),
                                     (plate.get("control_x"), plate.get("control_y"))])
    ends = [np.array([f, 0.0]) for f in forces[:, 0]]
    step = [0.0]

    def model(h: float, i: int) -> None:
        dynamics.step(h, ends[i % len(ends)])
        step[0] = h

    def reads() -> None:
        dynamics.prediction(step[0], 0, np.zeros(2))
        dynamics.lowest(ACOUSTIC)
    return model, reads


def main() -> None:
    plate = open_slave("ModalPlate", "plate")
    assert plate.get("mode_count") == 5748
    one = plate.handle(["impact_displacement"])
    baseline = median_us(one.read)
    by_name = median_us(lambda: plate.get("impact_displacement"))
    print(f"baseline: fmi2GetReal of 1 variable through a handle {baseline:.2f} us "
          f"(Slave.get by name {by_name:.2f} us = {by_name / baseline:.1f} x); timed again "
          f"right before each case, whose ratios use that figure")
    forces = 1e3 * np.random.default_rng(2).random((CALLS[1e-6], 1))
    model, reads = plate_model(plate, forces)
    plate_case = Case("ModalPlate, 5748 modes", plate, plate.handle(["contact_force"]), forces,
                      plate.handle(PLATE_PREDICTION + MODAL), model=model, model_reads=reads)
    with tempfile.TemporaryDirectory() as folder:
        idle_step = idle_step_us(Path(folder))
    idle_base = median_us(one.read)
    rows = []
    for h in STEPS:
        plate.set("prediction_step", h)
        radiators = [radiator_case(h, forced, read) for forced in (True, False)
                     for read in RECEIVERS]
        for case in [*sphere_cases(plate, h), plate_case, *radiators]:
            base = median_us(one.read, 2000)  # the machine's speed drifts: the base beside
            step, trip, mean = case.measure(h, CALLS[h])  # each case
            rows.append((case.label, h, base, step, trip, mean, len(case.inputs),
                         len(case.outputs), case.measure_model(h, CALLS[h]), case.transfer()))
            if case.rollback is not None:
                case.slave.free_state(case.rollback)
            if case is not plate_case:
                case.slave.close()
    plate.close()
    print(f"{'FMU':42s} {'step':>6} {'base us':>8} {'doStep us':>10} {'x base':>7} "
          f"{'set+step+get us':>16} {'x base':>7} {'mean us':>8} {'x base':>7}  set/get"
          f"  {'model us':>9} {'mean':>7} {'transfer us':>12}")
    for label, h, base, step, trip, mean, n_in, n_out, model, transfer in rows:
        alone = (f"  {model[0]:9.1f} {model[1]:7.1f}" if model else " " * 19) \
            + f" {transfer:12.1f}"
        print(f"{label:42s} {format_step(h):>6} {base:8.2f} {step:10.1f} {step / base:7.1f} "
              f"{trip:16.1f} {trip / base:7.1f} {mean:8.1f} {mean / base:7.1f}  {n_in}/{n_out}"
              + alone)
    print(f"model us: the model's own step in numpy, no FMI (median), and the mean of it and "
          f"its reads; transfer us: the case's set and get with no step between. An FMU "
          f"whose doStep does nothing: {idle_step:.2f} us = {idle_step / idle_base:.2f}x a get "
          f"({idle_base:.2f} us, timed beside it)")
    print_goals(rows, idle_step / idle_base)


GOALS = (  # (label, step size, which figure: doStep median or set+step+get mean, goal)
    ("ModalPlate, 5748 modes", 2e-4, "doStep", 8.0),
    ("AcousticRadiator, forced, 513 receivers", 2e-4, "mean", 15.0),
    ("AcousticRadiator, free, 3 receivers", 2e-4, "doStep", 3.0),
)


def print_goals(rows: list[tuple], idle: float) -> None:
    """Each goal (x a get) beside the measured ratio and the floor, in gets: the idle
    doStep and the model's own step (its median for a doStep; for a set + doStep + get,
    the mean of it and its reads, and the case's transfer)."""
    print(f"{'goal (x a get, 0.2 ms)':66s} {'goal':>6} {'measured':>9} {'floor':>7}")
    for label, h, figure, goal in GOALS:
        row = next(r for r in rows if r[0] == label and r[1] == h)
        base, step, mean, model, transfer = row[2], row[3], row[5], row[8], row[9]
        measured, floor = ((step, model[0]) if figure == "doStep"
                           else (mean, model[1] + transfer))
        name = f"{label}, {'doStep' if figure == 'doStep' else 'set + doStep + get, mean'}"
        print(f"{name:66s} {goal:6.1f} {measured / base:9.1f} {idle + floor / base:7.1f}")


def format_step(h: float) -> str:
    return f"{h * 1e6:g} us" if h < 1e-4 else f"{h * 1e3:g} ms"


if __name__ == "__main__":
    main()
