"""Ensemble service: forward-model disagreement and lambda_t."""
