"""Actor service: env stepping and transition publishing (role train) or evaluation (role eval)."""
