"""Rapid photogrammetry: frames -> centroids -> image offsets -> normal displacements."""
