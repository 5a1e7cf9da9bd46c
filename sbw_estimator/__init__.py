"""The steering-feedback-torque estimators (pure Python, no FMI)."""
