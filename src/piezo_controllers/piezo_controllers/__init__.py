"""Trajectory, inverse-Dahl feedforward, adaptive dither and position PID for a piezo stage."""
