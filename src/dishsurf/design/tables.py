"""The seed paper's Tables 1-3 (seeds/000 s5), for any telescope description.

* Table 1: for targets on the radial line in the plane of unit 1, the normal motion
  ``dS`` that a camera accuracy ``dL`` reads as (eq. 13 and exact projection);
* Table 2: the camera accuracy ``dL`` each needs for a normal accuracy ``dS``;
* Table 3: per camera, its lens against the minimum of eq. 14, and ``dL = Z_c dl / f``
  at its nearest and farthest target on that line (the paper's column is headed
  "dS" but holds ``dL``; DESIGN.md s4).

``paper_compatible=True`` reproduces the paper's own numbers: its normal of slope
``x / 8F`` and, for the minimum focal length, the depth of the camera's farthest
target (by distance, which is one off the camera's plane); otherwise the true normal
and the largest depth, the one a lens must serve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.design.sensitivity import sensitivity

__all__ = ["CameraRow", "TargetRow", "design_tables"]


@dataclass(frozen=True)
class TargetRow:
    """One (target, camera) pair of Tables 1 and 2 (SI units)."""

    id: str
    camera: str
    radius_m: float
    xyz_m: tuple
    alpha_rad: float
    beta_rad: float
    depth_m: float
    off_plane_rad: float
    ds_per_dl: float
    ds_per_dl_eq13: float
    in_plane: bool


@dataclass(frozen=True)
class CameraRow:
    """One camera of Table 3 (SI units)."""

    id: str
    focal_length_m: float
    min_focal_length_m: float
    pixel_m: float
    radius_range_m: tuple
    dl_nearest_m: float
    dl_farthest_m: float


def design_tables(tel, *, paper_compatible=False, unit=None):
    """Rows of Tables 1-3 for every target and camera (or only one unit's).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    paper_compatible : bool
        Reproduce the paper's normal and minimum-focal-length rule.
    unit : int, optional
        Only this unit's cameras (1-based); by default every camera.

    Returns
    -------
    targets : list of TargetRow
        Every target each camera is responsible for; ``in_plane`` marks the rows of
        the paper's tables (targets in the camera's plane).
    cameras : list of CameraRow
    """
    tt = tel.target_table
    m = tel.measurement
    dl_budget = m.camera_accuracy_mm * 1e-3
    target_rows, camera_rows = [], []
    for mc in tel.cameras_mounted:
        if unit is not None and mc.unit != unit:
            continue
        idx = mc.targets
        if idx.size == 0:
            continue
        s = sensitivity(
            mc.camera, tt.xyz_m[idx], tel.focal_length_m, paper_compatible=paper_compatible
        )
        in_plane = np.abs(s.off_plane_rad) < np.radians(0.01)
        for k, i in enumerate(idx):
            target_rows.append(
                TargetRow(
                    id=tt.ids[i],
                    camera=mc.id,
                    radius_m=float(tt.radius_m[i]),
                    xyz_m=tuple(float(v) for v in tt.xyz_m[i]),
                    alpha_rad=float(s.alpha_rad[k]),
                    beta_rad=float(s.beta_rad[k]),
                    depth_m=float(s.depth_m[k]),
                    off_plane_rad=float(s.off_plane_rad[k]),
                    ds_per_dl=float(s.ds_per_dl[k]),
                    ds_per_dl_eq13=float(s.ds_per_dl_eq13[k]),
                    in_plane=bool(in_plane[k]),
                )
            )
        intr = mc.camera.intrinsics
        dl_px = intr.pixel_size_m * m.centroid_precision_px
        depth = s.depth_m if paper_compatible is False else s.depth_m[[np.argmax(s.range_m)]]
        plane = s.depth_m[in_plane] if in_plane.any() else s.depth_m
        camera_rows.append(
            CameraRow(
                id=mc.id,
                focal_length_m=intr.focal_length_m,
                min_focal_length_m=float(depth.max() * dl_px / dl_budget),
                pixel_m=intr.pixel_size_m,
                radius_range_m=tuple(mc.spec.radius_range_m),
                dl_nearest_m=float(plane.min() * dl_px / intr.focal_length_m),
                dl_farthest_m=float(plane.max() * dl_px / intr.focal_length_m),
            )
        )
    return target_rows, camera_rows
