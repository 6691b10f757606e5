"""Install the fmi2Error shim (fmus/build/native/fmi2_error_shim.c) into pythonfmu FMUs.

pythonfmu's export library reports every Python exception as fmi2Fatal.  The shim takes
the place of that library, forwards every FMI 2.0 call to it and turns fmi2Fatal into
fmi2Error (return values, log messages and stepFinished), and makes sure error messages
reach the importer's logger even with debug logging off.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

SHIM_SOURCE = Path(__file__).resolve().parent / "native" / "fmi2_error_shim.c"
INNER_LIBRARY_NAME = "pythonfmu-export.so"  # must match INNER_LIBRARY_NAME in the C source
FLAG_FILE_NAME = "resources/fmi2_error_shim_flag.txt"  # must match FLAG_FILE_NAME there
PLATFORM = "linux64"
CFLAGS = ("-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-pthread")
LDLIBS = ("-ldl",)


def compile_shim(work_dir: Path) -> Path:
    """Compile the shim into ``work_dir`` unless an up-to-date build is there; return it.

    The compiler is ``$CC`` (may contain arguments, e.g. ``ccache gcc``) or ``cc``.
    """
    work_dir.mkdir(parents=True, exist_ok=True)
    library = work_dir / "fmi2_error_shim.so"
    if library.exists() and library.stat().st_mtime >= SHIM_SOURCE.stat().st_mtime:
        return library
    compiler = shlex.split(os.environ.get("CC", "cc")) or ["cc"]
    if shutil.which(compiler[0]) is None:
        raise RuntimeError(
            f"C compiler {compiler[0]!r} not found (set $CC to a C compiler to build the shim)"
        )
    fd, tmp_name = tempfile.mkstemp(suffix=".so", dir=work_dir)
    os.close(fd)
    command = [*compiler, *CFLAGS, "-o", tmp_name, str(SHIM_SOURCE), *LDLIBS]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        Path(tmp_name).unlink(missing_ok=True)
        raise RuntimeError(
            f"compiling the FMI error shim failed: {shlex.join(command)}\n{result.stderr}"
        )
    os.replace(tmp_name, library)  # atomic: concurrent builds never see a partial file
    return library


def _model_identifier(fmu: zipfile.ZipFile) -> str:
    root = ET.fromstring(fmu.read("modelDescription.xml"))
    cs = root.find("CoSimulation")
    if root.get("fmiVersion") != "2.0" or cs is None or not cs.get("modelIdentifier"):
        raise ValueError("not an FMI 2.0 Co-Simulation FMU")
    return cs.get("modelIdentifier", "")


def install_error_shim(fmu_path: Path, work_dir: Path, failure_flag: int | None = None) -> None:
    """Put the error shim in front of pythonfmu's binary in ``fmu_path`` (rewritten in place).

    ``failure_flag`` is the value reference of a Boolean the slave latches on failure
    instead of raising (its failed do_step answering False, so fmi2Discard); after
    fmi2ExitInitializationMode and after an fmi2DoStep that answered fmi2Discard the shim
    reads it and answers fmi2Error when it is set.

    ``binaries/linux64/<modelIdentifier>.so`` is stored as
    ``binaries/linux64/pythonfmu-export.so`` and the shim compiled in ``work_dir`` takes its
    place; every other entry is copied unchanged.  Only linux64 is handled.  With a
    ``failure_flag`` the binaries of other platforms are left out: pythonfmu's own would
    report a latched failure as success.  Installing twice only refreshes the shim.
    """
    shim = compile_shim(work_dir).read_bytes()
    with zipfile.ZipFile(fmu_path) as src:
        identifier = _model_identifier(src)
        outer_name = f"binaries/{PLATFORM}/{identifier}.so"
        inner_name = f"binaries/{PLATFORM}/{INNER_LIBRARY_NAME}"
        names = set(src.namelist())
        if outer_name not in names:
            raise ValueError(f"{fmu_path} has no {outer_name}")
        fd, tmp_name = tempfile.mkstemp(suffix=".fmu", dir=fmu_path.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as dst:
                if failure_flag is not None:
                    dst.writestr(FLAG_FILE_NAME, f"{failure_flag}\n")
                for info in src.infolist():
                    if info.filename in (inner_name, FLAG_FILE_NAME):
                        continue  # already shimmed: written again below
                    if (failure_flag is not None and info.filename.startswith("binaries/")
                            and not info.filename.startswith(f"binaries/{PLATFORM}/")):
                        continue
                    data = src.read(info)
                    if info.filename == outer_name:
                        inner = src.read(inner_name) if inner_name in names else data
                        dst.writestr(info, shim)
                        inner_info = zipfile.ZipInfo(inner_name, date_time=info.date_time)
                        inner_info.compress_type = info.compress_type
                        inner_info.external_attr = info.external_attr
                        dst.writestr(inner_info, inner)
                    else:
                        dst.writestr(info, data)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    shutil.copymode(fmu_path, tmp_name)
    os.replace(tmp_name, fmu_path)


# -- FMI 3.0: the exit shim (fmus/build/native/fmi3_exit_shim.c) -------------------------

SHIM3_SOURCE = Path(__file__).resolve().parent / "native" / "fmi3_exit_shim.c"
INNER3_LIBRARY_NAME = "pythonfmu3-export.so"  # must match INNER_LIBRARY_NAME in the C source
PLATFORM3 = "x86_64-linux"
_TYPEDEF = re.compile(r"typedef\s+([\w\s\*]+?)\s*\b(fmi3\w+)TYPE\s*\((.*?)\)\s*;", re.S)
_KINDS = {"fmi3Status": "STATUS", "fmi3Instance": "INSTANCE", "void": "FREE"}


def fmi3_headers() -> Path:
    """The FMI 3.0 headers pythonfmu3 builds its binary against."""
    import pythonfmu3  # only to build

    return Path(pythonfmu3.__file__).parent / "pythonfmu-export" / "src" / "fmi"


def forwarding_calls(header: str) -> str:
    """One FORWARD_<kind>(name, (parameters), (arguments)) line per FMI 3.0 function of
    ``header`` (fmi3FunctionTypes.h), fmi3GetVersion left to the shim itself."""
    text = re.sub(r"/\*.*?\*/", "", header, flags=re.S)
    lines = []
    for returns, name, parameters in _TYPEDEF.findall(text):
        if name == "fmi3GetVersion":
            continue
        kind = "STEP" if name == "fmi3DoStep" else _KINDS[returns.strip()]
        names = [re.sub(r"\[\s*\]", "", p).split()[-1].lstrip("*")
                 for p in parameters.split(",")]
        lines.append(f"FORWARD_{kind}({name}, ({' '.join(parameters.split())}), "
                     f"({', '.join(names)}))")
    return "\n".join(lines) + "\n"


def compile_fmi3_shim(work_dir: Path) -> Path:
    """Compile the FMI 3.0 exit shim into ``work_dir`` unless an up-to-date build is there
    (the compiler as ``compile_shim``'s); return it."""
    work_dir.mkdir(parents=True, exist_ok=True)
    headers = fmi3_headers()
    library = work_dir / "fmi3_exit_shim.so"
    newest = max(SHIM3_SOURCE.stat().st_mtime, Path(__file__).stat().st_mtime,
                 (headers / "fmi3FunctionTypes.h").stat().st_mtime)
    if library.exists() and library.stat().st_mtime >= newest:
        return library
    compiler = shlex.split(os.environ.get("CC", "cc")) or ["cc"]
    if shutil.which(compiler[0]) is None:
        raise RuntimeError(
            f"C compiler {compiler[0]!r} not found (set $CC to a C compiler to build the shim)"
        )
    with tempfile.TemporaryDirectory(dir=work_dir) as temp:
        forward = Path(temp) / "fmi3_forward.inc"
        forward.write_text(forwarding_calls((headers / "fmi3FunctionTypes.h").read_text()))
        built = Path(temp) / "fmi3_exit_shim.so"
        command = [*compiler, *CFLAGS, f"-I{headers}", f"-DFORWARD_INCLUDE=\"{forward}\"",
                   "-o", str(built), str(SHIM3_SOURCE), *LDLIBS]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise RuntimeError(f"compiling the FMI 3.0 exit shim failed: "
                               f"{shlex.join(command)}\n{result.stderr}")
        os.replace(built, library)  # atomic: concurrent builds never see a partial file
    return library


def install_fmi3_shim(fmu_path: Path, work_dir: Path) -> None:
    """Put the FMI 3.0 exit shim in front of pythonfmu3's binary in ``fmu_path`` (rewritten
    in place): ``binaries/x86_64-linux/<modelIdentifier>.so`` is stored as
    ``binaries/x86_64-linux/pythonfmu3-export.so`` and the shim takes its place; the
    binaries of other platforms (without the shim) are left out. Installing twice only
    refreshes the shim."""
    shim = compile_fmi3_shim(work_dir).read_bytes()
    with zipfile.ZipFile(fmu_path) as src:
        root = ET.fromstring(src.read("modelDescription.xml"))
        cs = root.find("CoSimulation")
        if root.get("fmiVersion") != "3.0" or cs is None or not cs.get("modelIdentifier"):
            raise ValueError(f"{fmu_path}: not an FMI 3.0 Co-Simulation FMU")
        outer_name = f"binaries/{PLATFORM3}/{cs.get('modelIdentifier')}.so"
        inner_name = f"binaries/{PLATFORM3}/{INNER3_LIBRARY_NAME}"
        names = set(src.namelist())
        if outer_name not in names:
            raise ValueError(f"{fmu_path} has no {outer_name}")
        fd, tmp_name = tempfile.mkstemp(suffix=".fmu", dir=fmu_path.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as dst:
                for info in src.infolist():
                    if info.filename == inner_name or (
                            info.filename.startswith("binaries/")
                            and not info.filename.startswith(f"binaries/{PLATFORM3}/")):
                        continue
                    data = src.read(info)
                    if info.filename == outer_name:
                        inner = src.read(inner_name) if inner_name in names else data
                        dst.writestr(info, shim)
                        inner_info = zipfile.ZipInfo(inner_name, date_time=info.date_time)
                        inner_info.compress_type = info.compress_type
                        inner_info.external_attr = info.external_attr
                        dst.writestr(inner_info, inner)
                    else:
                        dst.writestr(info, data)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    shutil.copymode(fmu_path, tmp_name)
    os.replace(tmp_name, fmu_path)
