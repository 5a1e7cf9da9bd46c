"""The studies run on the engine: scenarios, metrics, reports, the paper's reproduction,
calibration, sweeps and the oracle."""
