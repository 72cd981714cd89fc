"""Benchmarks (`make bench`): figures as medians of repeats and ratios measured in one run."""
