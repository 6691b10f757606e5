"""Run a system in libcosim (libcosimpy, the C++ Open Simulation Platform master).

Used to check that our SSP travels and that our fixed-step master agrees with an
independent one. Values are read from libcosim's time-series observer at full
double precision (its CSV writer keeps six digits).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import ModelError
from .ssp import split_name


def run_in_libcosim(ssp: str | Path, stop_time: float, base_step: float,
                    variables: Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Simulate the .ssp (whose base step is ``base_step`` s) to ``stop_time`` (s).

    ``variables`` are 'component.variable'. Returns name -> (time in s, values) at
    every libcosim step (libcosim does not sample the final instant).
    """
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    execution = CosimExecution.from_ssp_file(str(ssp))
    steps = int(round(stop_time / base_step)) + 1
    series = CosimObserver.create_time_series(buffer_size=steps)  # keep every sample
    execution.add_observer(series)
    handles = []
    for qualified in variables:
        component, variable = split_name(qualified)
        index = execution.slave_index_from_instance_name(component)
        found = {v.name.decode(): v for v in execution.slave_variables(index)}
        if variable not in found:
            raise ModelError(f"libcosim: component {component!r} has no variable {variable!r}")
        if found[variable].type != CosimVariableType.REAL.value:  # libcosim would abort
            raise ModelError(f"libcosim: {qualified} is not a Real; its time-series observer "
                             f"records Real variables only")
        series.start_time_series(index, found[variable].reference, CosimVariableType.REAL)
        handles.append((qualified, index, found[variable].reference))
    if not execution.simulate_until(int(round(stop_time * 1e9))):
        raise RuntimeError(f"libcosim failed to simulate {ssp} to {stop_time} s")
    out = {}
    for qualified, index, ref in handles:
        t_ns, _, values = series.time_series_real_samples(index, ref, 0, steps)
        out[qualified] = (np.asarray(t_ns, dtype=float) * 1e-9, np.asarray(values, dtype=float))
    return out

