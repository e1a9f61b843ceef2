"""Each parameter is declared once (illm_planner/config.py); everything else derives from that declaration."""

import argparse
from dataclasses import fields
from pathlib import Path

import pytest

from illm_planner import parameter_docs
from illm_planner.config import (
    MAP_POLICY_FIELDS,
    NUMERIC_LIMITS,
    PARAMETERS,
    ConfigError,
    PlannerConfig,
    add_config_arguments,
    config_changes_from_args,
    config_from_mapping,
)
from illm_planner.core.grid import Grid
from illm_planner.map_policy import MapPolicy

REPO = Path(__file__).resolve().parents[1]


def test_every_field_is_declared_with_a_description_and_numbers_with_a_range():
    assert list(PARAMETERS) == [f.name for f in fields(PlannerConfig)]
    for p in PARAMETERS.values():
        assert p.description and p.type in (bool, int, float, str, tuple), p.name
        assert (p.limits is not None) == (p.type in (int, float)), p.name
        assert p.default == getattr(PlannerConfig(), p.name)
    assert set(NUMERIC_LIMITS) == {p.name for p in PARAMETERS.values() if p.type in (int, float)}


def test_the_params_file_is_the_rendered_declarations():
    # `make params` rewrites it; edit illm_planner/config.py, not the YAML.
    assert (REPO / "config" / "illm_planner.yaml").read_text() == parameter_docs.render_yaml()


def test_the_docs_table_is_the_rendered_declarations():
    text = (REPO / "docs" / "ros2_node.md").read_text()
    assert parameter_docs.render_table() in text, "run `make params`"
    for name in PARAMETERS:
        assert f"| `{name}` |" in text


def test_the_map_policy_holds_exactly_the_fields_marked_map_policy():
    assert {f.name for f in fields(MapPolicy)} == MAP_POLICY_FIELDS
    cfg = config_from_mapping({"occupied_threshold": 40, "robot_radius": 0.1, "cost_weight": 2.0})
    policy = MapPolicy.from_config(cfg)
    assert (policy.occupied_threshold, policy.robot_radius, policy.cost_weight) == (40, 0.1, 2.0)


def test_the_map_policy_in_metres_and_in_cells_builds_the_same_grid():
    import numpy as np
    v = np.zeros((40, 40), np.int8)
    v[20, 5:35] = 100
    v[5, 5] = 50
    metres = MapPolicy(occupied_threshold=40, robot_radius=0.1, inflation_radius=0.25, cost_scaling_factor=3.0)
    cells = MapPolicy(occupied_threshold=40, robot_radius=2.0, inflation_radius=5.0, cost_scaling_factor=0.15)
    from illm_planner.core.grid import Frame
    a = metres.apply(Grid(v, frame=Frame(resolution=0.05)), 0.05)
    b = cells.apply(Grid(v), 1.0)
    assert a.inflation_radius == b.inflation_radius == 2
    assert (a.blocked == b.blocked).all() and a.blocked[5, 5]
    assert np.allclose(a.costs, b.costs)
    assert metres.same_grid(MapPolicy(**{**metres.__dict__, "cost_weight": 5.0}))
    assert not metres.same_grid(MapPolicy(**{**metres.__dict__, "allow_unknown": True}))


def test_cli_flags_come_from_the_declarations():
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    flagged = [p for p in PARAMETERS.values() if p.flags]
    assert {"top_k", "llm_base_url", "store_path", "connectivity"} <= {p.name for p in flagged}
    args = parser.parse_args(["--top-k", "7", "--llm-url", "http://127.0.0.1:9/v1", "--no-smooth",
                              "--store-path", "s.json"])
    changes = config_changes_from_args(args)
    assert changes == {"top_k": 7, "llm_base_url": "http://127.0.0.1:9/v1", "smooth": False, "store_path": "s.json"}
    cfg = config_from_mapping(changes)
    assert (cfg.top_k, cfg.smooth) == (7, False)
    with pytest.raises(ConfigError, match="top_k must be an integer in 1..100000"):
        config_from_mapping(config_changes_from_args(parser.parse_args(["--top-k", "0"])))


def test_a_string_array_parameter_is_a_non_empty_list_of_non_empty_strings():
    # planner_ids (Nav2): a ROS string array arrives as a list; the config holds a tuple.
    assert PARAMETERS["planner_ids"].type_name == "str[]"
    cfg = config_from_mapping({"planner_ids": ["GridBased", "Smac"]})
    assert cfg.planner_ids == ("GridBased", "Smac")
    for bad in ([], [""], ["GridBased", 3], "GridBased"):
        with pytest.raises(ConfigError, match="planner_ids must be a non-empty list of non-empty strings"):
            config_from_mapping({"planner_ids": bad})
    assert 'planner_ids: ["GridBased"]' in parameter_docs.render_yaml()


def test_the_nav2_and_lifecycle_parameters_are_node_only_read_only_and_checked():
    nav2 = ("autostart", "planner_ids", "global_frame", "robot_base_frame", "transform_tolerance", "costmap_topic")
    for name in nav2:
        assert PARAMETERS[name].read_only and not PARAMETERS[name].flags, name
    assert PARAMETERS["transform_tolerance"].span == "0..10"
    with pytest.raises(ConfigError, match="transform_tolerance must be a finite number >= 0 and <= 10"):
        config_from_mapping({"transform_tolerance": 11.0})
    for frame in ("global_frame", "robot_base_frame"):
        with pytest.raises(ConfigError, match=f"{frame} must not be empty"):
            config_from_mapping({frame: ""})
