"""The LLM client remembers servers per process (formats, tokenizers, throughput, abandoned
prompts): each test here starts from nothing, so none depends on another's server, whose port
the next loopback server may reuse."""

import pytest

from illm_planner.guidance.llm_client import LLMClient


@pytest.fixture(autouse=True)
def _fresh_llm_memory():
    LLMClient.forget_servers()
    yield
    LLMClient.forget_servers()
