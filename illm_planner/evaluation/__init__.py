"""Evaluation tooling: map families, reference baselines, the paper's methods, ``evaluate`` and its
plots. Imports anything below it; only the CLI and the benchmarks import it.
"""
