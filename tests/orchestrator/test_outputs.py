"""Result folders: written whole or not at all, one writer at a time, errors in one line."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from orchestrator.cosim.outputs import INCOMPLETE, OutputError, writing, writing_file


def listing(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*")
            if p.is_file()}


def test_a_result_appears_only_when_complete(tmp_path):
    target = tmp_path / "run"
    with writing(target) as partial:
        (partial / "a.csv").write_text("1\n")
        assert not target.exists()
    assert listing(target) == {"a.csv": b"1\n"}
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == ["run"]


def test_an_existing_result_is_refused_and_kept(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.csv").write_text("old\n")
    with pytest.raises(OutputError, match="already holds a result.*--overwrite"):
        with writing(target):
            pass
    assert listing(target) == {"old.csv": b"old\n"}


def test_overwrite_replaces_only_once_the_new_result_is_complete(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.png").write_text("old\n")
    with writing(target, overwrite=True) as partial:
        (partial / "new.csv").write_text("new\n")
        assert listing(target) == {"old.png": b"old\n"}
    assert listing(target) == {"new.csv": b"new\n"}  # no stale figure left beside it


@pytest.mark.parametrize("fault", [KeyboardInterrupt, RuntimeError])
def test_an_interrupted_result_is_kept_apart_and_the_old_one_stays(tmp_path, fault):
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.csv").write_text("old\n")
    with pytest.raises(fault):
        with writing(target, overwrite=True) as partial:
            (partial / "half.csv").write_text("1\n")
            raise fault("stop")
    assert listing(target) == {"old.csv": b"old\n"}
    kept = listing(tmp_path / "run.incomplete")
    assert kept["half.csv"] == b"1\n"
    assert (b"interrupted" if fault is KeyboardInterrupt else b"stop") in kept[INCOMPLETE]


def test_paths_a_result_records_name_the_final_folder(tmp_path):
    target = tmp_path / "study"
    with writing(target) as partial:
        (partial / "scenario.toml").write_text(f'record_file = "{partial}/record.npy"\n')
    assert (target / "scenario.toml").read_text() == f'record_file = "{target}/record.npy"\n'


def test_a_file_in_the_way_is_named(tmp_path):
    (tmp_path / "run").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        with writing(tmp_path / "run"):
            pass
    with pytest.raises(OutputError, match="a file is in the way"):
        with writing(tmp_path / "run" / "inner"):
            pass


def test_a_second_writer_is_refused_with_the_holder_named(tmp_path):
    target = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from orchestrator.cosim.outputs import writing
        with writing({str(target)!r}) as partial:
            print("holding", flush=True)
            time.sleep(30)
        """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(OutputError, match=rf"another process \(pid {holder.pid}\)"):
            with writing(target):
                pass
    finally:
        holder.kill()
        holder.wait()
    with writing(target) as partial:  # the lock dies with its holder
        (partial / "a").write_text("a")
    assert listing(target) == {"a": b"a"}


def test_a_killed_writer_leaves_the_old_result(tmp_path):
    target = tmp_path / "run"
    target.mkdir()
    (target / "old.csv").write_text("old\n")
    writer = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from orchestrator.cosim.outputs import writing
        with writing({str(target)!r}, overwrite=True) as partial:
            (partial / "half.csv").write_text("1\\n")
            print("writing", flush=True)
            time.sleep(30)
        """)], stdout=subprocess.PIPE, text=True)
    assert writer.stdout.readline().strip() == "writing"
    writer.kill()
    writer.wait()
    assert listing(target) == {"old.csv": b"old\n"}


def test_a_full_disk_is_one_line_and_leaves_nothing_in_place(tmp_path):
    """RLIMIT_FSIZE makes every write past 1 kB fail as a full disk would (EFBIG)."""
    target = tmp_path / "run"
    script = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))
        from orchestrator.cosim.outputs import OutputError, writing
        try:
            with writing({str(target)!r}) as partial:
                with open(partial / "big.bin", "wb") as f:
                    f.write(b"x" * 4096)
        except OutputError as error:
            print(error)
            sys.exit(2)
        """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert len(done.stdout.strip().splitlines()) == 1
    assert "too large" in done.stdout and str(target) in done.stdout
    assert not target.exists()


def test_a_read_only_file_system_is_one_line(tmp_path, monkeypatch):
    def read_only(self, *args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))

    monkeypatch.setattr("pathlib.Path.mkdir", read_only)
    with pytest.raises(OutputError, match="read-only"):
        with writing(tmp_path / "new" / "run"):
            pass


def write_file(path, data: bytes, overwrite: bool = False) -> None:
    with writing_file(path, overwrite) as partial:
        partial.write_bytes(data)


def test_a_file_is_written_whole_and_not_over_another(tmp_path):
    path = tmp_path / "system.ssp"
    write_file(path, b"one")
    with pytest.raises(OutputError, match="exists; give --overwrite"):
        write_file(path, b"two")
    write_file(path, b"two", overwrite=True)
    assert path.read_bytes() == b"two"
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == ["system.ssp"]
    with pytest.raises(OutputError, match="is a folder"):
        write_file(tmp_path, b"x")


def test_a_linked_folder_has_its_target_replaced(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (real / "old.csv").write_text("old\n")
    (tmp_path / "link").symlink_to(real)
    with writing(tmp_path / "link", overwrite=True) as partial:
        (partial / "new.csv").write_text("new\n")
    assert (tmp_path / "link").is_symlink()
    assert listing(real) == {"new.csv": b"new\n"}


def test_a_killed_writers_leftover_is_kept_as_incomplete(tmp_path):
    target = tmp_path / "run"
    left = tmp_path / ".run.partial-999999"
    left.mkdir()
    (left / "half.csv").write_text("1\n")
    with writing(target) as partial:
        (partial / "a.csv").write_text("a\n")
    kept = listing(tmp_path / "run.incomplete")
    assert kept["half.csv"] == b"1\n" and b"killed" in kept[INCOMPLETE]
    assert not left.exists()


def test_an_interrupt_while_the_result_is_put_in_place_waits(tmp_path, monkeypatch):
    """SIGINT is held while the old result is swapped and deleted: the folder then holds
    the new result whole, and the interrupt comes after."""
    import signal

    target = tmp_path / "run"
    target.mkdir()
    (target / "old.csv").write_text("old\n")
    original = shutil.rmtree

    def interrupted(path, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return original(path, *args, **kwargs)

    # Python's own SIGINT handler, as in a fresh process, whatever an earlier test left
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with writing(target, overwrite=True) as partial:
                (partial / "new.csv").write_text("new\n")
                monkeypatch.setattr(shutil, "rmtree", interrupted)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert listing(target) == {"new.csv": b"new\n"}
