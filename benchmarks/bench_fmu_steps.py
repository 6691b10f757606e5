"""Cost of one doStep, and of a set + doStep + get of the coupling variables, per FMU.

Run: python benchmarks/bench_fmu_steps.py. Each FMU runs through
orchestrator.cosim.slave (fmpy's ctypes binding, pythonfmu inside) at 1 us and at 0.2 ms
steps. The baseline, timed in the same run, is a cheap call into a pythonfmu FMU:
fmi2GetReal of one variable through a cached handle (its ``read``: the call itself,
whatever the handle's cache would skip; the sets and gets below are timed so too).
Figures are medians of single calls, in microseconds, and means of set + doStep + get:
the radiator evaluates forced intervals in blocks, one step in a block's length
carrying the block's cost, which only the mean shows. The radiator runs forced at every
step (an active force) and ringing freely (an impact's tail), read at all 513 receivers
or at 3, with its power and energy.

Floors: the doStep of a pythonfmu FMU that does nothing (built here from IDLE_SOURCE: the
call's own cost) and each model's own step in numpy with no FMI (PlateDynamics.step,
Radiator.step, fed the FMU's inputs; the "model us" columns: the step's median, and the
mean of it and the reads of the outputs the FMU is read for). Beside them, this FMU's
own set and get of the case's values again with no step between (its transfer: no
floor, a leaner FMI layer could cut part of it). A case times a block of BLOCK calls of
each kind in turn, the first a block of the baseline get, so a ratio is taken block by
block against the gets of the same round, milliseconds apart, each kind warm in its
block: this machine's call cost switches between about 2.8 and 6 us for seconds at a
time. The last table sets each per-step goal beside the measured ratio and the floor:
the idle doStep and the model's step (for a set + doStep + get, its step and reads).
The first table's last column is the CPU time over the wall time of the case's whole
measurement (below 1: the process waited for the CPU, and the case's figures with it).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from results import add_save_option, saved  # noqa: E402

from fmus.build import ensure_fmu  # noqa: E402
from fmus.physics.materials import Plate  # noqa: E402
from fmus.physics.plate import PlateDynamics, plate_modes  # noqa: E402
from fmus.physics.radiation import Radiator  # noqa: E402
from fmus.physics.receivers import hemisphere  # noqa: E402
from orchestrator.cosim.slave import Handle, Slave  # noqa: E402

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


BLOCK = 50  # calls of one kind timed in a row (warm), before the next kind's


@dataclass
class Timings:
    """Single calls of one case, in us, in blocks of BLOCK calls of each kind in turn: the
    base get, the idle FMU's doStep, the FMU's set + doStep + get (and the doStep alone),
    the set and get again with no step (the transfer), and the model's own step and its
    reads (zeros without a model)."""

    base: np.ndarray
    idle: np.ndarray
    step: np.ndarray
    trip: np.ndarray
    transfer: np.ndarray
    model: np.ndarray
    model_trip: np.ndarray

    def ratio(self, *names: str, statistic: Callable = np.median) -> float:
        """Block by block, the ``statistic`` (np.median or np.mean) of ``names`` (summed
        call by call: only for means) over the median of the round's base; the blocks'
        ratios then combined by the same statistic (a mean keeps the radiator's block
        evaluations, one every 16 forced intervals, at their share)."""
        assert statistic is np.mean or len(names) == 1
        parts = sum(getattr(self, name) for name in names)
        blocks = [statistic(part) / np.median(base) for part, base in
                  zip(np.split(parts, self.blocks), np.split(self.base, self.blocks),
                      strict=True)]
        return float(statistic(blocks))

    @property
    def blocks(self) -> int:
        return self.base.size // BLOCK


@dataclass
class Case:
    """One FMU in one regime: the inputs written (rows cycled), the outputs read,
    optionally a state rolled back to (untimed) every ``span`` steps, and optionally the
    model's own step i of h s in numpy (``model``) and its reads (``model_reads``)."""

    label: str
    slave: Slave
    inputs: Handle
    rows: np.ndarray
    outputs: Handle
    rollback: object | None = None
    span: int = 0
    time: float = 0.0
    model: Callable[[float, int], None] | None = None
    model_reads: Callable[[], None] | None = None

    def measure(self, h: float, calls: int, base: Handle, idle: Idle) -> Timings:
        """``calls`` (a multiple of BLOCK) of each kind, a block of each in turn: every
        ratio compares blocks timed milliseconds apart (the machine's speed drifts over
        seconds), each kind warm in its block."""
        assert calls % BLOCK == 0, f"calls = {calls} must be a multiple of {BLOCK}"
        t = {name: np.zeros(calls) for name in Timings.__dataclass_fields__}
        start_time = self.time
        self.inputs.write()  # untimed: the FMU's read and write plans made, no step
        self.outputs.read()
        for first in range(0, calls, BLOCK):
            block = range(first, first + BLOCK)
            for i in block:
                t0 = time.perf_counter()
                base.read()
                t["base"][i] = time.perf_counter() - t0
            for i in block:
                t0 = time.perf_counter()
                idle.slave.do_step(idle.time, idle.step)
                t["idle"][i] = time.perf_counter() - t0
                idle.time += idle.step
            for i in block:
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
                t["step"][i], t["trip"][i] = t2 - t1, time.perf_counter() - t0
                self.time += h
            for i in block:
                t0 = time.perf_counter()
                self.inputs.write()
                self.outputs.read()
                t["transfer"][i] = time.perf_counter() - t0
            if self.model is None:
                continue
            for i in block:
                t0 = time.perf_counter()
                self.model(h, i)
                t1 = time.perf_counter()
                if self.model_reads is not None:
                    self.model_reads()
                t["model"][i], t["model_trip"][i] = t1 - t0, time.perf_counter() - t0
        return Timings(**{name: values * 1e6 for name, values in t.items()})


def median_us(call: Callable[[], object]) -> float:
    """Median us of 5000 single calls."""
    calls = 5000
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
    twin = Radiator(modes, hemisphere())
    for n, row in enumerate(rows[:warm]):  # the FMU and its model warmed up alike
        inputs.set(row)
        radiator.do_step(n * 2e-4, 2e-4)
        twin.step(2e-4, row[:ACOUSTIC], row[ACOUSTIC:])
    timed = np.array(rows[warm:])

    def model(step: float, i: int) -> None:  # the same steps, in numpy
        row = timed[i % len(timed)]
        twin.step(step, row[:ACOUSTIC], row[ACOUSTIC:])

    def reads() -> None:
        _ = twin.power, twin.energy, twin.pressure

    kind = "forced" if forced else "free"
    return Case(f"AcousticRadiator, {kind}, {read}", radiator, inputs, timed,
                radiator.handle([*RECEIVERS[read], "power", "energy"]), time=warm * 2e-4,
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


class Idle:
    """The Idle FMU (built into a folder by pythonfmu's builder), stepped by ``step`` s
    from ``time``."""

    step = 2e-4

    def __init__(self, folder: Path) -> None:
        from pythonfmu.builder import FmuBuilder

        source = folder / "idle.py"
        source.write_text(IDLE_SOURCE)
        self.slave = Slave(FmuBuilder.build_FMU(source, dest=folder), "idle")
        self.slave.initialize(0.0)
        self.time = 0.0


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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark()


def benchmark() -> None:
    """Every case at both step sizes, timed and printed, then the goals."""
    plate = open_slave("ModalPlate", "plate")
    assert plate.get("mode_count") == 5748
    one = plate.handle(["impact_displacement"])
    baseline = median_us(one.read)
    by_name = median_us(lambda: plate.get("impact_displacement"))
    print(f"baseline: fmi2GetReal of 1 variable through a handle {baseline:.2f} us "
          f"(Slave.get by name {by_name:.2f} us = {by_name / baseline:.1f} x); timed again "
          f"in blocks that open every round of a case's blocks of calls")
    forces = 1e3 * np.random.default_rng(2).random((CALLS[1e-6], 1))
    model, reads = plate_model(plate, forces)
    plate_case = Case("ModalPlate, 5748 modes", plate, plate.handle(["contact_force"]), forces,
                      plate.handle(PLATE_PREDICTION + MODAL), model=model, model_reads=reads)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        idle = Idle(Path(folder))
        for h in STEPS:
            plate.set("prediction_step", h)
            radiators = [radiator_case(h, forced, read) for forced in (True, False)
                         for read in RECEIVERS]
            for case in [*sphere_cases(plate, h), plate_case, *radiators]:
                wall, cpu = time.perf_counter(), time.process_time()
                timings = case.measure(h, CALLS[h], one, idle)
                share = (time.process_time() - cpu) / (time.perf_counter() - wall)
                rows.append((case, h, timings, share))
                if case.rollback is not None:
                    case.slave.free_state(case.rollback)
                if case is not plate_case:
                    case.slave.close()
        idle.slave.close()
    plate.close()
    print(f"{'FMU':42s} {'step':>6} {'base us':>8} {'doStep us':>10} {'x base':>7} "
          f"{'set+step+get us':>16} {'x base':>7} {'mean us':>8} {'x base':>7} {'set/get':>7}"
          f"  {'model us':>9} {'+reads':>7} {'transfer us':>12} {'idle us':>8} {'cpu/wall':>8}")
    for case, h, t, share in rows:
        base = np.median(t.base)
        alone = (f"  {np.median(t.model):9.1f} {np.mean(t.model_trip):7.1f}"
                 if case.model else " " * 19)
        print(f"{case.label:42s} {format_step(h):>6} {base:8.2f} {np.median(t.step):10.1f} "
              f"{t.ratio('step'):7.1f} {np.median(t.trip):16.1f} "
              f"{t.ratio('trip'):7.1f} {np.mean(t.trip):8.1f} "
              f"{t.ratio('trip', statistic=np.mean):7.1f} "
              f"{f'{len(case.inputs)}/{len(case.outputs)}':>7}{alone} "
              f"{np.median(t.transfer):12.1f} "
              f"{np.median(t.idle):8.2f} {share:8.2f}")
    print(f"x base: over blocks of {BLOCK} calls, the median of a block's median over the "
          f"median of the {BLOCK} gets that open its round (for the mean: the mean of a "
          "block's mean over it); model us: the model's own step in numpy, no FMI (median), "
          "+reads: the mean of it and its reads; transfer us: this FMU's set and get of the "
          "case's values again with no step between; idle us: the doStep of an FMU that does "
          "nothing; cpu/wall: the CPU time over the wall time of the case's whole measurement")
    print_goals(rows)


GOALS = (  # (label, step size, which figure: doStep median or set+step+get mean, goal)
    ("ModalPlate, 5748 modes", 2e-4, "doStep", 8.0),
    ("AcousticRadiator, forced, 513 receivers", 2e-4, "mean", 15.0),
    ("AcousticRadiator, free, 3 receivers", 2e-4, "doStep", 3.0),
)


def print_goals(rows: list[tuple[Case, float, Timings, float]]) -> None:
    """Each goal (x a get) beside the measured ratio and the floor, in gets, block by
    block as the ratios: the idle doStep and the model's own step (medians); for a set +
    doStep + get, the mean of the idle doStep and the model's step and reads (the FMU's
    set and get of the values are left out: a leaner FMI layer could cut part of them)."""
    print(f"{'goal (x a get)':66s} {'step':>6} {'goal':>6} {'measured':>9} {'floor':>7}")
    for label, h, figure, goal in GOALS:
        t = next(row[2] for row in rows if row[0].label == label and row[1] == h)
        if figure == "doStep":
            measured, floor = t.ratio("step"), t.ratio("idle") + t.ratio("model")
        else:
            measured = t.ratio("trip", statistic=np.mean)
            floor = t.ratio("idle", "model_trip", statistic=np.mean)
        name = f"{label}, {'doStep' if figure == 'doStep' else 'set + doStep + get, mean'}"
        print(f"{name:66s} {format_step(h):>6} {goal:6.1f} {measured:9.1f} {floor:7.1f}")


def format_step(h: float) -> str:
    return f"{h * 1e6:g} us" if h < 1e-4 else f"{h * 1e3:g} ms"


if __name__ == "__main__":
    main()
