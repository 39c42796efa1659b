"""Experiments: named grids, the sweep runner and the report of the paper's tables and plots."""
