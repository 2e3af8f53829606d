"""Experiments: the paper's sweeps, the benchmarks and their plots."""
