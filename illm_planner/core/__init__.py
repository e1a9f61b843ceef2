"""The search core: grid model, Opt-A* and its compiled kernels, errors and map file loaders.

Imports nothing from the rest of the package (no LLM, no ROS, no evaluation).
"""
