"""The actuator placement map (``impactnoise sweep scenarios/placement_map.toml``: 20 x 20
grid points and the 4 control positions, for 3 impact positions) on a Dask LocalCluster
of 1 and of 2 worker processes, and its search of the best pairs and triples of points,
against one 1 s impact run.

Baseline, in the same run (``baseline.py``): ``impactnoise run
scenarios/impact_position_1.toml`` (the uncontrolled 1 s co-simulation, no figures), wall
and CPU time. Then the whole sweep with 1 worker and with 2 (each from an empty folder:
the shared basis, 24 radiator runs, 3 impact co-simulations and their correlations, then
every case), the wall time to the first finished case (the basis) and of the cases'
stage, and the speed-up (goal: at least 1.8x), with the peak memory (RSS and PSS,
``memory.py``) of the largest worker process and of this process. Then, on 2 workers and
from that basis (read from ``shared/``), the map alone, the map with the pair search and
the map with the pair and triple search (``actuators`` 1, 2 and 3, both efforts): the
pair search's time is the difference of the first two, set beside the whole single map's
(goal: at most 10x). Last, one case (``placement.evaluate``) in this process: its wall
and CPU time as a fraction of the baseline run.

    python benchmarks/bench_placement.py [--size full|quick] [--keep DIR]
"""

from __future__ import annotations

import argparse
import re
import shutil
import tempfile
import time
from pathlib import Path

from baseline import baseline_run, cpu_seconds
from memory import GB, Sampler
from results import add_save_option, saved

from orchestrator.sweep import placement
from orchestrator.sweep.driver import run_sweep

SWEEP = Path(__file__).resolve().parent.parent / "scenarios" / "placement_map.toml"


def sweep(path: Path, folder: Path, workers: int, basis: Path | None = None) -> dict[str, float]:
    """Run the sweep file on ``workers`` (from the ``basis`` file if given): wall and CPU
    time, time to the first case."""
    if basis is not None:
        (folder / "shared").mkdir(parents=True)
        shutil.copy(basis, folder / "shared" / placement.BASIS_FILE)
    first: list[float] = []

    def say(line: str) -> None:
        if not first and re.match(r"\[1/", line):
            first.append(time.perf_counter())

    wall, cpu = time.perf_counter(), cpu_seconds()
    with Sampler() as sampler:
        outcome = run_sweep(path, folder, workers=workers, say=say)
    end = time.perf_counter()
    if outcome.failed:
        raise SystemExit(f"{len(outcome.failed)} cases failed: {outcome.failed}")
    main = sampler.main.pid
    children = [peaks for pid, peaks in sampler.per_process.items() if pid != main]
    worker_rss = max((peaks["rss"][0] for peaks in children), default=0)
    worker_pss = max((peaks["pss"][0] for peaks in children), default=0)
    assert sampler.peak_pss is not None and sampler.peak_rss is not None
    return {"wall": end - wall, "cpu": cpu_seconds() - cpu, "basis": first[0] - wall,
            "cases": end - first[0], "count": len(outcome.rows),
            "worker_rss": worker_rss / GB, "worker_pss": worker_pss / GB,
            "main_pss": sampler.per_process[main]["pss"][0] / GB,
            "sum_pss": sampler.peak_pss.pss / GB, "sum_rss": sampler.peak_rss.rss / GB}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=("full", "quick"), default="full",
                        help="the map at the study's full or reduced size")
    parser.add_argument("--keep", type=Path, metavar="DIR",
                        help="copy the sweep with the pair and triple search to DIR")
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark(args)


def benchmark(args: argparse.Namespace) -> None:
    """The baseline, the sweep on 1 and 2 workers, one case in process, printed."""
    base_wall, base_cpu = baseline_run()
    with tempfile.TemporaryDirectory(prefix="bench_placement_") as tmp:
        path = Path(tmp) / "placement.toml"
        text = SWEEP.read_text().replace('size = "full"', f'size = "{args.size}"')
        path.write_text(text.replace("actuators = 3", "actuators = 1"))  # the map alone
        runs = {}
        for workers in (1, 2):
            runs[workers] = figures = sweep(path, Path(tmp) / f"workers-{workers}", workers)
            print(f"sweep, {workers} worker(s): {figures['count']} cases   wall "
                  f"{figures['wall']:7.1f} s (basis {figures['basis']:6.1f} s, cases "
                  f"{figures['cases']:6.1f} s)   cpu of this process and finished children "
                  f"{figures['cpu']:7.1f} s   = {figures['wall'] / base_wall:6.1f} baseline runs")
            print(f"  memory: largest worker peak RSS {figures['worker_rss']:.2f} GB, PSS "
                  f"{figures['worker_pss']:.2f} GB (goal: at most 1 GB); this process PSS "
                  f"{figures['main_pss']:.2f} GB; peak sum over the processes RSS "
                  f"{figures['sum_rss']:.2f} GB, PSS {figures['sum_pss']:.2f} GB")
        print(f"speed-up, 2 workers over 1: whole sweep {runs[1]['wall'] / runs[2]['wall']:.2f}x, "
              f"basis {runs[1]['basis'] / runs[2]['basis']:.2f}x, cases "
              f"{runs[1]['cases'] / runs[2]['cases']:.2f}x (goal: at least 1.8x)")
        saved_basis = Path(tmp) / "workers-1" / "shared" / placement.BASIS_FILE
        searched = {}
        for count in (1, 2, 3):
            file = Path(tmp) / f"actuators-{count}.toml"
            file.write_text(text.replace("actuators = 3", f"actuators = {count}"))
            searched[count] = figures = sweep(file, Path(tmp) / f"actuators-{count}", 2,
                                              saved_basis)
            print(f"from the basis, 2 workers, best sets of up to {count} point(s): "
                  f"{figures['count']} cases   wall {figures['wall']:7.1f} s   cpu "
                  f"{figures['cpu']:7.1f} s   = {figures['wall'] / base_wall:6.1f} baseline "
                  f"runs; largest worker peak RSS {figures['worker_rss']:.2f} GB, PSS "
                  f"{figures['worker_pss']:.2f} GB")
            if count > 1:  # printed as soon as measured: the triple run is the longest
                added = figures["wall"] - searched[count - 1]["wall"]
                print(f"{'pair' if count == 2 else 'triple'} search (both efforts, 3 "
                      f"impacts): {added:.1f} s on 2 workers = {added / runs[2]['wall']:.2f}x "
                      f"the whole single map on 2 workers ({runs[2]['wall']:.1f} s)"
                      + (" (goal: at most 10x)" if count == 2 else ""), flush=True)
        if args.keep:
            shutil.copytree(Path(tmp) / "actuators-3", args.keep)
        basis = placement.Basis.load(saved_basis)
        cases = [{"impact": impact, "x_m": 0.05 + 0.035 * n, "y_m": 0.6 - 0.025 * n}
                 for impact in basis.impacts for n in range(7)]
        wall, cpu = time.perf_counter(), time.process_time()
        for case in cases:
            placement.evaluate(basis, case)
        one_wall = (time.perf_counter() - wall) / len(cases)
        one_cpu = (time.process_time() - cpu) / len(cases)
    print(f"one case (in process, mean of {len(cases)}): wall {one_wall * 1e3:7.1f} ms   cpu "
          f"{one_cpu * 1e3:7.1f} ms   = {one_wall / base_wall:.4f} of a baseline run (cpu "
          f"{one_cpu / base_cpu:.4f})")


if __name__ == "__main__":
    main()
