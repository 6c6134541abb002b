"""Synthetic truth: simulated dishes, clouds, cameras and beams with known answers."""
