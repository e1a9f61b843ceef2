# illm_planner on Nav2's global costmap instead of a map_server map:
#   ros2 run illm_planner illm_planner_node --ros-args \
#     --params-file $(ros2 pkg prefix illm_planner)/share/illm_planner/config/nav2_costmap.yaml
# nav2_costmap_2d publishes global_costmap/costmap as an OccupancyGrid with 0..100 per cell: 100 lethal,
# 99 inscribed (within the robot's inscribed radius of an obstacle), 1..98 the inflation layer's cost,
# 0 free, -1 unknown. That grid is used as it is: the inscribed and lethal cells are obstacles, the rest
# are traversal costs; no second inflation. Parameters not listed keep their defaults
# (config/illm_planner.yaml). Give it at start-up: `ros2 param load` into a running node is refused
# whole (map_topic is read-only, and a parameter set is applied all or nothing).
illm_planner:
  ros__parameters:
    map_topic: "global_costmap/costmap"  # the costmap, not the static map
    occupied_threshold: 99  # 99 inscribed and 100 lethal are obstacles; 1..98 are costs
    allow_unknown: true  # as Nav2's planners (allow_unknown: true); set false to keep out of unknown space
    robot_radius: 0.0  # the costmap is inflated already
    inflation_radius: 0.0  # no soft inflation on top of the costmap's own
    cost_weight: 3.0  # a move into a cell of cost v costs (1 + 3 v / 100) times its length
    smooth: true  # any-angle path, resampled at the costmap's resolution
