"""The on-disk JSON cache: hits, misses, invalidation, damage, and off unless asked."""

import json
import types

import pytest

from dishsurf import cache
from dishsurf.cache import CACHE_ENV, cache_dir, cache_key, cached_json, source_fingerprint


@pytest.fixture
def folder(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(d))
    return d


class Counter:
    """A compute function that counts its calls."""

    def __init__(self, value):
        self.value, self.calls = value, 0

    def __call__(self):
        self.calls += 1
        return self.value


def test_a_miss_computes_and_stores_a_hit_does_not_compute(folder):
    compute = Counter({"a": [1.5, 2.0]})
    assert cached_json("thing", {"n": 1}, compute) == {"a": [1.5, 2.0]}
    assert compute.calls == 1
    (path,) = folder.glob("thing-*.json")
    assert json.loads(path.read_text())["value"] == {"a": [1.5, 2.0]}
    assert cached_json("thing", {"n": 1}, compute) == {"a": [1.5, 2.0]}
    assert compute.calls == 1


def test_other_inputs_or_kind_miss(folder):
    compute = Counter([0.1])
    cached_json("thing", {"n": 1}, compute)
    cached_json("thing", {"n": 2}, compute)
    cached_json("other", {"n": 1}, compute)
    assert compute.calls == 3
    assert len(list(folder.glob("*.json"))) == 3
    # Key order does not matter: the inputs are canonical JSON.
    assert cache_key("k", {"a": 1, "b": 2}) == cache_key("k", {"b": 2, "a": 1})


def test_floats_come_back_exactly(folder):
    values = [0.1, 1 / 3, 2.0**-1074, 1.7976931348623157e308, -0.0]
    cached_json("floats", {}, lambda: values)
    back = cached_json("floats", {}, lambda: None)
    assert [v.hex() for v in back] == [v.hex() for v in values]


@pytest.mark.parametrize(
    "damage",
    [
        lambda p: p.write_text("{not json"),
        lambda p: p.write_text(""),
        lambda p: p.write_bytes(b"\xff\xfe\x00"),
        lambda p: p.write_text(json.dumps({"format": "dishsurf-cache/1", "key": "x", "value": 1})),
        lambda p: p.write_text(json.dumps({"format": "old", "key": "x", "value": 1})),
        lambda p: p.write_text(json.dumps([1, 2])),
    ],
)
def test_a_damaged_or_foreign_file_is_recomputed_and_replaced(folder, damage):
    compute = Counter([42])
    cached_json("thing", {"n": 1}, compute)
    (path,) = folder.glob("thing-*.json")
    damage(path)
    assert cached_json("thing", {"n": 1}, compute) == [42]
    assert compute.calls == 2
    assert cached_json("thing", {"n": 1}, compute) == [42]  # repaired
    assert compute.calls == 2


def test_deleting_the_folder_only_costs_a_recomputation(folder):
    compute = Counter("v")
    cached_json("thing", {}, compute)
    for p in folder.iterdir():
        p.unlink()
    folder.rmdir()
    assert cached_json("thing", {}, compute) == "v"
    assert compute.calls == 2 and folder.is_dir()


@pytest.mark.parametrize("off", ["off", "", "OFF"])
def test_the_cache_can_be_switched_off(tmp_path, monkeypatch, off):
    monkeypatch.setenv(CACHE_ENV, off)
    monkeypatch.chdir(tmp_path)
    compute = Counter(1)
    cached_json("thing", {}, compute)
    cached_json("thing", {}, compute)
    assert compute.calls == 2
    assert cache_dir() is None and not list(tmp_path.iterdir())


def test_an_unwritable_folder_leaves_the_result_uncached(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "cache"))
    compute = Counter([1, 2])
    assert cached_json("thing", {}, compute) == [1, 2]
    assert cached_json("thing", {}, compute) == [1, 2]
    assert compute.calls == 2


def test_without_the_variable_there_is_no_disk_cache(monkeypatch, tmp_path):
    # Nothing is written to the user's home unless asked (issue 10, item 4).
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.chdir(tmp_path)
    compute = Counter([3])
    assert cache_dir() is None
    assert cached_json("thing", {}, compute) == [3]
    assert cached_json("thing", {}, compute) == [3]
    assert compute.calls == 2 and not list(tmp_path.iterdir())


def test_an_explicit_folder_needs_no_variable(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    compute = Counter({"x": 1})
    cached_json("thing", {}, compute, folder=tmp_path / "c")
    assert cached_json("thing", {}, compute, folder=tmp_path / "c") == {"x": 1}
    assert compute.calls == 1 and cache_dir(tmp_path / "c") == tmp_path / "c"


def test_io_cache_re_exports_the_same_functions():
    from dishsurf.io import cache as io_cache

    assert all(getattr(io_cache, name) is getattr(cache, name) for name in io_cache.__all__)


def test_source_fingerprint_changes_with_the_source(tmp_path):
    path = tmp_path / "mod.py"
    path.write_text("X = 1\n")
    module = types.SimpleNamespace(__file__=str(path))
    before = source_fingerprint(module)
    assert source_fingerprint(module) == before
    path.write_text("X = 2\n")
    assert source_fingerprint(module) != before
