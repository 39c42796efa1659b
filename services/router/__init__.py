"""A zenoh router in a Python process (zenoh's own router mode), for the local cluster."""
