"""The few-shot store: order, capacity, persistence, corruption, seeds, concurrency."""

import json
import logging
import multiprocessing as mp
import os

import pytest

from illm_planner.core.errors import ConfigError, StoreError
from illm_planner.guidance.store import SCHEMA_VERSION, FewShotStore, validate_episode


def episode(i, **extra):
    ep = {"start": [i, 0], "goal": [50, 50], "size": 64,
          "horizontal": [[10, 0, 20]], "vertical": [[30, 5, 40]],
          "path": [[i, 0], [25, 25], [50, 50]], "source": "llm",
          "created": "2025-01-01T00:00:00+00:00"}
    ep.update(extra)
    return ep


def starts(episodes):
    return [ep["start"][0] for ep in episodes]


def test_missing_file_is_an_empty_store(tmp_path):
    store = FewShotStore(tmp_path / "fs.json")
    assert store.load() == []
    assert len(store) == 0
    assert not store.path.exists()
    assert store.capacity == 10


def test_append_keeps_order_and_replaces_the_oldest(tmp_path):
    store = FewShotStore(tmp_path / "fs.json", capacity=3)
    for i in range(5):
        contents = store.append(episode(i))
    assert starts(contents) == [2, 3, 4]
    assert starts(store.load()) == [2, 3, 4]
    assert len(store) == 3


def test_contents_persist_across_instances_and_file_is_the_schema(tmp_path):
    path = tmp_path / "sub" / "fs.json"  # directory made on first append
    FewShotStore(path).append(episode(1, length_ratio=0.05, time_ratio=0.02, memory_ratio=0.08))
    FewShotStore(path).append(episode(2))
    again = FewShotStore(path)
    eps = again.load()
    assert starts(eps) == [1, 2]
    assert eps[0]["length_ratio"] == 0.05
    doc = json.loads(path.read_text())
    assert doc["schema"] == SCHEMA_VERSION and len(doc["episodes"]) == 2
    # No temporary files are left behind.
    assert sorted(p.name for p in path.parent.iterdir()) == ["fs.json", "fs.json.lock"]


def test_lower_capacity_on_reopen_keeps_the_newest(tmp_path):
    path = tmp_path / "fs.json"
    big = FewShotStore(path, capacity=10)
    for i in range(6):
        big.append(episode(i))
    small = FewShotStore(path, capacity=2)
    assert starts(small.load()) == [4, 5]
    assert starts(small.append(episode(6))) == [5, 6]


def test_returned_episodes_are_copies(tmp_path):
    store = FewShotStore(tmp_path / "fs.json")
    ep = episode(1)
    got = store.append(ep)
    ep["path"].append([0, 0])
    got[0]["source"] = "changed"
    assert store.load()[0]["source"] == "llm"
    assert store.load()[0]["path"] == [[1, 0], [25, 25], [50, 50]]


def test_created_is_filled_when_absent(tmp_path):
    store = FewShotStore(tmp_path / "fs.json")
    ep = episode(1)
    del ep["created"]
    (got,) = store.append(ep)
    assert got["created"].endswith("+00:00")


@pytest.mark.parametrize("content", [
    b"{not json",
    b"",
    b"\xff\xfe garbage",
    b'{"schema": 2, "episodes": []}',
    b'{"schema": true, "episodes": []}',
    b'[1, 2, 3]',
    b'{"schema": 1, "episodes": {"a": 1}}',
    b'{"schema": 1, "episodes": [{"start": [1, 2]}]}',
    b'{"schema": 1, "episodes": [{"start": [NaN, 0], "goal": [1, 1], "size": 4, "horizontal": [],'
    b' "vertical": [], "path": [[1, 1]], "source": "llm", "created": "2025-01-01"}]}',
])
def test_corrupt_file_is_moved_aside_with_its_bytes(tmp_path, caplog, content):
    path = tmp_path / "fs.json"
    path.write_bytes(content)
    store = FewShotStore(path)
    with caplog.at_level(logging.WARNING, logger="illm_planner.guidance.store"):
        assert store.load() == []
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("fs.json.corrupt-")]
    assert len(aside) == 1
    assert aside[0].read_bytes() == content
    assert aside[0].name[len("fs.json.corrupt-"):].endswith("Z")
    assert not path.exists()
    assert any("corrupt" in r.message and aside[0].name in r.message for r in caplog.records)
    # The store goes on: the next append writes a fresh, valid file.
    assert starts(store.append(episode(7))) == [7]
    assert json.loads(path.read_text())["schema"] == SCHEMA_VERSION


def test_corrupt_file_found_by_append_is_kept_too(tmp_path):
    path = tmp_path / "fs.json"
    path.write_bytes(b'{"schema": 1, "episodes": [')
    FewShotStore(path).append(episode(1))
    aside = [p for p in tmp_path.iterdir() if ".corrupt-" in p.name]
    assert len(aside) == 1 and aside[0].read_bytes() == b'{"schema": 1, "episodes": ['
    assert starts(FewShotStore(path).load()) == [1]


def test_two_corruptions_get_distinct_names(tmp_path):
    path = tmp_path / "fs.json"
    for content in (b"one", b"two"):
        path.write_bytes(content)
        FewShotStore(path).load()
    aside = sorted(p.read_bytes() for p in tmp_path.iterdir() if ".corrupt-" in p.name)
    assert aside == [b"one", b"two"]


def _write_seed(path, n):
    path.write_text(json.dumps({"schema": 1, "episodes": [episode(100 + i, source="coarse")
                                                          for i in range(n)]}))


def test_seed_store_fills_a_missing_or_corrupt_file(tmp_path):
    seed = tmp_path / "seed.json"
    _write_seed(seed, 3)
    path = tmp_path / "fs.json"
    store = FewShotStore(path, capacity=2, seed_path=seed)
    assert starts(store.load()) == [101, 102]          # newest seeds within capacity
    assert not path.exists()                          # reading never writes
    assert starts(store.append(episode(1))) == [102, 1]
    path.write_bytes(b"broken")
    assert starts(store.load()) == [101, 102]
    assert seed.exists() and len(json.loads(seed.read_text())["episodes"]) == 3  # seed untouched


def test_invalid_seed_is_an_error_naming_it(tmp_path):
    seed = tmp_path / "seed.json"
    seed.write_text('{"schema": 9, "episodes": []}')
    with pytest.raises(StoreError, match="seed.json.*schema"):
        FewShotStore(tmp_path / "fs.json", seed_path=seed)
    with pytest.raises(StoreError, match="cannot read seed"):
        FewShotStore(tmp_path / "fs.json", seed_path=tmp_path / "absent.json")


@pytest.mark.parametrize("bad, message", [
    ({"start": [0, 0]}, "missing"),
    (dict(episode(0), start=[0]), "'start'"),
    (dict(episode(0), goal=[0, float("nan")]), "'goal'"),
    (dict(episode(0), size=0), "'size'"),
    (dict(episode(0), size=True), "'size'"),
    (dict(episode(0), horizontal=[[1, 2]]), "'horizontal'"),
    (dict(episode(0), vertical="none"), "'vertical'"),
    (dict(episode(0), path=[]), "'path'"),
    (dict(episode(0), path=[[1, 2], [3, "4"]]), r"'path'\[1\]"),
    (dict(episode(0), source=""), "'source'"),
    (dict(episode(0), created="yesterday"), "'created'"),
    (dict(episode(0), time_ratio=-1), "'time_ratio'"),
    (dict(episode(0), note=object()), "JSON"),
    ("not a dict", "dict"),
])
def test_malformed_episodes_are_rejected_and_nothing_is_written(tmp_path, bad, message):
    store = FewShotStore(tmp_path / "fs.json")
    with pytest.raises(StoreError, match=message):
        store.append(bad)
    assert not store.path.exists()


def test_validate_episode_accepts_tuples_and_sizes_and_extra_keys():
    ep = validate_episode(dict(episode(0), start=(1.5, 2), size=[64, 32], map="room-1",
                               length_ratio=None))
    assert ep["start"] == [1.5, 2] and ep["size"] == [64, 32] and ep["map"] == "room-1"


def test_capacity_and_timeout_are_checked():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ConfigError, match="capacity"):
            FewShotStore("x.json", capacity=bad)
    with pytest.raises(ConfigError, match="lock_timeout"):
        FewShotStore("x.json", lock_timeout=0)


def test_unreadable_path_is_a_store_error(tmp_path):
    (tmp_path / "fs.json").mkdir()
    store = FewShotStore(tmp_path / "fs.json")
    with pytest.raises(StoreError, match="cannot read"):
        store.load()
    assert (tmp_path / "fs.json").is_dir()


def test_lock_wait_is_bounded(tmp_path):
    import fcntl
    path = tmp_path / "fs.json"
    store = FewShotStore(path, lock_timeout=0.2)
    fd = os.open(str(path) + ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        # flock locks belong to the open file description, so this process's
        # own second open is refused just like another process would be.
        with pytest.raises(StoreError, match="timed out"):
            store.append(episode(1))
    finally:
        os.close(fd)
    assert starts(store.append(episode(2))) == [2]


def _writer(path, first, n, barrier):
    store = FewShotStore(path, capacity=100)
    barrier.wait(timeout=20)
    for i in range(first, first + n):
        store.append(episode(i))


def test_concurrent_writers_in_two_processes_lose_nothing(tmp_path):
    path = str(tmp_path / "fs.json")
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_writer, args=(path, first, 20, barrier)) for first in (0, 1000)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=60)
    for p in procs:
        if p.is_alive():
            p.kill()
            p.join(timeout=5)
    assert [p.exitcode for p in procs] == [0, 0]
    doc = json.loads(open(path).read())
    got = starts(doc["episodes"])
    assert len(got) == 40
    assert sorted(got) == list(range(20)) + list(range(1000, 1020))
    # Each writer's own episodes stay in the order it appended them.
    assert [s for s in got if s < 1000] == list(range(20))
    assert [s for s in got if s >= 1000] == list(range(1000, 1020))
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]
