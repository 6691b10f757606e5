"""The sphere's acceleration noise at the thesis's three impact positions: its energy,
its share of the total, and what the SphereRadiator FMU costs a run.

Run: python benchmarks/bench_acceleration_noise.py [--stop 1.0]. Each of
scenarios/impact_position_{1,2,3}.toml is run twice, as given (the baseline) and with
an empty [sphere_radiator] table; printed: the plate's radiated energy (both runs:
equal, the option feeds nothing back), the acceleration noise's energy and its share
of the two added, and the wall and CPU times of the two runs and their ratio (after a
short warm-up run, so that start-up counts in neither). The sphere reaches the plate
at about 0.101 s and leaves it 0.46 ms later: a shorter --stop has no acceleration
noise, its share printed as "-".
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from results import add_save_option, saved  # noqa: E402

from orchestrator.impact.run import run_scenario  # noqa: E402
from orchestrator.impact.scenario import scenario_from_dict  # noqa: E402


def timed(tables: dict) -> tuple[dict, float, float]:
    """The summary of a run of ``tables``, its wall and CPU time (s)."""
    scenario = scenario_from_dict(tables)
    wall, cpu = time.perf_counter(), time.process_time()
    summary = run_scenario(scenario).summary
    return summary, time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=1.0,
                        help="stop time [s] (default 1; the contact ends at about 0.1015 s)")
    args = add_save_option(parser).parse_args()
    with saved(__file__, save=not args.no_save):
        benchmark(args.stop)


def benchmark(stop: float) -> None:
    """The three positions' runs without and with the FMU, printed."""
    timed({"run": {"stop_time": 0.01, "figures": False}, "sphere_radiator": {}})  # start-up
    print(f"{'position':<10}{'plate J':>12}{'plate J (on)':>14}{'accel. J':>12}"
          f"{'share':>12}{'wall s':>9}{'wall on':>9}{'ratio':>7}{'cpu s':>8}{'cpu on':>8}")
    for position in (1, 2, 3):
        tables = tomllib.loads((ROOT / f"scenarios/impact_position_{position}.toml").read_text())
        tables["run"].update(stop_time=stop, figures=False)
        off, wall_off, cpu_off = timed(tables)
        on, wall_on, cpu_on = timed({**tables, "sphere_radiator": {}})
        share = on["acceleration_noise_share"]  # None without an impact
        share_text = f"{share:>12.3e}" if share is not None else f"{'-':>12}"
        print(f"{position:<10}{off['radiated_energy_j']:>12.6g}{on['radiated_energy_j']:>14.6g}"
              f"{on['acceleration_noise_energy_j']:>12.4e}"
              f"{share_text}{wall_off:>9.2f}{wall_on:>9.2f}"
              f"{wall_on / wall_off:>7.2f}{cpu_off:>8.2f}{cpu_on:>8.2f}")


if __name__ == "__main__":
    main()
