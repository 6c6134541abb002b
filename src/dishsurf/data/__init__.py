"""Data files that ship with dishsurf: telescope descriptions."""
