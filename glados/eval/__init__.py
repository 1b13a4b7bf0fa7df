"""Evaluation protocol, metrics and benchmarks."""
