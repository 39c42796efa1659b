"""The learning maths: networks, losses, the GSAC update paths, the disagreement ensemble,
lambda schedules, replay and the update-to-data rate. No transport, no telemetry."""
