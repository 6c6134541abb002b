"""Measured points: reading instrument files and cleaning the points read.

All coordinates leave this package in metres.
"""

from dishsurf.pointcloud.clean import check_extent, drop_nonfinite
from dishsurf.pointcloud.readers import (
    PointSet,
    read_npy,
    read_points,
    read_ptx,
    read_table,
    read_total_station,
)

__all__ = [
    "PointSet",
    "check_extent",
    "drop_nonfinite",
    "read_npy",
    "read_points",
    "read_ptx",
    "read_table",
    "read_total_station",
]
