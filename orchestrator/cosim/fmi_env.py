"""The environment a C or C++ FMI importer needs to run the project's FMUs.

The FMUs are pythonfmu units: their binary runs the Python code they carry inside the
importing process. A Python importer (FMPy, libcosimpy) already holds an interpreter;
a C or C++ one (libcosim, OMSimulator, the FMI compliance checker, Dymola) must preload
the Python library, and the interpreter then needs to find its standard library
(PYTHONHOME: the base installation, also inside a venv, where ``sys.prefix`` is the
venv) and numpy and scipy (PYTHONPATH: this interpreter's site-packages).
"""

from __future__ import annotations

import os
import shlex
import site
import sys
import sysconfig
from pathlib import Path


def fmi_environment() -> dict[str, str]:
    """LD_PRELOAD, PYTHONHOME and PYTHONPATH for this interpreter, venv or not."""
    library = sysconfig.get_config_var("LDLIBRARY") or ""
    path = Path(sysconfig.get_config_var("LIBDIR") or "") / library
    if ".so" not in library or not path.is_file():
        raise ValueError(f"this Python ({sys.executable}) has no shared library (found "
                         f"{library or 'none'}): C importers cannot run the FMUs with it; "
                         f"use a Python built with --enable-shared")
    home = sys.base_prefix if sys.base_prefix == sys.base_exec_prefix \
        else f"{sys.base_prefix}{os.pathsep}{sys.base_exec_prefix}"
    packages = [p for p in site.getsitepackages() if Path(p).is_dir()]
    return {"LD_PRELOAD": str(path), "PYTHONHOME": home,
            "PYTHONPATH": os.pathsep.join(packages)}


def shell_lines(environment: dict[str, str]) -> str:
    """``export NAME=value`` lines for a POSIX shell (``eval "$(impactnoise fmi-env)"``)."""
    return "".join(f"export {name}={shlex.quote(value)}\n"
                   for name, value in environment.items())
