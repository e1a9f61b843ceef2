"""Test-wide settings.

DDS discovery stays on this host and each run gets its own domain, so
parallel runs (and other developers' nodes) never see each other.
"""

import os
import pathlib

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
from illm_planner.ros.domain import claim_domain_id  # noqa: E402 - no rclpy: before any init

claim_domain_id()
# No LLM from the developer's shell may leak into a test.
for _var in ("ILLM_LLM_BASE_URL", "ILLM_LLM_MODEL", "ILLM_LLM_API_KEY"):
    os.environ.pop(_var, None)
# Nor what a developer's runs learnt about LLM servers (loopback test servers
# reuse ports): tests that check the memory file name their own.
os.environ["ILLM_LLM_MEMORY"] = "off"

import pytest  # noqa: E402

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared"
MOVINGAI = SHARED / "benchmarks" / "movingai"


@pytest.fixture
def movingai_dir():
    if not MOVINGAI.is_dir():
        pytest.skip(f"MovingAI benchmarks not found at {MOVINGAI} (../shared is absent)")
    return MOVINGAI


@pytest.fixture(autouse=True)
def _fresh_llm_memory():
    """The LLM client remembers servers per process (formats, tokenizers, throughput, abandoned
    prompts): every test starts from nothing, so none depends on another's server, whose port
    the next loopback server may reuse."""
    from illm_planner.guidance.llm_client import LLMClient
    LLMClient.forget_servers()
    yield
    LLMClient.forget_servers()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Keep each phase's report on the test item, so fixtures can tell whether the test failed."""
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)
