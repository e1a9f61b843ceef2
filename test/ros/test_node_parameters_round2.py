"""Issue 18 (items 6, 7, 11, 12): map size cap, parameter changes vs map conversion, secrets, all-or-nothing
parameter sets, clearance in metres, duplicate names, shutdown wording. The installed node in its own process."""

import threading
import time
from pathlib import Path as FsPath

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
from ros_harness import TIMEOUT, wait_future
from test_node_hardening import grid_msg, wait_plannable
from test_node_hardening import node_process as node_process  # noqa: F401 - a fixture

REPO = FsPath(__file__).resolve().parents[2]


def started(ros, node_process, *params):
    """The node in its own process, once this test's client sees its service (a request sent before is lost)."""
    node = node_process(*params)
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    return node


def get_values(ros, names):
    client = ros.client_node.create_client(GetParameters, "/illm_planner/get_parameters")
    assert client.wait_for_service(timeout_sec=TIMEOUT)
    values = wait_future(client.call_async(GetParameters.Request(names=list(names)))).values
    return {n: parameter_value_to_python(v) for n, v in zip(names, values)}


def set_in_one_request(ros, params: dict):
    """One SetParameters request with every parameter, as `ros2 param load` sends a file."""
    client = ros.client_node.create_client(SetParameters, "/illm_planner/set_parameters")
    assert client.wait_for_service(timeout_sec=TIMEOUT)
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in params.items()])
    return wait_future(client.call_async(req)).results


# --------------------------------------------------------------------------- 6: max_map_cells
def test_a_map_beyond_max_map_cells_is_refused_at_once_with_the_reason(ros, node_process):
    node = started(ros, node_process, "learning:=false", "max_map_cells:=10000")
    ros.publish_map(grid_msg(np.zeros((120, 100), np.int8)))     # 12000 cells
    assert node.wait_for_line("map rejected", TIMEOUT), node.output
    assert "120 cells" in node.output or "100 x 120" in node.output
    assert "max_map_cells = 10000" in node.output, node.output
    assert len(ros.call((0.1, 0.1), (2.0, 2.0)).poses) == 0          # still no map
    small = grid_msg(np.zeros((100, 100), np.int8))                   # 10000 cells: taken
    wait_plannable(ros, small, (0.1, 0.1), (2.0, 2.0))
    assert "Traceback" not in node.output


def test_a_parameter_change_does_not_wait_on_a_map_conversion(ros, node_process):
    """While a big map converts (hard inflation by distance transform), parameter changes are answered."""
    node = started(ros, node_process, "learning:=false", "robot_radius:=1.0", "waypoint_source:=none")
    n = 6000
    rng = np.random.default_rng(0)
    v = np.where(rng.random((n, n)) < 0.001, 100, 0).astype(np.int8)
    msg = grid_msg(v)
    since = len(node.lines)
    ros.publish_map(msg)
    latencies, stop = [], threading.Event()
    t_end = time.monotonic() + 60.0
    value = 2
    while time.monotonic() < t_end and not node.wait_for_line("map 1 accepted", 0.0, since):
        value = 5 - value   # 2 <-> 3
        t0 = time.monotonic()
        assert ros.set_parameters({"select_count": value}, timeout=30.0)[0].successful
        latencies.append(time.monotonic() - t0)
    stop.set()
    assert node.wait_for_line("map 1 accepted", 1.0, since), node.output[-2000:]
    line = next(x for x in node.lines[since:] if x and "map 1 accepted" in x)
    convert_s = float(line.rsplit(",", 1)[1].split("ms")[0]) / 1e3
    print(f"conversion {convert_s:.2f} s, {len(latencies)} parameter changes meanwhile, "
          f"slowest {max(latencies, default=0):.3f} s", [round(x, 2) for x in latencies])
    assert convert_s > 1.0, "the map converted too fast to show anything"
    assert len(latencies) >= 3, (convert_s, latencies)
    assert max(latencies) < convert_s / 2, (convert_s, latencies)
    rc, seconds = node.stop()
    assert rc == 0, (rc, seconds, node.output[-3000:])


# --------------------------------------------------------------------------- 7: secrets stay home
def test_a_parameter_change_cannot_send_an_environment_variable_to_another_server(ros, node_process, monkeypatch):
    from llm_server import LLMServer, Reply, chat_reply

    monkeypatch.setenv("ILLM_TEST_DB_PASSWORD", "db-password-123")
    monkeypatch.setenv("ILLM_LLM_API_KEY", "the-real-key")
    answer = chat_reply("Generated Path: [[4, 4], [30, 30]]")
    with LLMServer([Reply(body=answer)] * 4) as home, LLMServer([Reply(body=answer)] * 4) as other:
        node = started(ros, node_process, f"llm_base_url:={home.url}", "waypoint_source:=llm", "learning:=false")
        msg = grid_msg(np.zeros((60, 60), np.int8))
        wait_plannable(ros, msg, (0.1, 0.1), (2.5, 2.5))
        attempts = ({"llm_base_url": other.url, "llm_api_key_env": "ILLM_TEST_DB_PASSWORD"},
                    {"llm_api_key_env": "ILLM_TEST_DB_PASSWORD"}, {"llm_base_url": other.url})
        refused = [not any(r.successful for r in ros.set_parameters(params)) for params in attempts]
        assert len(ros.call((0.1, 0.1), (2.5, 2.5)).poses) >= 2, node.output
        sent = [r.headers.get("authorization", "") for r in other.requests + home.requests]
        assert all("db-password-123" not in h for h in sent), sent
        assert not other.requests, "another server was asked"
        assert all(refused), refused
        assert any("the-real-key" in h for h in sent), "the key still goes to the start-up server"
    assert "db-password-123" not in node.output


# --------------------------------------------------------------------------- 12: all or nothing
def test_loading_the_nav2_costmap_file_into_a_running_node_changes_nothing(ros, node_process):
    node = started(ros, node_process, "learning:=false")
    params = yaml.safe_load((REPO / "config" / "nav2_costmap.yaml").read_text())["illm_planner"]["ros__parameters"]
    before = get_values(ros, list(params))
    results = set_in_one_request(ros, params)
    assert len(results) == len(params)
    assert not any(r.successful for r in results), [r.reason for r in results]
    assert all("map_topic" in r.reason or "read-only" in r.reason for r in results), [r.reason for r in results]
    assert get_values(ros, list(params)) == before          # unknown cells stay blocked, no cost weight
    # A set without the read-only one is applied whole.
    del params["map_topic"]
    assert all(r.successful for r in set_in_one_request(ros, params))
    after = get_values(ros, list(params))
    assert after == params, after
    assert "Traceback" not in node.output


def test_clearance_in_the_diagnostics_is_in_metres(ros, node_process):
    node = started(ros, node_process, "learning:=false", "waypoint_source:=none", "smooth:=false")
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", wait_matched=False)
    v = np.zeros((40, 60), np.int8)
    v[30, :] = 100                       # a wall 10 cells above the path's row
    res = 0.1
    msg = grid_msg(v, res=res)
    start, goal = (0.55, 2.05), (5.55, 2.05)   # row 20, columns 5..55
    wait_plannable(ros, msg, start, goal)
    diag = diags.wait_for(lambda d: any(kv.key == "min_clearance" for s in d.status for kv in s.values))
    values = {kv.key: kv.value for s in diag.status for kv in s.values}
    # 10 cells from the wall's row, 0.1 m each (in cells it would read 10.000).
    assert float(values["min_clearance"]) == pytest.approx(1.0, abs=0.11), values
    assert float(values["mean_clearance"]) <= 1.5, values
    assert "Traceback" not in node.output


# --------------------------------------------------------------------------- 11: careless operators
def test_two_nodes_of_the_same_name_are_warned_about(ros, node_process):
    first = started(ros, node_process, "learning:=false")
    second = node_process("learning:=false")
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        if any("2 nodes are named '/illm_planner'" in n.output for n in (first, second)):
            break
        time.sleep(0.2)
    assert any("2 nodes are named '/illm_planner'" in n.output for n in (first, second)), \
        first.output + second.output


def test_a_shutdown_during_a_coarse_sketch_does_not_blame_an_llm_call(ros, node_process):
    """A sealed goal on an open 4000² map: the coarse sketch runs for seconds, no LLM anywhere."""
    node = started(ros, node_process, "learning:=false", "waypoint_source:=coarse")
    n = 4000
    v = np.zeros((n, n), np.int8)
    gx = gy = n - 50
    v[gy - 3:gy + 4, [gx - 3, gx + 3]] = 100
    v[[gy - 3, gy + 3], gx - 3:gx + 4] = 100
    ros.publish_map(grid_msg(v))
    assert node.wait_for_line("map 1 accepted", TIMEOUT * 2), node.output[-2000:]
    ros.client.call_async(ros.request((0.275, 0.275), (gx * 0.05 + 0.025, gy * 0.05 + 0.025)))
    time.sleep(1.5)   # the plan is in its coarse sketch
    rc, seconds = node.stop(timeout=20.0)
    assert rc == 0, (rc, seconds, node.output[-2000:])
    assert "LLM call in flight" not in node.output, node.output[-2000:]
