# Parameters of the illm_planner node (ros2 run illm_planner illm_planner_node --ros-args
#   --params-file $(ros2 pkg prefix illm_planner)/share/illm_planner/config/illm_planner.yaml).
# These are the defaults of illm_planner.config.PlannerConfig; a test keeps the two equal.
# Floats must stay floats (0.0, not 0): ROS parameters are statically typed.
illm_planner:
  ros__parameters:
    # -- map and motion model
    map_topic: "map"  # OccupancyGrid topic to plan on (read-only after start-up)
    occupied_threshold: 65  # map values >= this (1..100) are obstacles
    allow_unknown: false  # plan through unknown (-1) cells
    robot_radius: 0.0  # obstacle inflation radius in metres (rounded up to cells)
    default_tolerance: 0.0  # goal tolerance in metres when a request asks for 0
    connectivity: 8  # grid connectivity: 4 or 8 (8 = no corner cutting)
    # -- costs and smoothing
    cost_weight: 0.0  # a move of length d into a cell of cost v costs d*(1 + cost_weight*v/100); 0 = binary map
    inflation_radius: 0.0  # soft inflation (Nav2 inflation layer) out to this many metres; 0 = off
    cost_scaling_factor: 3.0  # soft inflation decay per metre beyond robot_radius
    smooth: true  # pull the path taut (any-angle) and resample it at the map resolution
    # -- search
    top_k: 100  # OPEN entries re-scored at once on a waypoint switch
    max_expansions: 0  # search expansion limit per plan, 0 = unlimited
    time_limit: 5.0  # search time limit per plan in seconds, 0 = unlimited
    # -- waypoints
    waypoint_source: "auto"  # auto | llm | coarse | none (auto = llm when llm_base_url is set, else coarse)
    fallback_source: "coarse"  # coarse | none: used when the LLM fails
    selection: "start"  # waypoint selection: start | uniform | goal | random | all
    select_count: 2  # waypoints kept by the selection (1..64)
    selection_seed: 0  # seed of the random selection
    snap_radius: 3  # cells an occupied waypoint may be moved to a free cell
    coarse_extent: 2048  # longest side of the coarse planner's pooled grid (8..4096)
    # -- LLM (OpenAI-compatible chat completions)
    llm_base_url: ""  # OpenAI-compatible base URL (http:// or https://), empty = no LLM
    llm_model: ""  # LLM model name
    llm_timeout: 30.0  # deadline in seconds of the whole LLM step (token counts, retries, reading) (> 0)
    llm_api_key_env: "ILLM_LLM_API_KEY"  # name of the environment variable holding the LLM API key
    llm_max_tokens: 1024  # max tokens of an LLM answer (>= 16)
    llm_temperature: 0.0  # LLM sampling temperature (>= 0)
    llm_context_tokens: 8192  # the LLM server's context size in tokens: prompt plus answer fit in it (1536..10000000)
    llm_response_format: "auto"  # how the answer schema is sent: auto | json_schema | json_object_schema | none
    llm_prompt_throughput: 500.0  # prompt tokens/s assumed of the LLM server until its answers measure it (> 0)
    prompt_max_extent: 500  # longest map side shown to the LLM; larger maps are pooled
    prompt_max_segments: 300  # most barrier segments in a prompt
    # -- few-shot store and incremental learning
    store_path: ""  # few-shot store JSON file; empty = no store (no examples, nothing learnt)
    store_capacity: 10  # most few-shot examples kept (1..1000)
    learning: true  # store plans that beat the plain baseline as few-shot examples
    theta_length: 0.1  # learning threshold: relative path length gain
    theta_time: 0.1  # learning threshold: relative search time gain
    theta_memory: 0.1  # learning threshold: relative memory gain
