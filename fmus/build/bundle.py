"""Give a built pythonfmu FMU's Python code a package name of its own, bundled as one zip.

pythonfmu puts the resources folder on the importer's ``sys.path`` and imports the
slave module by name, so two FMUs that carry a package of the same name share one
copy in an importer's interpreter (docs/fmus/README.md, "Bundled code").
"""

from __future__ import annotations

import ast
import hashlib
import io
import os
import py_compile
import re
import shutil
import tempfile
import zipfile
from pathlib import Path

_IMPORT = re.compile(r"^(\s*)(from|import)\s+(fmus|pythonfmu3|pythonfmu|orchestrator)\b",
                     re.MULTILINE)


def self_contain(fmu: Path, model: str) -> str:
    """Rewrite the Python code in ``fmu`` under names nothing else can clash with, its
    package bundled with its bytecode; return the new package name.

    pythonfmu puts the resources folder on the importer's ``sys.path`` and imports the
    slave module by name, so two FMUs that carry a package of the same name (or a host
    that imported its own pythonfmu) share one copy, which may be another version or
    gone with the FMU that was freed first. Here the project's package and pythonfmu's
    (or pythonfmu3's) Python layer move into ``impactnoise_<model>_<digest>`` (digest: of
    the code itself), the slave module is renamed the same way, and every import of
    ``fmus``, ``pythonfmu`` or ``pythonfmu3`` in the FMU points there. The package travels
    as one zip in resources (``bundle``), which the slave module puts on ``sys.path``.
    """
    with zipfile.ZipFile(fmu) as src:
        entries = [(info, src.read(info)) for info in src.infolist()]
    module = next(data for info, data in entries
                  if info.filename == "resources/slavemodule.txt").decode().strip()
    digest = hashlib.sha256()
    for info, data in sorted(entries, key=lambda entry: entry[0].filename):
        if info.filename.startswith("resources/") and info.filename.endswith(".py"):
            digest.update(info.filename.encode() + b"\0" + data)
    package = f"impactnoise_{model.lower()}_{digest.hexdigest()[:12]}"
    slave_module = f"resources/{module}_{digest.hexdigest()[:12]}.py"

    def rewrite(data: bytes) -> bytes:
        text = _IMPORT.sub(lambda m: f"{m[1]}{m[2]} {package}"
                           + ("" if m[3] == "fmus" else f".{m[3]}"), data.decode())
        return text.encode()

    moves = {f"resources/{module}.py": slave_module,
             "resources/fmus/": f"resources/{package}/",
             "resources/pythonfmu/": f"resources/{package}/pythonfmu/",
             "resources/pythonfmu3/": f"resources/{package}/pythonfmu3/"}
    bundled: dict[str, tuple[zipfile.ZipInfo, bytes]] = {}  # name in the bundle: entry
    fd, temporary = tempfile.mkstemp(suffix=".fmu", dir=fmu.parent)
    os.close(fd)
    with zipfile.ZipFile(temporary, "w", zipfile.ZIP_DEFLATED) as dst:
        for info, data in entries:
            name = info.filename
            for old, new in moves.items():
                if name == old or (old.endswith("/") and name.startswith(old)):
                    name = new + name[len(old):]
                    break
            if name == "resources/slavemodule.txt":
                data = f"{module}_{digest.hexdigest()[:12]}".encode()
            elif name.endswith(".py"):
                data = rewrite(data)
            if name == slave_module:
                data = _on_path(data, package)
            moved = zipfile.ZipInfo(name, date_time=info.date_time)
            moved.external_attr, moved.compress_type = info.external_attr, zipfile.ZIP_DEFLATED
            if name.startswith(f"resources/{package}/"):
                bundled[name.removeprefix("resources/")] = moved, data
            else:
                dst.writestr(moved, data)
        dst.writestr(zipfile.ZipInfo(f"resources/{package}.zip",
                                     date_time=entries[0][0].date_time),
                     bundle(bundled), zipfile.ZIP_STORED)  # compressed inside
    shutil.copymode(fmu, temporary)  # the built FMU's mode (0644 under umask 022), not 0600
    os.replace(temporary, fmu)
    return package


def _on_path(source: bytes, package: str) -> bytes:
    """The slave module ``source`` with the package's bundle put on ``sys.path`` before
    its first statement after the docstring and ``__future__`` imports."""
    text = source.decode()
    body = ast.parse(text).body
    first = next(node for node in body if not (
        isinstance(node, ast.ImportFrom) and node.module == "__future__"
        or isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
        and node is body[0]))
    start = min([first.lineno, *(d.lineno for d in getattr(first, "decorator_list", []))])
    lines = text.splitlines(keepends=True)
    path = ("import os as _os, sys as _sys  # the package's bundle: fmus.build.bundle\n"
            f"_sys.path.insert(0, _os.path.join(_os.path.dirname(__file__), \"{package}.zip\"))\n"
            "del _os, _sys\n")
    return "".join(lines[:start - 1] + [path] + lines[start - 1:]).encode()


def bundle(files: dict[str, tuple[zipfile.ZipInfo, bytes]]) -> bytes:
    """A zip of ``files`` (name: entry and content) that Python imports from, each module
    beside its bytecode (unchecked: the bundle is never edited), so that a process loading
    the FMU reads the compiled code instead of compiling it. A Python of another version
    finds bytecode of another magic number and compiles the source instead."""
    buffer = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="impactnoise_bundle_") as folder, \
            zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:

        def add(name: str, info: zipfile.ZipInfo, data: bytes) -> None:
            entry = zipfile.ZipInfo(name, date_time=info.date_time)
            entry.external_attr = info.external_attr
            archive.writestr(entry, data, zipfile.ZIP_DEFLATED)

        for name, (info, data) in sorted(files.items()):
            add(name, info, data)
            if name.endswith(".py"):
                source = Path(folder) / name
                source.parent.mkdir(parents=True, exist_ok=True)
                source.write_bytes(data)
                compiled = py_compile.compile(
                    str(source), cfile=str(source) + "c", dfile=name, doraise=True,
                    optimize=0,  # zipimport ignores optimisation levels: asserts kept
                    invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
                assert compiled is not None, "doraise: a failure raises instead"
                add(name + "c", info, Path(compiled).read_bytes())
    return buffer.getvalue()


def source_digest(fmu: str | Path) -> str:
    """The digest of the Python code a built FMU carries (12 hex digits): the one
    ``self_contain`` names its package after, equal for FMUs built from the same code."""
    with zipfile.ZipFile(fmu) as archive:
        module = archive.read("resources/slavemodule.txt").decode().strip()
    return module.rsplit("_", 1)[-1]


