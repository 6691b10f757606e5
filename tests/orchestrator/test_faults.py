"""Faults injected into the commands as a user meets them, each run in a new process: an
earlier result is byte-identical afterwards, and a new one is complete or marked
incomplete beside it, never in its place."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "impact_position_1.toml"
SHORT = """\
[run]
name = "short"
stop_time = {stop}
receivers = [1, 2]
[contact]
drop_height = 0.001
"""


def command(*args: str | Path, **kwargs) -> subprocess.Popen:
    """``impactnoise ARGS`` of this checkout in a new process (stdout and stderr piped)."""
    return subprocess.Popen(
        [sys.executable, "-c", "import sys; from orchestrator.cli import main; "
         "sys.exit(main())", *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, **kwargs)


def finished(*args: str | Path, preexec_fn=None) -> subprocess.CompletedProcess:
    process = command(*args, preexec_fn=preexec_fn)
    out, err = process.communicate(timeout=600)
    return subprocess.CompletedProcess(process.args, process.returncode, out, err)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*")
            if p.is_file()}


def wait_for(condition, process: subprocess.Popen, limit: float = 120.0) -> None:
    start = time.monotonic()
    while not condition():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() - start < limit, "the moment never came"
        time.sleep(0.02)


def partial_of(folder: Path) -> list[Path]:
    return list(folder.parent.glob(f".{folder.name}.partial-*"))


@pytest.fixture(scope="module")
def earlier(tmp_path_factory) -> tuple[Path, Path, dict[str, bytes]]:
    """A scenario of 0.3 s and a complete run of it (the result every fault must spare)."""
    where = tmp_path_factory.mktemp("faults")
    scenario = where / "short.toml"
    scenario.write_text(SHORT.format(stop=0.3))
    folder = where / "result"
    done = finished("run", scenario, "-o", folder, "--quiet")
    assert done.returncode == 0, done.stderr
    return scenario, folder, snapshot(folder)


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


def test_a_run_into_a_folder_with_a_result_is_refused(earlier):
    scenario, folder, before = earlier
    done = finished("run", scenario, "-o", folder, "--quiet")
    assert done.returncode == 2
    assert "already holds a result" in one_line(done.stderr) and str(folder) in done.stderr
    assert snapshot(folder) == before


@pytest.mark.parametrize("moment", ["stepping", "figures"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_a_rerun_stopped_leaves_the_earlier_result(earlier, tmp_path, moment, sig):
    scenario, folder, before = earlier
    longer = tmp_path / "longer.toml"
    longer.write_text(SHORT.format(stop=1.0).replace('"short"', '"longer"'))
    process = command("run", longer, "-o", folder, "--overwrite", "--quiet")
    if moment == "stepping":
        wait_for(lambda: any((p / "contact.csv").exists() for p in partial_of(folder)), process)
        time.sleep(0.3)
    else:
        wait_for(lambda: any((p / "summary.json").exists() for p in partial_of(folder)), process)
    process.send_signal(sig)
    out, err = process.communicate(timeout=120)
    assert snapshot(folder) == before
    if sig == signal.SIGINT:
        assert process.returncode == 130
        assert "interrupted" in one_line(err)
        kept = folder.with_name(folder.name + ".incomplete")
        assert "interrupted" in (kept / "INCOMPLETE.txt").read_text()
    else:
        assert process.returncode == -signal.SIGKILL


def test_two_writers_to_one_folder(tmp_path, earlier):
    scenario = earlier[0]
    folder = tmp_path / "shared"
    first = command("run", scenario, "-o", folder, "--quiet")
    wait_for(lambda: partial_of(folder), first)
    second = finished("run", scenario, "-o", folder, "--quiet")
    assert second.returncode == 2
    assert f"another process (pid {first.pid})" in one_line(second.stderr)
    assert first.wait(timeout=300) == 0
    assert {"contact.csv", "acoustics.csv", "summary.json"} <= set(snapshot(folder))


def test_a_full_disk_leaves_no_half_result(tmp_path, earlier):
    import resource

    def small_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    folder = tmp_path / "full"
    done = finished("run", earlier[0], "-o", folder, "--quiet", preexec_fn=small_files)
    assert done.returncode == 2
    assert "cannot write" in one_line(done.stderr)
    assert not folder.exists()


def test_a_path_in_the_way_is_one_line(tmp_path, earlier):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for target in (blocker, blocker / "inner"):
        done = finished("run", earlier[0], "-o", target, "--quiet")
        assert done.returncode == 2
        assert str(blocker) in one_line(done.stderr)
    done = finished("run", ROOT / "scenarios", "--quiet")
    assert done.returncode == 2 and "scenarios" in one_line(done.stderr)


def test_the_quick_study_has_a_folder_of_its_own():
    from orchestrator.cli import _parser, study_folder

    full = study_folder(_parser().parse_args(["study", "thesis"]))
    quick = study_folder(_parser().parse_args(["study", "thesis", "--quick"]))
    assert full != quick


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_an_interrupted_quick_study_leaves_the_earlier_one(tmp_path, sig):
    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "report.md").write_text("an earlier study\n")
    process = command("study", "thesis", "--quick", "--physics", "correct", "--jobs", "1",
                      "-o", folder, "--overwrite")
    wait_for(lambda: any(p.rglob("*.csv") for p in partial_of(folder)), process, 300)
    process.send_signal(sig)
    out, err = process.communicate(timeout=120)
    assert snapshot(folder) == {"report.md": b"an earlier study\n"}
    if sig == signal.SIGINT:
        assert process.returncode == 130, err
        assert "interrupted" in one_line(err)
        assert (folder.with_name("study.incomplete") / "INCOMPLETE.txt").exists()


def test_a_run_whose_sphere_never_lands_says_so(tmp_path):
    scenario = tmp_path / "air.toml"
    scenario.write_text(SHORT.format(stop=0.002).replace("0.001", "0.05"))
    done = finished("run", scenario, "-o", tmp_path / "out", "--quiet", "--no-figures")
    assert done.returncode == 0, done.stderr
    assert "never touched the plate" in one_line(done.stderr)
    summary = (tmp_path / "out" / "summary.json").read_text()
    assert "never touched the plate" in summary and '"complete": true' in summary


def test_a_rerun_killed_at_any_moment_leaves_a_whole_result(earlier, tmp_path):
    """SIGKILL at moments spread over a whole rerun, its final rename included: the folder
    always holds either the earlier result, byte for byte, or the new one, complete."""
    scenario, original, before = earlier
    folder = tmp_path / "result"
    folder.mkdir()
    for name, data in before.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    start = time.monotonic()
    assert finished("run", scenario, "-o", tmp_path / "timing", "--quiet").returncode == 0
    duration = time.monotonic() - start
    for k in range(8):
        process = command("run", scenario, "-o", folder, "--overwrite", "--quiet")
        time.sleep(duration * (0.5 + 0.6 * k / 7))
        process.kill()
        process.wait()
        now = snapshot(folder)
        if now != before:
            assert set(now) == set(before), sorted(set(now) ^ set(before))
            assert b'"complete": true' in now["summary.json"]
            before = now


@pytest.fixture
def small_disk(tmp_path):
    """mount(options) -> a folder on a tmpfs of its own (root only; skipped elsewhere)."""
    mounted = []

    def mount(options: str) -> Path:
        where = tmp_path / f"disk{len(mounted)}"
        where.mkdir()
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
                              capture_output=True, text=True)
        if done.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
        mounted.append(where)
        return where

    yield mount
    for where in mounted:
        subprocess.run(["umount", str(where)], capture_output=True)


@pytest.mark.parametrize("options, reason", [("ro,size=1m", "read-only"),
                                             ("size=256k", "no space left")])
def test_a_read_only_or_full_disk_is_one_line_and_no_half_result(earlier, small_disk,
                                                                  options, reason):
    disk = small_disk(options)
    done = finished("run", earlier[0], "-o", disk / "out", "--quiet")
    assert done.returncode == 2, done.stderr
    assert reason in one_line(done.stderr)
    assert not (disk / "out").exists()
