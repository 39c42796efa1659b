"""Learner service: replay, GSAC updates, weights and progress."""
