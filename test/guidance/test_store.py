"""The few-shot store: order, capacity, persistence, corruption, seeds, concurrency."""

import json
import logging
import multiprocessing as mp
import os
import stat
import time
import tracemalloc

import pytest
from bounded_call import call_within

from illm_planner.core.errors import InputError
from illm_planner.guidance.store import (
    MAX_EPISODE_BYTES,
    MAX_EPISODE_PATH,
    MAX_EPISODE_SEGMENTS,
    MAX_STORE_BYTES,
    SCHEMA_VERSION,
    FewShotStore,
    StoreError,
    validate_episode,
)


def episode(i, **extra):
    # The map is large enough for every start a test uses (up to 1019).
    ep = {"start": [i, 0], "goal": [50, 50], "size": 2048,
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
    ep = validate_episode(dict(episode(0), start=(1.5, 2), size=[64, 52], map="room-1",
                               length_ratio=None))
    assert ep["start"] == [1.5, 2] and ep["size"] == [64, 52] and ep["map"] == "room-1"


def test_capacity_and_timeout_are_checked():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(InputError, match="capacity"):
            FewShotStore("x.json", capacity=bad)
    with pytest.raises(InputError, match="lock_timeout"):
        FewShotStore("x.json", lock_timeout=0)


def test_unreadable_path_is_a_store_error(tmp_path):
    (tmp_path / "fs.json").mkdir()
    with pytest.raises(InputError, match="not a regular file .a directory"):
        FewShotStore(tmp_path / "fs.json")
    (tmp_path / "fs.json").rmdir()
    store = FewShotStore(tmp_path / "fs.json")
    (tmp_path / "fs.json").mkdir()                   # turned into a directory after opening
    with pytest.raises(StoreError, match="cannot read"):
        store.load()
    assert (tmp_path / "fs.json").is_dir()


def test_lock_wait_iscall_within(tmp_path):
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


# -- poisoned stores (issue 12, item 6) ----------------------------------------------

def _write_store(path, episodes):
    path.write_text(json.dumps({"schema": SCHEMA_VERSION, "episodes": episodes}))


def _aside(tmp_path):
    return [p for p in tmp_path.iterdir() if ".corrupt-" in p.name]


@pytest.mark.parametrize("bad, message", [
    (dict(episode(0), start=[2048, 0]), "'start'.*off the map"),
    (dict(episode(0), goal=[5, -1]), "'goal'.*off the map"),
    (dict(episode(0), size=[64, 32], start=[10, 32]), "'start'.*off the map"),
    (dict(episode(0), path=[[0, 0], [4000, 1]]), r"'path'\[1\].*off the map"),
    (dict(episode(0), horizontal=[[1, 2, 3]] * (MAX_EPISODE_SEGMENTS + 1)), "segments"),
    (dict(episode(0), path=[[1, 1]] * (MAX_EPISODE_PATH + 1)), "path"),
    (dict(episode(0), note="x" * MAX_EPISODE_BYTES), "bytes"),
])
def test_append_refuses_what_the_prompt_cannot_use(tmp_path, bad, message):
    store = FewShotStore(tmp_path / "fs.json")
    with pytest.raises(StoreError, match=message):
        store.append(bad)
    assert not store.path.exists()


@pytest.mark.parametrize("key", ["note", "start", "horizontal"])
def test_deeply_nested_values_are_refused_on_append(tmp_path, key):
    nested = []
    for _ in range(100_000):
        nested = [nested]
    with pytest.raises(StoreError, match="nested too deeply"):
        FewShotStore(tmp_path / "fs.json").append(dict(episode(0), **{key: nested}))


def test_a_bad_episode_on_load_is_skipped_with_its_reason_and_kept_aside(tmp_path, caplog):
    path = tmp_path / "fs.json"
    _write_store(path, [episode(1), dict(episode(2), start=[5000, 0]), episode(3)])
    original = path.read_bytes()
    store = FewShotStore(path)
    with caplog.at_level(logging.WARNING, logger="illm_planner.guidance.store"):
        assert starts(store.load()) == [1, 3]
    (aside,) = _aside(tmp_path)
    assert aside.read_bytes() == original           # nothing lost
    assert any("episode 1" in r.message and "off the map" in r.message for r in caplog.records)
    # The store file now holds the good episodes only; loading again is quiet.
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="illm_planner.guidance.store"):
        assert starts(store.load()) == [1, 3]
    assert not caplog.records and len(_aside(tmp_path)) == 1
    assert starts(store.append(episode(4))) == [1, 3, 4]


def test_oversized_episode_on_load_is_skipped(tmp_path):
    path = tmp_path / "fs.json"
    huge = dict(episode(2), horizontal=[[1, 2, 3]] * (MAX_EPISODE_SEGMENTS + 1))
    _write_store(path, [episode(1), huge])
    assert starts(FewShotStore(path).load()) == [1]
    assert len(_aside(tmp_path)) == 1


def test_deeply_nested_file_is_quarantined(tmp_path):
    path = tmp_path / "fs.json"
    content = b'{"schema": 1, "episodes": ' + b"[" * 200_000 + b"]" * 200_000 + b"}"
    path.write_bytes(content)
    assert FewShotStore(path).load() == []
    (aside,) = _aside(tmp_path)
    assert aside.read_bytes() == content and not path.exists()


# -- what the store path may be (issue 12, item 7) -------------------------------



@pytest.mark.parametrize("device", ["/dev/zero", "/dev/full", "/dev/null"])
def test_a_device_as_store_path_is_refused_up_front(device):
    if not os.path.exists(device):
        pytest.skip(f"{device} does not exist here")
    with pytest.raises(InputError, match="not a regular file"):
        call_within(lambda: FewShotStore(device))


def test_a_fifo_as_store_path_never_blocks(tmp_path):
    fifo = tmp_path / "fs.json"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="not a regular file"):
        call_within(lambda: FewShotStore(fifo))


def test_a_store_file_replaced_by_a_fifo_is_a_store_error_not_a_hang(tmp_path):
    path = tmp_path / "fs.json"
    store = FewShotStore(path)
    store.append(episode(1))
    path.unlink()
    os.mkfifo(path)
    with pytest.raises(StoreError, match="not a regular file"):
        call_within(store.load)
    with pytest.raises(StoreError, match="not a regular file"):
        call_within(lambda: store.append(episode(2)))
    assert stat.S_ISFIFO(os.stat(path).st_mode)      # never moved aside or replaced
    assert not _aside(tmp_path)


def test_a_fifo_seed_is_a_store_error(tmp_path):
    seed = tmp_path / "seed.json"
    os.mkfifo(seed)
    with pytest.raises(StoreError, match="not a regular file"):
        call_within(lambda: FewShotStore(tmp_path / "fs.json", seed_path=seed))


def test_a_store_file_over_the_size_cap_is_moved_aside_unread(tmp_path):
    path = tmp_path / "fs.json"
    with open(path, "wb") as f:
        f.truncate(MAX_STORE_BYTES + 1)              # sparse: no real disk use
    store = FewShotStore(path)
    tracemalloc.start()
    try:
        assert store.load() == []
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1024 * 1024, f"reading an oversized store allocated {peak} bytes"
    (aside,) = _aside(tmp_path)
    assert aside.stat().st_size == MAX_STORE_BYTES + 1


# -- orphan temporary files (issue 12, item 11) ------------------------------------

def test_stale_temporary_files_of_a_crashed_write_are_removed_on_open(tmp_path):
    path = tmp_path / "fs.json"
    FewShotStore(path).append(episode(1))
    old = time.time() - 3600
    orphan = tmp_path / ".fs.json.ab12_xyz.tmp"         # what mkstemp names a write in progress
    orphan.write_bytes(b'{"schema": 1, "episo')
    os.utime(orphan, (old, old))
    fresh = tmp_path / ".fs.json.cd34_xyz.tmp"          # could be a write in progress elsewhere
    fresh.write_bytes(b"{")
    foreign = tmp_path / ".other.json.ef56_xyz.tmp"     # another file's: not ours to touch
    foreign.write_bytes(b"{")
    os.utime(foreign, (old, old))
    unrelated = tmp_path / ".fs.json.notes.tmp.bak"
    unrelated.write_bytes(b"keep")
    os.utime(unrelated, (old, old))
    store = FewShotStore(path)
    assert not orphan.exists()
    assert fresh.exists() and foreign.exists() and unrelated.exists()
    assert starts(store.load()) == [1]


def test_temporary_files_are_left_alone_while_another_process_holds_the_lock(tmp_path):
    import fcntl
    path = tmp_path / "fs.json"
    FewShotStore(path).append(episode(1))
    orphan = tmp_path / ".fs.json.ab12_xyz.tmp"
    orphan.write_bytes(b"{")
    old = time.time() - 3600
    os.utime(orphan, (old, old))
    fd = os.open(str(path) + ".lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        call_within(lambda: FewShotStore(path))         # does not wait for the lock either
        assert orphan.exists()
    finally:
        os.close(fd)
