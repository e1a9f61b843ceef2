"""Fixtures for the tests against a real llama-cpp-python server (``make test-llm``).

The servers are started once per session, on free loopback ports, and
stopped at the end; a test that needs to kill one starts its own. Nothing
here is skipped: without llama-cpp-python or the model the fixtures fail
and say what to install.
"""

import os
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from llama_server import LlamaServer  # noqa: E402


@pytest.fixture(scope="session")
def server_2048():
    with LlamaServer(2048) as server:
        yield server


@pytest.fixture(scope="session")
def server_8192():
    with LlamaServer(8192) as server:
        yield server


@pytest.fixture(scope="session")
def full_store(tmp_path_factory):
    """A few-shot store holding 10 episodes on 450 x 450 maps (the paper's store size)."""
    from illm_planner.cli import main

    path = tmp_path_factory.mktemp("store") / "store450.json"
    code = main(["train", "--maps", "10", "--size", "450", "--teacher", "coarse", "--store", str(path),
                 "--theta-length", "10", "--theta-time", "10", "--theta-memory", "10"])
    assert code in (0, None) and path.is_file()
    return path


@pytest.fixture(autouse=True)
def ros_domain():
    # Node tests here talk DDS: keep them on this machine.
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    yield
