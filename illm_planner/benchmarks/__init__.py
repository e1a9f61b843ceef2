"""The benchmarks: figures, not tests (they print, they do not assert).

The top layer beside :mod:`illm_planner.cli`: it may import the ROS node
(:mod:`illm_planner.ros`) and the evaluation tooling. Each module is a
script with ``main()``, run as ``.venv/bin/python -m illm_planner.benchmarks.NAME``:

* ``bench_search`` (``illm-planner bench-search``; with ``bench_costs`` for
  ``--cost-weight`` / ``--smooth`` and ``tcod_reference``, python-tcod as a reference)
* ``bench_guided`` (``illm-planner bench-guided``): guided vs plain search
* ``bench_barriers``, ``bench_plan_budget``, ``bench_llm_budget``: the prompt, the plan budget, the LLM budget
* ``bench_unreachable``: a goal in another connected component, answered from the labels
* ``bench_node``, ``bench_cold_start``, ``bench_map_cap``, ``bench_hostile_inputs``, ``soak_node``:
  the node in its own process
"""
