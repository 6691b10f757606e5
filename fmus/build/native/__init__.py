"""C sources of native FMU binaries (see fmus.build.shim)."""
