"""illm_planner: the iLLM-A* grid planner and its ROS 2 node.

The planning core (grid model, Opt-A*, waypoint sources, few-shot store)
imports no ROS; :mod:`illm_planner.ros.node` wires it to ROS 2.
"""

__version__ = "0.1.0"
