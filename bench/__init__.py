"""Benchmarks (`make bench`): measured side by side in one run, never in unit tests."""
