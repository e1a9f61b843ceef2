"""The frozen config and its pure validation."""

import dataclasses

import pytest

from illm_planner.config import ConfigError, PlannerConfig, config_from_env, config_from_mapping, validate_config


def test_defaults_are_valid_and_frozen():
    cfg = validate_config(PlannerConfig())
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.top_k = 5


@pytest.mark.parametrize("changes, reason", [
    ({"connectivity": 6}, "connectivity must be an integer in 4..8 in steps of 4"),
    ({"top_k": 0}, "top_k must be an integer"),
    ({"occupied_threshold": 101}, "occupied_threshold"),
    ({"robot_radius": -0.1}, "robot_radius"),
    ({"time_limit": float("nan")}, "time_limit"),
    ({"waypoint_source": "gpt"}, "waypoint_source must be one of"),
    ({"waypoint_source": "llm"}, "llm_base_url is empty"),
    ({"llm_base_url": "localhost:8000"}, "must start with http"),
    ({"selection": "best"}, "selection must be one of"),
    ({"store_capacity": 0}, "store_capacity"),
    ({"theta_memory": -1.0}, "theta_memory"),
    # bool("false") is True: a string must not pass as a boolean.
    ({"allow_unknown": "false"}, "allow_unknown must be true or false"),
    ({"learning": 1}, "learning must be true or false"),
    ({"store_path": 3}, "store_path must be a string"),
    ({"llm_context_tokens": 1000}, "llm_context_tokens must be an integer in 1536"),
    ({"llm_context_tokens": 8192.0}, "llm_context_tokens"),
    ({"llm_response_format": "json"}, "llm_response_format must be one of auto, json_schema"),
])
def test_bad_values_are_refused_with_the_reason(changes, reason):
    with pytest.raises(ConfigError, match=reason):
        config_from_mapping(changes)


def test_every_problem_is_listed():
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"connectivity": 5, "top_k": 0})
    assert "connectivity" in str(err.value) and "top_k" in str(err.value)


def test_unknown_keys_are_refused():
    with pytest.raises(ConfigError, match="unknown configuration key.*top_kk"):
        config_from_mapping({"top_kk": 3})


def test_ints_are_accepted_for_floats():
    assert config_from_mapping({"time_limit": 2}).time_limit == 2.0


def test_auto_source_resolves_on_the_llm_url():
    assert PlannerConfig().resolved_source == "coarse"
    assert PlannerConfig(llm_base_url="http://127.0.0.1:1/v1").resolved_source == "llm"
    assert PlannerConfig(waypoint_source="none", llm_base_url="http://x/v1").resolved_source == "none"


def test_environment_gives_llm_defaults_but_not_over_explicit_values():
    env = {"ILLM_LLM_BASE_URL": "http://127.0.0.1:9/v1", "ILLM_LLM_MODEL": "m"}
    cfg = config_from_env(environ=env)
    assert (cfg.llm_base_url, cfg.llm_model) == ("http://127.0.0.1:9/v1", "m")
    kept = config_from_env(PlannerConfig(llm_base_url="http://own/v1"), environ=env)
    assert kept.llm_base_url == "http://own/v1"


def test_base_url_credentials_stay_out_of_the_error():
    with pytest.raises(ConfigError) as info:
        config_from_mapping({"llm_base_url": "ftp://user:s3cret@host/v1"})
    assert "s3cret" not in str(info.value)
