"""C sources of native FMU binaries (see fmus.shim)."""
