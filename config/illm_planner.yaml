# Parameters of the illm_planner node (ros2 run illm_planner illm_planner_node --ros-args
#   --params-file $(ros2 pkg prefix illm_planner)/share/illm_planner/config/illm_planner.yaml).
# These are the defaults of illm_planner.config.PlannerConfig, written by `make params`
# (python -m illm_planner.parameter_docs); a test keeps the two equal.
# Floats must stay floats (0.0, not 0): ROS parameters are statically typed.
illm_planner:
  ros__parameters:
    # -- map and motion model
    map_topic: "map"  # OccupancyGrid topic to plan on (read-only after start-up)
    max_map_cells: 64000000  # largest map taken from the topic, in cells (width x height); a larger one is refused before it is converted (1..1000000000)
    occupied_threshold: 65  # map values >= this are obstacles (1..100)
    allow_unknown: false  # plan through unknown (-1) cells
    robot_radius: 0.0  # obstacle inflation radius in metres (rounded up to cells) (0..5)
    default_tolerance: 0.0  # goal tolerance in metres when a request asks for 0 (0..100)
    connectivity: 8  # grid connectivity: 4 or 8 (8 = no corner cutting) (4..8 step 4)
    # -- costs and smoothing
    cost_weight: 0.0  # a move of length d into a cell of cost v costs d*(1 + cost_weight*v/100); 0 = binary map (0..100)
    inflation_radius: 0.0  # soft inflation (Nav2 inflation layer) out to this many metres; 0 = off (0..50)
    cost_scaling_factor: 3.0  # soft inflation decay per metre beyond robot_radius (0..100)
    smooth: true  # pull the path taut (any-angle) and resample it at the map resolution
    # -- search
    top_k: 100  # OPEN entries re-scored at once on a waypoint switch (1..100000)
    max_expansions: 0  # search expansion limit per plan, 0 = unlimited (0..1000000000)
    time_limit: 5.0  # search time limit per plan in seconds, 0 = unlimited (0..3600)
    # -- waypoints
    waypoint_source: "auto"  # auto | llm | coarse | none (auto = llm when llm_base_url is set, else coarse)
    fallback_source: "coarse"  # coarse | none: used when the LLM fails
    selection: "start"  # waypoint selection: start | uniform | goal | random | all
    select_count: 2  # waypoints kept by the selection (1..64)
    selection_seed: 0  # seed of the random selection (0..2147483647)
    snap_radius: 3  # cells an occupied waypoint may be moved to a free cell (0..1000)
    coarse_extent: 2048  # longest side of the coarse planner's pooled grid (8..4096)
    # -- LLM (OpenAI-compatible chat completions)
    llm_base_url: ""  # OpenAI-compatible base URL (http:// or https://), empty = no LLM (read-only after start-up)
    llm_model: ""  # LLM model name
    llm_timeout: 30.0  # deadline in seconds of a plan with its LLM step (token counts, retries, the answer, the search) (> 0..3600)
    llm_api_key_env: "ILLM_LLM_API_KEY"  # name of the environment variable holding the LLM API key (read-only after start-up)
    llm_max_tokens: 1024  # cap on an LLM answer's tokens (5 points take ~90, selection all's 32 ~300) (16..131072)
    llm_temperature: 0.0  # LLM sampling temperature (0..2)
    llm_context_tokens: 8192  # the LLM server's context size in tokens: prompt plus answer fit in it (1536..10000000)
    llm_response_format: "auto"  # how the answer schema is sent: auto | json_schema | json_object_schema | none
    llm_prompt_throughput: 500.0  # prompt tokens/s assumed of an LLM server not measured yet: whether a plan has time to probe it (~50 for a small model on a few CPU cores) (> 0..1e+07)
    llm_route_guard: true  # use no LLM waypoints whose route is longer than the coarse sketch's by over llm_route_margin, nor a path from them costlier than the coarse plan's by over llm_route_margin
    llm_route_margin: 0.05  # how much longer (a fraction) the LLM's route may be than the coarse sketch's (0..10)
    prompt_max_extent: 500  # longest map side shown to the LLM; larger maps are pooled (16..4096)
    prompt_max_segments: 300  # most barrier segments in a prompt (1..10000)
    # -- few-shot store and incremental learning
    store_path: ""  # few-shot store JSON file; empty = no store (no examples, nothing learnt)
    store_capacity: 10  # most few-shot examples kept (1..1000)
    learning: true  # store plans that beat the plain baseline as few-shot examples
    theta_length: 0.1  # learning threshold: relative path length gain (0..1e+06)
    theta_time: 0.1  # learning threshold: relative search time gain (0..1e+06)
    theta_memory: 0.1  # learning threshold: relative memory gain (0..1e+06)
    # -- lifecycle and Nav2 planner_server (docs/nav2.md)
    autostart: true  # configure and activate at start-up (false: wait for nav2_lifecycle_manager) (read-only after start-up)
    planner_ids: ["GridBased"]  # planner ids a goal may name (empty planner_id = the planner) (read-only after start-up)
    global_frame: "map"  # frame of the robot pose lookup (the map's frame) (read-only after start-up)
    robot_base_frame: "base_link"  # the robot's frame: use_start false plans from its pose (read-only after start-up)
    transform_tolerance: 0.3  # seconds a TF lookup waits for the transform (read-only after start-up) (0..10)
    costmap_topic: ""  # nav2_msgs/Costmap topic used as the map (e.g. /global_costmap/costmap_raw); empty = none (read-only after start-up)
