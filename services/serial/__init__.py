"""Serial mode: the whole of Algorithm 1 in one process (the reference and the speed baseline)."""
