"""Each run on this host gets a ROS domain no other run holds (illm_planner.ros.domain)."""

import fcntl
import os
import subprocess
import sys
import textwrap

import pytest

from illm_planner.ros import domain

CLAIM = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    os.getpid = lambda: 0  # every claimer starts at the same id: only the locks keep them apart
    from illm_planner.ros.domain import claim_domain_id
    print(claim_domain_id(Path(sys.argv[1])), flush=True)
    sys.stdin.readline()  # hold the claim until the test lets go
""")


def _claimer(tmp_path, env):
    return subprocess.Popen([sys.executable, "-c", CLAIM, str(tmp_path)], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def test_runs_alive_at_once_never_share_an_id_and_an_ended_run_frees_its_id(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    procs = [_claimer(tmp_path, env) for _ in range(6)]
    try:
        ids = [int(p.stdout.readline()) for p in procs]
    finally:
        for p in procs:
            p.communicate("\n", timeout=30)
    assert len(set(ids)) == 6 and all(i in domain.DOMAIN_IDS for i in ids)
    # Every claimer has exited: all ids are free again, so a new run may take any of them.
    for i in ids:
        with open(tmp_path / f"illm_planner_ros_domain_{i}.lock", "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises if still held


def test_an_id_in_the_environment_is_kept(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert domain.claim_domain_id(tmp_path) == 42
    assert not list(tmp_path.iterdir())  # nothing claimed


def test_a_full_host_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    monkeypatch.setattr(domain, "DOMAIN_IDS", range(7, 9))
    held = len(domain._held)
    try:
        claimed = set()
        for _ in range(2):  # flock conflicts between two opens in one process too
            claimed.add(domain.claim_domain_id(tmp_path))
            monkeypatch.delenv("ROS_DOMAIN_ID")
        assert claimed == {7, 8}
        with pytest.raises(RuntimeError, match="7..8"):
            domain.claim_domain_id(tmp_path)
        assert "ROS_DOMAIN_ID" not in os.environ
    finally:
        for fh in domain._held[held:]:
            fh.close()
        del domain._held[held:]
