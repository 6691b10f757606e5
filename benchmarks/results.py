"""The benchmarks' results files: what a benchmark prints, saved with where it ran.

A benchmark runs its work inside ``saved(__file__, save)``: everything it prints still
goes to the terminal, and is also kept; at the end two last lines give the whole run's
wall and CPU time and peak memory, and the lot is written to
``benchmarks/results/<script name>.txt``, headed by the date (UTC), the command line,
the git commit, the machine and the versions of Python, numpy and fmpy. The file is
written whole at the end (to a temporary file in the same folder, then renamed over
the old one), so a run that fails or is interrupted leaves the previous file as it was.

``--no-save`` (``add_save_option``) or the environment variable BENCHMARKS_NO_SAVE=1
runs a benchmark without writing its file.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import os
import platform
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDER = Path(__file__).resolve().parent / "results"
NO_SAVE = "BENCHMARKS_NO_SAVE"  # environment variable: set (not "" or "0") to save nothing


def add_save_option(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--no-save`` to a benchmark's parser (read as ``args.no_save``)."""
    parser.add_argument("--no-save", action="store_true",
                        help=f"do not write benchmarks/results/<script>.txt (also: {NO_SAVE}=1)")
    return parser


class Tee(io.TextIOBase):
    """A text stream that writes to ``stream`` (the terminal) and keeps a copy."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.copy = io.StringIO()

    def write(self, text: str) -> int:
        self.stream.write(text)
        return self.copy.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return self.stream.isatty()

    def fileno(self) -> int:  # what writes to it directly is not kept
        return self.stream.fileno()

    @property
    def encoding(self) -> str:
        return getattr(self.stream, "encoding", "utf-8")


@contextlib.contextmanager
def saved(script: str | Path, save: bool = True) -> Iterator[Tee]:
    """Tee what is printed inside to the terminal and, if the block ends without an
    error, to ``benchmarks/results/<script's name>.txt`` after a header; two last lines
    printed give the block's wall and CPU time and the peak memory of the process and of
    its largest finished child (ru_maxrss)."""
    save = save and os.environ.get(NO_SAVE, "") in ("", "0")
    header = context(script)  # before the work: the commit and tree the run started from
    wall, own, children = time.perf_counter(), cpu(resource.RUSAGE_SELF), cpu(
        resource.RUSAGE_CHILDREN)
    tee = Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        yield tee
        spent_own = cpu(resource.RUSAGE_SELF) - own
        spent_children = cpu(resource.RUSAGE_CHILDREN) - children
        print(f"whole run: wall {time.perf_counter() - wall:.1f} s, cpu "
              f"{spent_own + spent_children:.1f} s (this process {spent_own:.1f} s, finished "
              f"child processes {spent_children:.1f} s)")
        print(f"peak memory: this process {peak_mb(resource.RUSAGE_SELF):.0f} MB, the "
              f"largest finished child process {peak_mb(resource.RUSAGE_CHILDREN):.0f} MB "
              f"(the header's git calls among them)")
    if save:
        path = write(Path(script).stem, header + "\n" + tee.copy.getvalue())
        print(f"results written to {path.relative_to(ROOT)}")


def write(name: str, text: str) -> Path:
    """Write ``text`` to results/<name>.txt whole: a temporary file in the same folder,
    then renamed over the old one."""
    FOLDER.mkdir(exist_ok=True)
    path = FOLDER / f"{name}.txt"
    handle, temporary = tempfile.mkstemp(dir=FOLDER, prefix=f".{name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(text)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(temporary, 0o644)  # mkstemp's 0600 would be kept by the rename
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    return path


def cpu(who: int) -> float:
    """User + system CPU time, s, of this process or of its finished children."""
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def peak_mb(who: int) -> float:
    """Peak resident memory, MB, of this process or of its largest finished child
    (ru_maxrss: kB on Linux, bytes on macOS)."""
    peak = resource.getrusage(who).ru_maxrss
    return peak / (1 << 20) if sys.platform == "darwin" else peak / 1024


def context(script: str | Path) -> str:
    """The results file's header: date, command line, commit, machine, versions."""
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    command = shlex.join(["python", display(sys.argv[0] or str(script)), *sys.argv[1:]])
    lines = [f"# {Path(script).stem}", "",
             f"date:     {now}",
             f"command:  {command}",
             f"commit:   {commit()}",
             f"machine:  {machine()}",
             f"software: {versions()}"]
    return "\n".join(lines) + "\n"


def display(path: str) -> str:
    """``path`` relative to the repository's root where it lies inside it."""
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def commit() -> str:
    """The short commit of HEAD and whether the tree differs from it (the results
    files left out)."""
    def git(*arguments: str) -> str:
        return subprocess.run(["git", *arguments], cwd=ROOT, capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()
    try:
        head = git("rev-parse", "--short", "HEAD")
        changed = git("status", "--porcelain", "--", ".", ":(exclude)benchmarks/results")
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    count = len(changed.splitlines())
    return f"{head}, " + (f"tree modified ({count} paths differ from it)" if count
                          else "tree clean")


def machine() -> str:
    """CPU count (and how many this process may use), CPU model, total memory, OS."""
    count = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else count
    model = "CPU model unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = " ".join(line.split(":", 1)[1].split())
                break
    memory = "memory unknown"
    with contextlib.suppress(OSError, ValueError, AttributeError):
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        memory = f"{total / (1 << 30):.1f} GB memory"
    cpus = f"{count} CPUs" + (f" ({usable} usable)" if usable != count else "")
    return f"{cpus}, {model}, {memory}, {platform.system()} {platform.release()}"


def versions() -> str:
    """Python's, numpy's and fmpy's versions."""
    from importlib import metadata

    found = [f"Python {platform.python_version()}"]
    for package in ("numpy", "fmpy"):
        try:
            found.append(f"{package} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            found.append(f"{package} not installed")
    return ", ".join(found)
