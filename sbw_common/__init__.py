"""What the plant models (vehicle_models) and the estimator (sbw_estimator) share: parameter
declarations with units and ranges. Standard library only."""
