"""The transport: message schemas, zenoh sessions and key spaces, intake checks and the
weight codec. Knows nothing of the simulator: value limits are passed in."""
