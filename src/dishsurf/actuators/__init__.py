"""Actuators: the panel model, the strokes that correct a measured surface, stroke tables.

:mod:`~dishsurf.actuators.panels` says how corner strokes move the panels (first
order, bilinear within a panel) and solves for the strokes that cancel a normal
deviation; :mod:`~dishsurf.actuators.corrections` turns them into per-actuator
tables and CSV files; :mod:`~dishsurf.actuators.correction` is the one correction
stage every measurement path ends in: deviation samples -> best-fit paraboloid
removed -> strokes, flags and the predicted result.
"""

from dishsurf.actuators.correction import (
    CloudCorrection,
    SurfaceCorrection,
    correct_cloud,
    correct_surface,
    paraboloid_terms,
)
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
    "CloudCorrection",
    "StrokeSolution",
    "StrokeTable",
    "SurfaceCorrection",
    "actuator_axes",
    "actuator_normals",
    "correct_cloud",
    "correct_surface",
    "influence_matrix",
    "locate",
    "panel_surface",
    "paraboloid_terms",
    "solve_strokes",
    "stroke_for_deviation",
    "stroke_table",
    "write_stroke_csv",
]
