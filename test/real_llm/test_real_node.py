"""The ROS node with ``waypoint_source llm`` against a real llama-cpp-python server."""

import json

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from llama_server import MODEL_ALIAS
from ros_harness import TIMEOUT, RosHarness, assert_path_collision_free, make_pose, msg_cell_to_world

from illm_planner.evaluation.generate import make_problem
from msg_adapters import DIAGNOSTIC_NAME, occupancy_grid_from_grid

pytestmark = pytest.mark.real_llm


def test_node_plans_with_the_real_llm_and_reports_it(server_2048):
    problem = make_problem("lines", 50, 3)
    msg = occupancy_grid_from_grid(problem.to_grid(), Time(sec=1))
    ros = RosHarness()
    try:
        node = ros.start_planner({"waypoint_source": "llm", "llm_base_url": server_2048.url, "llm_model": MODEL_ALIAS,
                           "llm_timeout": 120.0, "llm_max_tokens": 48, "llm_context_tokens": 2048,
                           "learning": False})
        diags = ros.subscribe(DiagnosticArray, "/diagnostics", wait_matched=True)
        ros.publish_map(msg)
        assert node.wait_for_maps(1, TIMEOUT)
        start, goal = (make_pose(*msg_cell_to_world(msg, *problem.start)),
                       make_pose(*msg_cell_to_world(msg, *problem.goal)))
        path = ros.call(start, goal, timeout=180.0)
        assert len(path.poses) >= 2
        assert_path_collision_free(path, msg)
        status = diags.wait_for(lambda m: any(s.name == DIAGNOSTIC_NAME for s in m.status), timeout=30.0).status[0]
        values = {kv.key: kv.value for kv in status.values}
    finally:
        ros.close()
    assert values["llm_response_format"] == "json_object_schema"
    assert values["llm_finish_reason"] in ("stop", "length")
    assert values["llm_examples_used"] == "0/0"
    if values["llm_finish_reason"] == "stop":
        assert "waypoints" in json.loads(values["llm_reply"])  # the grammar-constrained answer parses
