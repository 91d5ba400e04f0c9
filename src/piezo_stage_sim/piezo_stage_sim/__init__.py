"""Two-axis Dahl-hysteresis piezo stage model and simulator node."""
