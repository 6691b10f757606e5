"""The radiation kernel's on-disk cache: what it returns is what a fresh build gives, to
the bit; a corrupt or foreign file is rebuilt, not used; no cache folder, no cache."""

import math

import numpy as np
import pytest

from fmus.physics import cache
from fmus.physics.materials import Plate
from fmus.physics.plate import plate_modes
from fmus.physics.radiation import Radiator
from fmus.physics.receivers import hemisphere

MODES = plate_modes(Plate(), 2 * math.pi * 2500.0)
RECEIVERS = hemisphere(16)


def entries(folder):
    return sorted(folder.glob("radiation-kernel-*.npz"))


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("IMPACTNOISE_CACHE_DIR", str(tmp_path))
    return tmp_path


def fresh_kernel(monkeypatch):
    monkeypatch.setenv("IMPACTNOISE_CACHE_DIR", "")  # off: built here
    radiator = Radiator(MODES, RECEIVERS)
    return radiator._delay, radiator._kernel


def test_a_cached_kernel_is_the_fresh_one_bit_for_bit(folder, monkeypatch):
    first = Radiator(MODES, RECEIVERS)  # builds and stores
    assert len(entries(folder)) == 1
    second = Radiator(MODES, RECEIVERS)  # reads
    delay, kernel = fresh_kernel(monkeypatch)
    for radiator in (first, second):
        assert radiator._delay == delay
        assert radiator._kernel.dtype == kernel.dtype
        assert np.array_equal(radiator._kernel, kernel)


def test_other_inputs_make_another_entry(folder):
    Radiator(MODES, RECEIVERS)
    Radiator(MODES, RECEIVERS, sample_period=1e-4)
    Radiator(MODES, hemisphere(16, radius=12.0))
    assert len(entries(folder)) == 3


@pytest.mark.parametrize("damage", ["truncate", "garbage", "foreign key"])
def test_a_corrupt_or_foreign_file_is_rebuilt_not_used(folder, monkeypatch, damage):
    Radiator(MODES, RECEIVERS)
    (path,) = entries(folder)
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:1000])
    elif damage == "garbage":
        path.write_bytes(b"not a cache file")
    else:  # a whole file, for other inputs: a wrong kernel under this name
        np.savez(path, key=np.array("0" * 64), delay=np.array(3),
                 kernel=np.ones((MODES.count, 16, 5), dtype=complex))
    rebuilt = Radiator(MODES, RECEIVERS)
    delay, kernel = fresh_kernel(monkeypatch)
    assert rebuilt._delay == delay and np.array_equal(rebuilt._kernel, kernel)
    monkeypatch.setenv("IMPACTNOISE_CACHE_DIR", str(folder))
    with np.load(path) as stored:  # replaced by a whole, right file
        assert np.array_equal(stored["kernel"], kernel)


def test_an_unwritable_cache_costs_only_the_build(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache folder would be")
    monkeypatch.setenv("IMPACTNOISE_CACHE_DIR", str(blocked / "cache"))
    radiator = Radiator(MODES, RECEIVERS)
    delay, kernel = fresh_kernel(monkeypatch)
    assert np.array_equal(radiator._kernel, kernel)
    assert cache.cache_dir() is None  # after fresh_kernel: the variable is empty, off
