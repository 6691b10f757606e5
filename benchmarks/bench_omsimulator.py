"""Our FMUs in OMSimulator (OpenModelica's FMI and SSP tool, ../shared/tools/omsimulator)
beside our own master, in the same run: wall time to load and run 10 ms of the
AcousticRadiator alone (FMI 2.0 and FMI 3.0, 513 receivers, 0.2 ms steps), and of the
exported impact system (``impactnoise export-ssp --fixed-step 1e-5``: contact, plate,
radiator, 4 receivers, 10 us steps); the agreement of the system's peak contact force and
radiated energy. Each OMSimulator run is a new process (as a user's script); ours is
``impactnoise simulate`` of the same FMU or SSP in a new process.

    python benchmarks/bench_omsimulator.py
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import add_save_option, saved

ROOT = Path(__file__).resolve().parent.parent
OMSIMULATOR = Path(os.environ.get("IMPACTNOISE_OMSIMULATOR",
                                  ROOT.parent / "shared" / "tools" / "omsimulator"))
SYSTEM = """\
[run]
stop_time = 0.01
figures = false
[contact]
drop_height = 1e-4
[radiator]
receiver_count = 4
receiver_radius = 1.0
"""
FMU_SCRIPT = """\
import sys, time
start = time.perf_counter()
from OMSimulator import FMU
model = FMU(sys.argv[1], instanceName="fmu")
model.instantiate()
model.setStopTime(0.01)
model.setStepSize(2e-4)
model.initialize()
loaded = time.perf_counter()
model.simulate()
print("times", loaded - start, time.perf_counter() - loaded, model.getValue("energy"))
model.terminate()
model.delete()
"""
SSP_SCRIPT = """\
import sys, tempfile, time
start = time.perf_counter()
from OMSimulator import SSP
model = SSP(sys.argv[1], temp_dir=tempfile.mkdtemp()).instantiate()
model.setStopTime(0.01)
model.setFixedStepSize(1e-5)
model.initialize()
loaded = time.perf_counter()
model.simulate()
print("times", loaded - start, time.perf_counter() - loaded)
model.terminate()
model.delete()
"""


def environment() -> dict[str, str]:
    """This process's environment after ``impactnoise fmi-env``'s lines."""
    from orchestrator.cli import main

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        main(["fmi-env"])
    shell = subprocess.run(["sh", "-c", f"{buffer.getvalue()}\nenv -0"], capture_output=True,
                           check=True)
    return dict(item.split("=", 1) for item in shell.stdout.decode().split("\0") if "=" in item)


def timed(command: list[str], env: dict[str, str], folder: Path) -> tuple[float, str]:
    """Wall time (s) of a new process, and its output."""
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=folder,
                          timeout=3600)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{shlex.join(command)}: exit {done.returncode}\n{done.stderr[-2000:]}")
    return wall, done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = add_save_option(parser).parse_args()
    if not (OMSIMULATOR / "OMSimulator").is_dir():
        raise SystemExit(f"OMSimulator is not at {OMSIMULATOR} (set $IMPACTNOISE_OMSIMULATOR)")
    with saved(__file__, save=not args.no_save):
        benchmark()


def benchmark() -> None:
    """Each FMU and the system, in OMSimulator and in ``impactnoise simulate``, printed."""
    from fmus.build import ensure_fmu

    env = environment()
    theirs_env = {**env, "PYTHONPATH": str(OMSIMULATOR)}
    ours = [sys.executable, "-m", "orchestrator.cli"]
    with tempfile.TemporaryDirectory(prefix="bench_omsimulator_") as tmp:
        folder = Path(tmp)
        (folder / "fmu.py").write_text(FMU_SCRIPT)
        (folder / "ssp.py").write_text(SSP_SCRIPT)
        for version in (2, 3):
            fmu = ensure_fmu("AcousticRadiator", fmi_version=version)
            wall, out = timed([sys.executable, "fmu.py", str(fmu)], theirs_env, folder)
            load, run, energy = (float(v) for v in out.split("times")[1].split())
            mine, _ = timed([*ours, "simulate", str(fmu), "--stop", "0.01", "--step", "2e-4",
                             "-o", str(folder / f"radiator-{version}")], env, folder)
            print(f"AcousticRadiator, FMI {version}.0, 10 ms: OMSimulator {wall:6.1f} s "
                  f"(load {load:6.1f} s, run {run:5.1f} s); impactnoise simulate {mine:5.1f} s "
                  f"= {wall / mine:5.1f}x")
        scenario = folder / "drop.toml"
        scenario.write_text(SYSTEM)
        ssp = folder / "drop.ssp"
        timed([*ours, "export-ssp", str(scenario), str(ssp), "--fixed-step", "1e-5"], env,
              folder)
        wall, out = timed([sys.executable, "ssp.py", str(ssp)], theirs_env, folder)
        load, run = (float(v) for v in out.split("times")[1].split())
        mine, _ = timed([*ours, "simulate", str(ssp), "--stop", "0.01", "--step", "1e-5",
                         "-o", str(folder / "system")], env, folder)
        print(f"exported system (contact, plate, radiator at 10 us), 10 ms: OMSimulator "
              f"{wall:6.1f} s (load {load:6.1f} s, run {run:6.1f} s); impactnoise simulate "
              f"{mine:5.1f} s = {wall / mine:5.1f}x")
        agreement(folder / "model_res.mat", folder / "system" / "results.csv")


def agreement(theirs_file: Path, ours_file: Path) -> None:
    """The peak contact force and the final radiated energy of both runs, relative."""
    import csv

    import DyMat

    theirs = DyMat.DyMatFile(str(theirs_file))
    prefix = next(n for n in theirs.names() if n.endswith(".contact.contact_force"))[
        :-len("contact.contact_force")]
    with ours_file.open() as file:
        rows = list(csv.DictReader(file))
    force = max(float(row["contact.contact_force"]) for row in rows)
    energy = float(rows[-1]["radiator.energy"])
    their_force = max(theirs.data(prefix + "contact.contact_force"))
    their_energy = theirs.data(prefix + "radiator.energy")[-1]
    print(f"agreement: peak contact force {their_force:.6f} N vs {force:.6f} N (relative "
          f"{abs(their_force / force - 1):.1e}); radiated energy {their_energy:.6e} J vs "
          f"{energy:.6e} J (relative {abs(their_energy / energy - 1):.1e})")


if __name__ == "__main__":
    main()
