"""Benchmark scripts (not tests): each prints a table with ratios and writes JSON to out/bench/."""
