"""A 1 s impact run (impact at (0.4, 0.35), dropped from 5 cm): our multi-rate master
against fixed 1 us stepping, in our own master and in libcosim, on the same system.

Baseline: libcosimpy (the C++ Open Simulation Platform master) running the exported
.ssp with contact and plate at a fixed 1 us and the radiator every 0.2 ms. Also: our
fixed-step Jacobi master on the same .ssp at the same steps, and the multi-rate run in
process (the FMUs' models and the same algorithm without FMI: what the co-simulation
costs beyond its physics; both timed three times, alternating, their medians shown).
The start-up share is beside its floor: a new process that imports numpy and fmpy only.
The multi-rate run and its start-up and total in a new process are timed on the FMI 2.0
FMUs and on their FMI 3.0 variants ([run] fmi_version = 3), side by side.
Accuracy: the first contact against the monolithic reference solver
(fmus/physics/impact.py) started at first touch. (tests/ hold the multi-rate run's
radiated energy to the fixed-1-us one.)

    python benchmarks/bench_impact_run.py [--stop 1.0] [--fixed-stop 1.0]

``--fixed-stop`` shortens the two fixed-1-us runs (here libcosim takes about 5.5 minutes
of wall time per simulated second, our Jacobi master 1.5); their wall and CPU times are
then scaled to 1 s, said so. Every run's CPU time (of this process, libcosim's threads
included) is printed beside its wall time.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import add_save_option, saved

from fmus.build import ensure_fmus
from fmus.physics.impact import ImpactSetup, simulate_contact, summarize_contact
from orchestrator.cosim.algorithms import FixedStepAlgorithm
from orchestrator.cosim.interop import run_in_libcosim
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.cosim.ssp import write_ssp
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import load_scenario
from orchestrator.impact.system import impact_system

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "impact_position_1.toml"
FINE = 1e-6
REPEATS = 3  # timed runs of the multi-rate co-simulation and of its in-process twin: medians


def contact_figures(time_s, force, indentation, velocity) -> tuple[float, float, float]:
    c = summarize_contact(time_s, force, indentation, velocity)
    return c.peak_force, c.duration, c.rebound_velocity


STARTUP = """
import json, sys, time
from orchestrator.cosim.observers import MemoryObserver
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import load_scenario

class FirstStep(MemoryObserver):
    def _open(self):  # called as the run reaches its first macro step
        super()._open()
        self.at = time.time()

scenario = load_scenario(sys.argv[1])
scenario.run.update(stop_time=float(sys.argv[2]), figures=False, fmi_version=int(sys.argv[3]))
first = FirstStep([])
run_scenario(scenario, observers=[first])
print(json.dumps({"first_step": first.at, "end": time.time()}))
"""


def startup_share(stop: float, fmi_version: int = 2) -> tuple[float, float]:
    """Start-up (process start to the first macro step) and the whole run, wall s, of
    ``impactnoise run``'s work in a new process (the kernel cache warm) on the FMUs of
    ``fmi_version``."""
    return runs_at_once(stop, 1, fmi_version)


def runs_at_once(stop: float, count: int, fmi_version: int = 2) -> tuple[float, float]:
    """``count`` such runs started together in ``count`` new processes: the latest
    start-up and the latest end, wall s from the launch."""
    launch = time.time()
    processes = [subprocess.Popen([sys.executable, "-c", STARTUP, str(SCENARIO), repr(stop),
                                   str(fmi_version)],
                                  stdout=subprocess.PIPE, text=True) for _ in range(count)]
    times = []
    for process in processes:
        out, _ = process.communicate()
        if process.returncode:
            raise RuntimeError(f"a run in a new process failed (exit {process.returncode})")
        times.append(json.loads(out.splitlines()[-1]))
    return (max(t["first_step"] for t in times) - launch, max(t["end"] for t in times) - launch)


IMPORTS_ONLY = "import time, numpy, fmpy.fmi2, fmpy.model_description; print(time.time())"


def imports_only(repeats: int = 3) -> float:
    """Median wall s from the launch of a new process to the end of its imports of numpy
    and fmpy (timed as the start-up is): what any run's start-up costs at the least."""
    spent = []
    for _ in range(repeats):
        launch = time.time()
        out = subprocess.run([sys.executable, "-c", IMPORTS_ONLY], check=True,
                             capture_output=True, text=True).stdout
        spent.append(float(out.split()[-1]) - launch)
    return sorted(spent)[repeats // 2]


PARTS = (  # (part, what the profiled functions' files contain), first match wins
    ("contact (physics)", ("physics/contact.py", "sphere_contact.py")),
    ("plate (physics)", ("physics/plate.py", "modal_plate.py")),
    ("radiator (physics)", ("physics/radiation.py", "acoustic_radiator.py")),
    ("observers", ("orchestrator/cosim/observers.py",)),
    ("FMI layer (FMU side, importer side)", ("fmi_slave.py", "pythonfmu", "fmpy",
                                            "orchestrator/cosim/slave.py")),
    ("master (algorithm, system)", ("orchestrator/",)),
)


def breakdown(scenario) -> dict[str, float]:
    """Own time (s) of the functions of each part in one profiled co-simulation, the rest
    (numpy, the C layers' own time inside the FMI calls) under "other"."""
    import cProfile
    import pstats

    profile = cProfile.Profile()
    profile.runcall(run_scenario, scenario)
    parts = dict.fromkeys([name for name, _ in PARTS] + ["other"], 0.0)
    for (filename, _, function), (_, _, own, _, _) in pstats.Stats(profile).stats.items():
        part = next((name for name, marks in PARTS if any(m in filename for m in marks)),
                    "FMI layer (FMU side, importer side)" if function.startswith("fmi2")
                    else "other")
        parts[part] += own
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=1.0, help="simulated time, s")
    parser.add_argument("--fixed-stop", type=float, default=None,
                        help="simulated time of the fixed 1 us runs, s (default --stop)")
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark(args)


def benchmark(args: argparse.Namespace) -> None:
    """Every run, timed and printed, then the profile and the start-up."""
    fixed_stop = args.fixed_stop or args.stop
    ensure_fmus()
    ensure_fmus(fmi_version=3)
    scenario = load_scenario(SCENARIO)
    scenario.run.update(stop_time=args.stop, figures=False)
    scenario3 = copy.deepcopy(scenario)
    scenario3.run["fmi_version"] = 3

    history = simulate_contact(ImpactSetup(), 1e-3)
    reference = contact_figures(history.time, history.force, history.indentation,
                                history.sphere_velocity)

    run_scenario(scenario, in_process=True)  # imports and caches warm for every run
    run_scenario(scenario)
    run_scenario(scenario3)
    timed: dict[str, list[tuple[float, float]]] = {"local": [], "fmi2": [], "fmi3": []}
    results = {}
    for _ in range(REPEATS):  # alternating, so a slow spell of the machine hits all
        for kind in timed:
            start, cpu = time.perf_counter(), time.process_time()
            results[kind] = run_scenario(scenario3 if kind == "fmi3" else scenario,
                                         in_process=kind == "local")
            timed[kind].append((time.perf_counter() - start, time.process_time() - cpu))
    local, ours, ours3 = results["local"], results["fmi2"], results["fmi3"]
    (local_wall, local_cpu), (ours_wall, ours_cpu), (ours3_wall, ours3_cpu) = (
        sorted(timed[k])[REPEATS // 2] for k in timed)
    local_contact = contact_figures(local.contact.time, local.contact["contact.contact_force"],
                                    local.contact["contact.indentation"],
                                    local.contact["contact.sphere_velocity"])
    ours_contact = contact_figures(ours.contact.time, ours.contact["contact.contact_force"],
                                   ours.contact["contact.indentation"],
                                   ours.contact["contact.sphere_velocity"])
    energy = ours.summary["radiated_energy_j"]

    system = impact_system(scenario, base_step=FINE)
    names = ["contact.contact_force", "contact.indentation", "contact.sphere_velocity"]
    with tempfile.TemporaryDirectory() as temp:
        ssp = write_ssp(system, Path(temp) / "impact.ssp")
        start, cpu = time.perf_counter(), time.process_time()
        theirs = run_in_libcosim(ssp, fixed_stop, FINE, names)
        libcosim_wall, libcosim_cpu = time.perf_counter() - start, time.process_time() - cpu
    libcosim_contact = contact_figures(theirs[names[0]][0], theirs[names[0]][1],
                                       theirs[names[1]][1], theirs[names[2]][1])

    memory = MemoryObserver(names)
    start, cpu = time.perf_counter(), time.process_time()
    FixedStepAlgorithm(scheme="jacobi").run(system, fixed_stop, [memory])
    fixed_wall, fixed_cpu = time.perf_counter() - start, time.process_time() - cpu
    fixed_contact = contact_figures(memory.time, memory["contact.contact_force"],
                                    memory["contact.indentation"],
                                    memory["contact.sphere_velocity"])

    scale = args.stop / fixed_stop
    print(f"1 s impact run at (0.4, 0.35), dropped from 5 cm; simulated {args.stop:g} s"
          + (f" (fixed-1-us runs: {fixed_stop:g} s, wall and cpu times scaled x{scale:g})"
             if scale != 1 else ""))
    print(f"{'run':<44}{'wall s':>9}{'vs libcosim':>13}{'cpu s':>9}{'peak N':>10}{'err':>9}"
          f"{'t_c us':>9}{'err':>9}{'rebound':>9}{'err':>9}")
    rows = [
        ("monolithic reference (numpy, from touch)", None, None, reference),
        ("libcosim, contact+plate fixed 1 us (baseline)", libcosim_wall * scale,
         libcosim_cpu * scale, libcosim_contact),
        ("our Jacobi master, fixed 1 us", fixed_wall * scale, fixed_cpu * scale,
         fixed_contact),
        ("our multi-rate master, 1 us / 0.2 ms", ours_wall, ours_cpu, ours_contact),
        ("the same, FMI 3.0 FMUs", ours3_wall, ours3_cpu, contact_figures(
            ours3.contact.time, ours3.contact["contact.contact_force"],
            ours3.contact["contact.indentation"], ours3.contact["contact.sphere_velocity"])),
        ("the same, in process (no FMI)", local_wall, local_cpu, local_contact),
    ]
    for label, wall, cpu, (peak, duration, rebound) in rows:
        wall_text = (f"{wall:9.2f}{libcosim_wall * scale / wall:12.1f}x{cpu:9.2f}" if wall
                     else " " * 31)
        print(f"{label:<44}{wall_text}{peak:10.2f}{peak / reference[0] - 1:+9.2%}"
              f"{duration * 1e6:9.2f}{duration / reference[1] - 1:+9.2%}"
              f"{rebound:9.4f}{rebound / reference[2] - 1:+9.2%}")
    parts = breakdown(scenario)
    total = sum(parts.values())
    print("co-simulation time by part (one profiled run, own time of each part's "
          "functions): " + "; ".join(f"{name} {seconds:.2f} s ({seconds / total:.0%})"
                                     for name, seconds in parts.items()))
    startup, whole = startup_share(args.stop)
    floor = imports_only()
    print(f"start-up (process start to the first macro step) {startup:.2f} s of a "
          f"{whole:.2f} s run in a new process: {startup / whole:.1%} (goal at most 10 %); "
          f"a new process imports numpy and fmpy in {floor:.2f} s: a start-up of only that "
          f"before the rest of the same run would be "
          f"{floor / (floor + whole - startup):.1%}")
    startup3, whole3 = startup_share(args.stop, 3)
    print(f"FMI 3.0 FMUs beside FMI 2.0 ({args.stop:g} s run in a new process): start-up "
          f"{startup3:.2f} s vs {startup:.2f} s ({startup3 / startup:.2f}x), total "
          f"{whole3:.2f} s vs {whole:.2f} s ({whole3 / whole:.2f}x); in this process the "
          f"multi-rate run {ours3_wall:.2f} s vs {ours_wall:.2f} s ({ours3_wall / ours_wall:.2f}x);"
          f" identical results: {(ours3.contact.values == ours.contact.values).all()}, radiated "
          f"energy {ours3.summary['radiated_energy_j']:.6g} J")
    _, both = runs_at_once(args.stop, 2)
    print(f"two such runs at once in two processes: {both:.2f} s, {both / whole:.2f}x one run "
          f"(one core each: about 1x on 2 free cores)")
    print(f"multi-rate co-simulation / in process: wall {ours_wall / local_wall:.2f}x "
          f"(goal 1.3x); CPU/wall {ours_cpu / ours_wall:.2f} and "
          f"{local_cpu / local_wall:.2f}; identical results: "
          f"{(ours.contact.values == local.contact.values).all()}")
    print(f"multi-rate: {ours.summary['steps']}; radiated energy {energy:.6g} J "
          f"({ours.summary['radiated_energy_db_re_1pj']:.2f} dB re 1 pJ)")


if __name__ == "__main__":
    main()
