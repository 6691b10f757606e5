"""Build tooling for the project's FMUs: specs, pythonfmu builds, bundles, the error shim.

Imported by whoever builds FMUs (the command line, the tests); a process that only
runs FMUs needs none of it.
"""

from .builder import (
    SPECS,
    FmuSpec,
    build_dir,
    build_fmu,
    ensure_fmu,
    ensure_fmus,
    fmu_path,
    is_stale,
)
from .bundle import source_digest
from .shim import install_error_shim, install_fmi3_shim

__all__ = ["SPECS", "FmuSpec", "build_dir", "build_fmu", "ensure_fmu", "ensure_fmus",
           "fmu_path", "install_error_shim", "install_fmi3_shim", "is_stale",
           "source_digest"]
