"""Frame ids over MAX_FRAME_ID_BYTES are refused on maps and requests (issue 18, item 5).

A map whose frame id was 1 MB was accepted and every pose of every answer
repeated it (a 258 MB response, the node at 973 MB). Driven against the
installed node in its own process.
"""

import numpy as np
from ros_harness import TIMEOUT, make_pose
from test_node_hardening import grid_msg, node_process  # noqa: F401 - the fixture

from msg_adapters import MAX_FRAME_ID_BYTES

HUGE = "f" * (1 << 20)


def test_a_huge_frame_id_is_refused_on_maps_and_requests(ros, node_process):  # noqa: F811
    node = node_process()
    assert ros.client.wait_for_service(timeout_sec=TIMEOUT)
    start, goal = (0.2, 0.2), (2.1, 1.5)

    # No map yet: the failure's header does not echo the goal's frame id.
    since = len(node.lines)
    path = ros.call(make_pose(*start, frame=HUGE), make_pose(*goal, frame=HUGE))
    assert len(path.poses) == 0 and path.header.frame_id == "map"

    huge_map = grid_msg(np.zeros((36, 48), dtype=np.int8))
    huge_map.header.frame_id = HUGE
    ros.publish_map(huge_map)
    assert node.wait_for_line("map rejected", TIMEOUT, since), node.output[-2000:]
    assert node.wait_for_line(f"more than the {MAX_FRAME_ID_BYTES} a frame id may have", 1.0, since)
    assert "map 1 accepted" not in node.output

    # The longest accepted frame id still plans, and every pose names it.
    ok = "m" * MAX_FRAME_ID_BYTES
    ok_map = grid_msg(np.zeros((36, 48), dtype=np.int8))
    ok_map.header.frame_id = ok
    ros.publish_map(ok_map)
    assert node.wait_for_line("map 1 accepted", TIMEOUT, since), node.output[-2000:]
    path = ros.call(make_pose(*start, frame=ok), make_pose(*goal, frame=ok))
    assert len(path.poses) >= 2 and {p.header.frame_id for p in path.poses} == {ok}

    since = len(node.lines)
    path = ros.call(make_pose(*start, frame=ok + "x"), make_pose(*goal, frame=ok))
    assert len(path.poses) == 0 and path.header.frame_id == ok
    assert node.wait_for_line("start header.frame_id is 257 bytes long", TIMEOUT, since), node.output[-2000:]
    assert len(max(node.lines[since:], key=lambda s: len(s or ""))) < 1000
