"""Evaluation tooling: map families, reference baselines, the paper's methods, the benchmarks,
``evaluate`` and its plots. Imports anything below it; only the CLI imports it.
"""
