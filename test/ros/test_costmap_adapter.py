"""nav2_msgs/Costmap -> Grid with Nav2's cost semantics (msg_adapters.costmap)."""

import numpy as np
import pytest

pytest.importorskip("nav2_msgs", reason="make venv builds nav2_msgs into .venv")

from nav2_msgs.msg import Costmap  # noqa: E402

from illm_planner.core.errors import MapError  # noqa: E402
from msg_adapters.costmap import grid_from_costmap  # noqa: E402


def costmap(data: np.ndarray, frame="map") -> Costmap:
    cm = Costmap()
    cm.header.frame_id = frame
    cm.metadata.resolution = 0.05
    cm.metadata.size_y, cm.metadata.size_x = data.shape
    cm.metadata.origin.position.x = -1.0
    cm.data = np.ascontiguousarray(data, dtype=np.uint8).tobytes()
    return cm


def test_nav2_costs_map_to_blocked_unknown_and_ordered_graded_costs():
    row = np.array([[0, 1, 100, 252, 253, 254, 255]], dtype=np.uint8)
    grid = grid_from_costmap(costmap(row), occupied_threshold=65)
    assert grid.blocked[0].tolist() == [False, False, False, False, True, True, True]
    assert grid.values[0, 6] == -1
    graded = grid.values[0, :4].tolist()
    assert graded[0] == 0 and graded == sorted(graded) and graded[3] == 64   # below the threshold
    assert grid_from_costmap(costmap(row), allow_unknown=True).blocked[0, 6] == np.False_
    assert grid.frame.origin_x == -1.0 and grid.frame.resolution == pytest.approx(0.05)
    # The graded costs feed cost_weight: ordered traversal costs, zero where free.
    costs = grid.costs[0, :4].tolist()
    assert costs[0] == 0 and costs == sorted(costs) and costs[1] > 0


@pytest.mark.parametrize("field, value, words", [
    ("size_x", 0, "size_x"), ("resolution", 0.0, "resolution"), ("frame", "", "frame_id")])
def test_malformed_costmaps_are_refused_naming_the_field(field, value, words):
    cm = costmap(np.zeros((2, 3)))
    if field == "frame":
        cm.header.frame_id = value
    else:
        setattr(cm.metadata, field, value)
    with pytest.raises(MapError, match=words):
        grid_from_costmap(cm)
