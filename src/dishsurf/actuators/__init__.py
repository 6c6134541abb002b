"""Actuators: the panel model, the strokes that correct a measured surface, stroke tables.

:mod:`~dishsurf.actuators.panels` says how corner strokes move the panels (first
order, bilinear within a panel) and solves for the strokes that cancel a normal
deviation; :mod:`~dishsurf.actuators.corrections` turns them into per-actuator
tables and CSV files.
"""

from dishsurf.actuators.corrections import (
    StrokeTable,
    stroke_for_deviation,
    stroke_table,
    write_stroke_csv,
)
from dishsurf.actuators.panels import (
    StrokeSolution,
    actuator_axes,
    actuator_normals,
    influence_matrix,
    locate,
    panel_surface,
    solve_strokes,
)

__all__ = [
    "StrokeSolution",
    "StrokeTable",
    "actuator_axes",
    "actuator_normals",
    "influence_matrix",
    "locate",
    "panel_surface",
    "solve_strokes",
    "stroke_for_deviation",
    "stroke_table",
    "write_stroke_csv",
]
