"""The co-simulation engine: system model, SSP reading, checks, instances, stepping,
recording, results and archive safety. It imports nothing from the studies or the models."""
