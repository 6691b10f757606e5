"""The ``impactnoise`` command: build and validate the FMUs, run, replay and export scenarios.

Exit status: 0 on success, 1 when ``validate`` finds problems or ``replay`` finds
differences, 2 on bad input (a bad scenario, argument or file, or a failed
co-simulation), reported as one line ``impactnoise: error: <message>`` on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from fmpy.validation import validate_fmu

from orchestrator.cosim import interrupts
from orchestrator.cosim.errors import CosimError, StudyError
from orchestrator.cosim.outputs import output_error, writing, writing_file
from orchestrator.cosim.ssp import write_ssp
from orchestrator.impact.fmus import ensure_fmus
from orchestrator.impact.run import run_scenario
from orchestrator.impact.scenario import load_scenario
from orchestrator.impact.system import impact_system

PROG = "impactnoise"
STUDIES = ("thesis",)
FINE_STEP = object()  # --fixed-step without H: the scenario's fine step


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default sys.argv[1:]); return the exit status."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help, or a usage error argparse has reported
        return int(stop.code or 0)
    with interrupts.deferred():
        try:
            return args.command(args)
        except KeyboardInterrupt as stop:
            return _interrupted(stop)
        except (CosimError, OSError, ValueError) as error:  # ScenarioError is a ValueError
            if interrupts.seen():  # an FMU's failure at a second Ctrl-C
                return _interrupted(error)
            if isinstance(error, OSError) and not isinstance(error, FileNotFoundError):
                error = output_error(error)
            message = "; ".join(line.strip() for line in str(error).splitlines()
                                if line.strip())
            print(f"{PROG}: error: {message}", file=sys.stderr)
            return 2


def _interrupted(stop: BaseException) -> int:
    kept = getattr(stop, "incomplete", None)
    print(f"{PROG}: interrupted; nothing was replaced" + (
        f", and what was computed is in {kept}" if kept else ""), file=sys.stderr)
    return 130


def _overwrite_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing result, once the new one is complete")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Co-simulation of the impact noise of a sphere dropped on a "
                               "baffled plate (FMI 2.0 and 3.0 co-simulation FMUs).")
    commands = parser.add_subparsers(required=True, metavar="COMMAND")

    build = commands.add_parser("build-fmus", help="build the FMUs and print their paths")
    build.add_argument("--force", action=argparse.BooleanOptionalAction, default=True,
                       help="rebuild every FMU (default); --no-force rebuilds only missing "
                            "or stale ones")
    _fmi_version_option(build, "build")
    build.set_defaults(command=_build_fmus)

    run = commands.add_parser("run", help="run a scenario and write its results")
    run.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (.toml)")
    run.add_argument("-o", "--output", type=Path, metavar="OUTPUT_DIR",
                     help="results folder (default: runs/<scenario name>)")
    run.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    _overwrite_option(run)
    run.set_defaults(command=_run)

    replay = commands.add_parser(
        "replay", help="run a result folder's run again (from its manifest.json) and compare "
                       "it with the stored results; exit status 1 if they differ")
    replay.add_argument("folder", type=Path, metavar="RESULT_DIR",
                        help="a folder written by impactnoise run")
    replay.add_argument("--tolerance", type=float, metavar="REL",
                        help="allowed |replayed - stored| as a fraction of each signal's "
                             "largest magnitude (default: 0, bit for bit, with the same code, "
                             "FMUs and environment; 1e-6 otherwise)")
    replay.add_argument("-o", "--output", type=Path, metavar="OUTPUT_DIR",
                        help="keep the replayed results here (default: a temporary folder)")
    replay.add_argument("--quiet", action="store_true", help="no progress bar")
    _overwrite_option(replay)
    replay.set_defaults(command=_replay)

    export = commands.add_parser("export-ssp", help="write a scenario's system as SSP 1.0")
    export.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (.toml)")
    export.add_argument("output", type=Path, metavar="OUTPUT.ssp", help="SSP archive to write")
    export.add_argument("--fixed-step", nargs="?", const=FINE_STEP, type=_step, metavar="H",
                        help="base step H [s] for a fixed-step importer such as libcosim "
                             "(without H: the scenario's fine_step)")
    _overwrite_option(export)
    export.set_defaults(command=_export_ssp)

    sim = commands.add_parser(
        "simulate", help="run any FMI 2.0 or 3.0 co-simulation FMU or SSP system at a fixed step "
                         "and write its outputs (CSV and MAT)")
    sim.add_argument("path", type=Path, metavar="PATH", help="an .fmu or an .ssp archive")
    sim.add_argument("--stop", type=_step, metavar="S", help="stop time [s] (default: the "
                     "SSP's DefaultExperiment, else the FMU's, else 1 s)")
    sim.add_argument("--step", type=_step, metavar="H", help="communication step [s] "
                     "(default: the SSP's base step, else the FMUs' DefaultExperiment step, "
                     "else 1/500 of the run)")
    sim.add_argument("--algorithm", choices=("jacobi", "gauss-seidel"), default="jacobi")
    sim.add_argument("--input", type=Path, metavar="FILE.csv", help="inputs replayed from a "
                     "CSV time series (FMPy's layout: \"time\", then one column per input)")
    sim.add_argument("--interpolation", choices=("step", "linear"), default="step",
                     help="between the input rows: hold (default) or linear (Real inputs)")
    sim.add_argument("--output-variables", nargs="+", metavar="NAME",
                     help="variables to record (component.variable; a bare name for one FMU; "
                          "default: every output)")
    sim.add_argument("-o", "--output", type=Path, metavar="OUTPUT_DIR",
                     help="results folder (default: runs/<file name>)")
    _overwrite_option(sim)
    sim.set_defaults(command=_simulate)

    env = commands.add_parser(
        "fmi-env", help="print the LD_PRELOAD, PYTHONHOME and PYTHONPATH lines a C or C++ FMI "
                        "importer needs to run the FMUs with this Python "
                        "(eval \"$(impactnoise fmi-env)\")")
    env.set_defaults(command=_fmi_env)

    identify = commands.add_parser(
        "identify-paths", help="co-simulate the secondary paths of a scenario's control points "
                               "into a path file for the LMS controller")
    identify.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (.toml)")
    identify.add_argument("output", type=Path, metavar="OUTPUT.npz", help="path file to write")
    identify.add_argument("--duration", type=_step, metavar="S",
                          help="length of the paths [s] (default: the scenario's stop time)")
    identify.add_argument("--receivers", type=int, nargs="+", metavar="R",
                          help="receiver numbers, 1-based (default: all)")
    _overwrite_option(identify)
    identify.set_defaults(command=_identify_paths)

    study = commands.add_parser("study", help="run a study and write its report")
    study.add_argument("name", metavar="NAME", help="the study: thesis (the thesis's Table 5.1 "
                                                    "cases)")
    study.add_argument("-o", "--output", type=Path, metavar="OUTPUT_DIR",
                       help="report folder (default: runs/study-<NAME>, with --quick "
                            "runs/study-<NAME>-quick)")
    study.add_argument("--quick", action="store_true",
                       help="reduced size: 50 ms records, 16 receivers, a damped plate")
    study.add_argument("--physics", choices=("correct", "thesis-literal", "both"),
                       default="both", help="which physics (default: both)")
    study.add_argument("--jobs", type=int, metavar="N",
                       help="processes running at once (default: as many as the cores "
                            "and the available memory allow)")
    _overwrite_option(study)
    study.set_defaults(command=_study)

    sweep = commands.add_parser(
        "sweep", help="run (or resume) a sweep of independent cases on Dask and write its "
                      "table (scenarios/README.md: the SWEEP.toml format)")
    sweep.add_argument("sweep", type=Path, metavar="SWEEP", help="sweep file (.toml)")
    sweep.add_argument("-o", "--output", type=Path, metavar="OUTPUT_DIR",
                       help="results folder; an existing one is resumed (default: "
                            "runs/sweep-<name>)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler, e.g. "
                       "tcp://host:8786 (default: the file's, else a LocalCluster)")
    sweep.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker "
                       "processes (default: the file's, else one per core)")
    sweep.set_defaults(command=_sweep)

    validate = commands.add_parser("validate", help="check FMUs with fmpy's validator")
    validate.add_argument("fmus", nargs="*", type=Path, metavar="FMU",
                          help="FMU files (default: the project's FMUs, built if needed)")
    _fmi_version_option(validate, "check (without FMU files)")
    validate.set_defaults(command=_validate)
    return parser


def _fmi_version_option(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--fmi-version", choices=("2", "3", "both"), default="both",
                        help=f"which FMUs to {what}: the FMI 2.0 ones (build/fmus/), the "
                             f"FMI 3.0 ones (build/fmus/fmi3/) or both (default)")


def _versions(args: argparse.Namespace) -> tuple[int, ...]:
    return (2, 3) if args.fmi_version == "both" else (int(args.fmi_version),)


def _step(text: str) -> float:
    """A step size [s]: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"step must be a number > 0 (s), got {text!r}")
    return value


def _build_fmus(args: argparse.Namespace) -> int:
    for version in _versions(args):
        for path in ensure_fmus(force=args.force, fmi_version=version).values():
            print(path)
    return 0


def _run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.no_figures:
        scenario.run["figures"] = False
    folder = args.output or Path("runs") / scenario.name
    with writing(folder, args.overwrite) as partial:
        result = run_scenario(scenario, partial, progress=not args.quiet)
    for label, value in _summary_lines(result.summary):
        print(f"{label:<18}{value}")
    print(f"{'output':<18}{folder}")
    for warning in result.summary.get("warnings", []):
        print(f"{PROG}: warning: {warning}", file=sys.stderr)
    return 0


def _replay(args: argparse.Namespace) -> int:
    from orchestrator.impact.replay import replay

    def say(lines: list[str]) -> None:
        print("\n".join(lines), flush=True)

    report = replay(args.folder, args.output, args.tolerance, progress=not args.quiet,
                    announce=say, overwrite=args.overwrite)
    say(report.findings())
    return 0 if report.matches else 1


def _summary_lines(summary: dict) -> list[tuple[str, str]]:
    def show(key: str, scale: float, form: str) -> str:
        value = summary.get(key)
        return "n/a" if value is None else format(value * scale, form)

    energy = (show("radiated_energy_j", 1.0, ".4g") + " J ("
              + show("radiated_energy_db_re_1pj", 1.0, ".1f") + " dB re 1 pJ)")
    return [("scenario", str(summary["scenario"])),
            ("impacts", str(summary.get("impacts", 0))),
            ("contact duration", show("contact_duration_s", 1e6, ".1f") + " us"),
            ("peak force", show("peak_contact_force_n", 1.0, ".1f") + " N"),
            ("rebound velocity", show("rebound_velocity_m_s", 1.0, ".4f") + " m/s"),
            ("radiated energy", energy),
            *([("accel. noise", show("acceleration_noise_energy_j", 1.0, ".4g") + " J, "
                + show("acceleration_noise_share", 100.0, ".4g") + " % of the total")]
              if "acceleration_noise_energy_j" in summary else []),
            ("wall time", show("wall_time_s", 1.0, ".1f") + " s"),
            *([("stopped by", summary["stopped_by"])] if summary.get("stopped_by") else [])]


def _simulate(args: argparse.Namespace) -> int:
    from orchestrator.cosim.simulate import describe, simulate

    folder = args.output or Path("runs") / args.path.stem
    with writing(folder, args.overwrite) as partial:
        simulation = simulate(args.path, args.stop, args.step, args.algorithm, args.input,
                              args.interpolation, args.output_variables, partial)
    simulation.files = [folder / path.name for path in simulation.files]  # where they are now
    print(describe(simulation), end="")
    return 0


def _fmi_env(args: argparse.Namespace) -> int:
    from orchestrator.cosim.fmi_env import fmi_environment, shell_lines

    print(shell_lines(fmi_environment()), end="")
    return 0


def _identify_paths(args: argparse.Namespace) -> int:
    from .study import paths

    scenario = load_scenario(args.scenario)
    count = int(scenario.parameters["plate"]["control_count"])
    secondary = [paths.radiate(scenario, paths.secondary_history(scenario, args.duration, k),
                               nodes=None) for k in range(1, count + 1)]
    model = paths.path_model(scenario, secondary if count > 1 else secondary[0],
                             args.receivers)
    target = args.output if args.output.suffix == ".npz" else args.output.with_name(
        args.output.name + ".npz")
    with writing_file(target, args.overwrite) as partial:
        model.save(partial)
    print(target)
    return 0


def study_folder(args: argparse.Namespace) -> Path:
    """The report folder of ``impactnoise study``: the quick size has one of its own."""
    return args.output or Path("runs") / (f"study-{args.name}" + ("-quick" if args.quick
                                                                  else ""))


def _study(args: argparse.Namespace) -> int:
    from .study import cases, thesis, workers

    if args.name not in STUDIES:
        raise ValueError(f"unknown study {args.name!r}; available: {', '.join(STUDIES)}")
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs = {args.jobs} must be >= 1")
    physics = tuple(cases.PHYSICS) if args.physics == "both" else (args.physics,)
    folder = study_folder(args)
    size = cases.QUICK if args.quick else cases.FULL
    chosen = workers.choose("quick" if args.quick else "full", args.jobs)
    print(f"study: {chosen.line()}", flush=True)
    if chosen.expected > chosen.available:
        print(f"{PROG}: warning: --jobs {chosen.count} may need more memory than is "
              f"available", file=sys.stderr)
    sections = study_sections(physics, "quick" if args.quick else "full", chosen.count)
    with writing(folder, args.overwrite) as partial:
        report = thesis.thesis_study(partial, size, physics, chosen.count, sections)
    print(f"{'report':<18}{folder / report.relative_to(partial)}")
    return 0


SEVERAL_FORCES = """\
[sweep]
kind = "placement"
name = "study-several-forces"
workers = {workers}

[placement]
physics = "correct"
size = "{size}"
grid = {grid}
impacts = [1, 2, 3]
actuators = 3
efforts = [0.0, 0.1]
"""


def study_sections(physics: Sequence[str], size: str, workers: int
                   ) -> list[tuple[str, Callable[[Path], str]]]:
    """The sections ``impactnoise study`` adds after the cases: several forces, with the
    correct physics."""
    return ([("several forces (placement sweep, linear model)", several_forces(size, workers))]
            if "correct" in physics else [])


def several_forces(size: str, workers: int) -> Callable[[Path], str]:
    """The study's section on several forces: the placement sweep with the best pairs and
    triples searched (on a 10 x 10 grid at full size, 5 x 5 at the quick size), into the
    study's ``several-forces`` folder."""
    def write(folder: Path) -> str:
        from .study import sets
        from .sweep.driver import run_sweep

        path = folder / "several-forces.toml"
        grid = [10, 10] if size == "full" else [5, 5]
        path.write_text(SEVERAL_FORCES.format(workers=workers, size=size, grid=grid))
        outcome = run_sweep(path, folder / "several-forces", workers=workers,
                            say=lambda line: print(f"  {line}", flush=True))
        if outcome.failed:
            raise StudyError(f"several forces: {len(outcome.failed)} case(s) failed: "
                             + "; ".join(f"{k}: {v}" for k, v in outcome.failed.items()))
        return sets.section(outcome.rows, folder / "several-forces", folder)

    return write


def _sweep(args: argparse.Namespace) -> int:
    from orchestrator.sweep.driver import run_sweep

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers = {args.workers} must be >= 1")
    try:
        outcome = run_sweep(args.sweep, args.output, args.scheduler, args.workers,
                            lambda line: print(line, flush=True))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; every finished case is kept: run the same command "
              f"to resume", file=sys.stderr)
        return 130
    print(f"{'table':<18}{outcome.table}")
    if outcome.failed:
        print(f"{PROG}: error: {len(outcome.failed)} case(s) failed: " + "; ".join(
            f"{case}: {error}" for case, error in outcome.failed.items()), file=sys.stderr)
        return 2
    return 0


def _export_ssp(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    step = scenario.run["fine_step"] if args.fixed_step is FINE_STEP else args.fixed_step
    longest = float(scenario.parameters["contact"]["max_contact_step"])
    if step is not None and step > longest * (1.0 + 1e-9):
        raise ValueError(f"--fixed-step {step!r} s must be at most [contact] max_contact_step "
                         f"= {longest!r} s: the contact refuses longer steps in contact")
    if scenario.run["fmi_version"] != 2:  # its connectors name FMI 2.0's scalars
        raise ValueError(f"{args.scenario}: [run] fmi_version = {scenario.run['fmi_version']}"
                         f": export-ssp writes the system of the FMI 2.0 FMUs only (set "
                         f"fmi_version = 2, or leave it out)")
    with writing_file(args.output, args.overwrite) as partial:
        write_ssp(impact_system(scenario, base_step=step), partial)
    print(args.output)
    return 0


def _validate(args: argparse.Namespace) -> int:
    paths = args.fmus or [path for version in _versions(args)
                          for path in ensure_fmus(fmi_version=version).values()]
    failed = False
    for path in paths:
        if not path.is_file():
            raise FileNotFoundError(f"no such FMU: {path}")
        problems = validate_fmu(str(path))
        failed = failed or bool(problems)
        print(f"{path}: " + ("OK" if not problems else f"{len(problems)} problem(s)"))
        for problem in problems:
            print(f"  {problem}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
