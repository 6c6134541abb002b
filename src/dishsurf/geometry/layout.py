"""Panels, their corners (the actuators) and targets on the dish.

The reflector is tiled by rings of panels between boundary radii. Ring ``i`` lies
between ``boundaries[i]`` and ``boundaries[i + 1]`` and holds ``panels[i]`` panels of
equal azimuth width, starting at the layout's azimuth offset. Neighbouring panels
share their corners and each shared corner carries one actuator, so on boundary
``j`` there is one actuator at every azimuth where a panel of either adjacent ring
has a corner: ``max(panels[j - 1], panels[j])`` of them when the counts divide one
another (QTT: 4 x 32 + 4 x 64 + 13 x 128 = 2048).

Each panel's "upper-left" adjustment point (seeds/000 s3.2) is its corner on the
outer boundary at its start azimuth: the corner points at which the paper evaluates a
fitted surface, one per panel.

Azimuth ``phi`` is measured from +x toward +y (DESIGN.md s3); angles are radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import sag

__all__ = [
    "ActuatorPoints",
    "PanelLayout",
    "Panels",
    "TableActuators",
    "TableLayout",
    "TablePanels",
    "actuator_ids",
    "panel_pairs",
]


@dataclass(frozen=True)
class Panels:
    """One row per panel.

    Attributes
    ----------
    ring : (P,) int ndarray
    index_in_ring : (P,) int ndarray
    r_inner_m, r_outer_m : (P,) ndarray
    phi_start_rad, phi_end_rad : (P,) ndarray
        Azimuth span (end = start + width; may exceed 2 pi).
    corners : (P, 4) int ndarray
        Actuator indices of the corners: inner-start, inner-end, outer-end, outer-start.
    """

    ring: np.ndarray
    index_in_ring: np.ndarray
    r_inner_m: np.ndarray
    r_outer_m: np.ndarray
    phi_start_rad: np.ndarray
    phi_end_rad: np.ndarray
    corners: np.ndarray

    def __len__(self):
        return len(self.ring)

    @property
    def adjusters(self):
        """Actuator indices of each panel, one array per panel (here its four corners)."""
        return tuple(self.corners)


@dataclass(frozen=True)
class ActuatorPoints:
    """One row per actuator (shared panel corner).

    Attributes
    ----------
    boundary : (A,) int ndarray
        Index of the ring boundary it sits on (0 = innermost).
    radius_m, azimuth_rad : (A,) ndarray
    """

    boundary: np.ndarray
    radius_m: np.ndarray
    azimuth_rad: np.ndarray

    def __len__(self):
        return len(self.boundary)

    def xyz(self, focal_length_m):
        """Positions on the design surface, (A, 3) m."""
        x = self.radius_m * np.cos(self.azimuth_rad)
        y = self.radius_m * np.sin(self.azimuth_rad)
        return np.column_stack([x, y, sag(x, y, focal_length_m)])


@dataclass(frozen=True)
class PanelLayout:
    """Rings of panels.

    Parameters
    ----------
    boundaries_m : sequence of float
        R + 1 increasing boundary radii, m.
    panels_per_ring : sequence of int
        R panel counts; adjacent counts must divide one another so that corners are
        shared.
    azimuth_offset_rad : float
        Start azimuth of the first panel of every ring.
    """

    boundaries_m: tuple
    panels_per_ring: tuple
    azimuth_offset_rad: float = 0.0

    # Which rule made the layout: downstream code that needs rings asks this.
    kind = "rings"
    # Ring actuators take the telescope's one axis and one pair of limits.
    axis_kinds = None
    stroke_limits_m = None

    def __post_init__(self):
        b = np.asarray(self.boundaries_m, dtype=float)
        n = np.asarray(self.panels_per_ring)
        if b.ndim != 1 or len(b) < 2 or not np.all(np.diff(b) > 0) or b[0] < 0:
            raise InputError(
                f"panel boundaries must be at least two increasing radii >= 0 m, got {list(b)}"
            )
        if len(n) != len(b) - 1:
            raise InputError(
                f"{len(b)} panel boundaries need {len(b) - 1} panel counts, got {len(n)}"
            )
        if not all(int(k) == k and k >= 1 for k in n):
            raise InputError(f"panel counts must be whole numbers >= 1, got {list(n)}")
        for i in range(len(n) - 1):
            lo, hi = sorted((int(n[i]), int(n[i + 1])))
            if hi % lo:
                raise InputError(
                    f"rings {i} and {i + 1} have {n[i]} and {n[i + 1]} panels: one count must "
                    "divide the other so that panels share their corners"
                )

    @property
    def n_rings(self):
        """Number of rings."""
        return len(self.panels_per_ring)

    @cached_property
    def actuators(self):
        """The shared panel corners, boundary by boundary, in azimuth order."""
        counts = self._corners_per_boundary()
        boundary = np.repeat(np.arange(len(counts)), counts)
        k = np.concatenate([np.arange(c) for c in counts])
        azimuth = self.azimuth_offset_rad + 2 * np.pi * k / np.repeat(counts, counts)
        radius = np.asarray(self.boundaries_m, dtype=float)[boundary]
        return ActuatorPoints(boundary, radius, np.mod(azimuth, 2 * np.pi))

    def _corners_per_boundary(self):
        n = list(self.panels_per_ring)
        return np.array([max(n[max(j - 1, 0)], n[min(j, len(n) - 1)]) for j in range(len(n) + 1)])

    @cached_property
    def panels(self):
        """Every panel with its span and its four corner actuators."""
        counts = self._corners_per_boundary()
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rows = []
        for ring, n in enumerate(self.panels_per_ring):
            k = np.arange(n)
            inner_step = counts[ring] // n
            outer_step = counts[ring + 1] // n
            corners = np.column_stack(
                [
                    first[ring] + (k * inner_step) % counts[ring],
                    first[ring] + ((k + 1) * inner_step) % counts[ring],
                    first[ring + 1] + ((k + 1) * outer_step) % counts[ring + 1],
                    first[ring + 1] + (k * outer_step) % counts[ring + 1],
                ]
            )
            width = 2 * np.pi / n
            rows.append((np.full(n, ring), k, corners, self.azimuth_offset_rad + k * width, width))
        b = np.asarray(self.boundaries_m, dtype=float)
        ring = np.concatenate([r[0] for r in rows])
        start = np.concatenate([r[3] for r in rows])
        widths = np.concatenate([np.full(len(r[1]), r[4]) for r in rows])
        return Panels(
            ring=ring,
            index_in_ring=np.concatenate([r[1] for r in rows]),
            r_inner_m=b[ring],
            r_outer_m=b[ring + 1],
            phi_start_rad=start,
            phi_end_rad=start + widths,
            corners=np.concatenate([r[2] for r in rows]),
        )

    def corner_points(self, focal_length_m):
        """Each panel's upper-left adjustment point (outer boundary, start azimuth).

        Returns
        -------
        (P, 3) ndarray, m
            On the design surface, one per panel (seeds/000 s3.2).
        """
        p = self.panels
        x = p.r_outer_m * np.cos(p.phi_start_rad)
        y = p.r_outer_m * np.sin(p.phi_start_rad)
        return np.column_stack([x, y, sag(x, y, focal_length_m)])

    @cached_property
    def neighbour_pairs(self):
        """Pairs of actuators on one panel edge, (E, 2) int, each pair once (see
        :func:`panel_pairs`)."""
        return panel_pairs(self.panels.adjusters, np.ones(len(self.panels), dtype=bool))


# --------------------------------------------------------------------------------------
# Layouts given as tables (any panel shape, any number of adjusters per panel).


@dataclass(frozen=True, eq=False)
class TablePanels:
    """One row per panel of a table layout.

    Attributes
    ----------
    ids : tuple of str
        The observatory's panel ids.
    adjusters : tuple of int ndarray
        Actuator rows of each panel's adjusters (k >= 3 each). A bilinear panel's
        four are ordered inner-start, inner-end, outer-end, outer-start.
    sector : (P,) bool ndarray
        The outline is a ring sector (``r_inner_m`` ... ``phi_end_rad``), else a
        polygon (``outline_m``).
    r_inner_m, r_outer_m, phi_start_rad, phi_end_rad : (P,) ndarray
        The sector (NaN for polygons); ``phi_end > phi_start``, may exceed 2 pi.
    outline_m : tuple of (m, 2) ndarray
        Each panel's outline in the aperture plane (a sector's is sampled along its
        arcs), counter-clockwise.
    bilinear : (P,) bool ndarray
        Sector with exactly four adjusters at its corners: the bilinear model.
    """

    ids: tuple
    adjusters: tuple
    sector: np.ndarray
    r_inner_m: np.ndarray
    r_outer_m: np.ndarray
    phi_start_rad: np.ndarray
    phi_end_rad: np.ndarray
    outline_m: tuple
    bilinear: np.ndarray

    def __len__(self):
        return len(self.ids)

    @cached_property
    def centre_m(self):
        """Centroid of each outline's vertices, (P, 2) m."""
        return np.array([o.mean(axis=0) for o in self.outline_m])

    @cached_property
    def extent_m(self):
        """Largest distance from a panel's centre to its outline, (P,) m."""
        return np.array(
            [
                np.max(np.hypot(*(o - c).T))
                for o, c in zip(self.outline_m, self.centre_m, strict=True)
            ]
        )


@dataclass(frozen=True, eq=False)
class TableActuators:
    """One row per actuator of a table layout.

    Attributes
    ----------
    ids : tuple of str
        The observatory's actuator ids.
    radius_m, azimuth_rad : (A,) ndarray
        Position in the aperture plane (azimuth in [0, 2 pi)).
    boundary : (A,) int ndarray
        -1: a table layout has no ring boundaries.
    """

    ids: tuple
    radius_m: np.ndarray
    azimuth_rad: np.ndarray
    boundary: np.ndarray

    def __len__(self):
        return len(self.ids)

    def xyz(self, focal_length_m):
        """Positions on the design surface, (A, 3) m."""
        x = self.radius_m * np.cos(self.azimuth_rad)
        y = self.radius_m * np.sin(self.azimuth_rad)
        return np.column_stack([x, y, sag(x, y, focal_length_m)])


@dataclass(frozen=True, eq=False)
class TableLayout:
    """Panels and actuators given as tables (:mod:`dishsurf.geometry.layout_tables`).

    Attributes
    ----------
    panels : TablePanels
    actuators : TableActuators
    axis_kinds : tuple of str
        ``"normal"`` or ``"axial"`` per actuator.
    stroke_limits_m : tuple of two (A,) ndarray
        ``(low, high)`` travel of each actuator, m.
    """

    panels: TablePanels
    actuators: TableActuators
    axis_kinds: tuple
    stroke_limits_m: tuple

    kind = "tables"

    @property
    def actuator_ids(self):
        """The observatory's actuator ids."""
        return self.actuators.ids

    @cached_property
    def neighbour_pairs(self):
        """Pairs of actuators that adjust one panel, (E, 2) int, each pair once (see
        :func:`panel_pairs`)."""
        return panel_pairs(self.panels.adjusters, self.panels.bilinear)


def panel_pairs(adjusters, bilinear):
    """The actuator pairs whose difference bends or strains a panel.

    Neighbours are found through the panels, not through distances: two actuators
    are neighbours when they adjust one panel. A bilinear panel (four adjusters at the
    corners of a ring sector, in the order inner-start, inner-end, outer-end,
    outer-start) pairs each corner with the next one round its edges, as the ring
    rule does; any other panel pairs every two of its adjusters, since they all hold
    one plate. Actuators of different panels that share none are never neighbours
    (a step between panels that sit on their own adjusters strains neither).

    Parameters
    ----------
    adjusters : sequence of int ndarray
        Actuator rows of each panel's adjusters.
    bilinear : (P,) bool array_like
        Which panels pair round their edges only.

    Returns
    -------
    (E, 2) int ndarray
        Sorted within a row (smaller index first), rows sorted and unique; a pair of
        one actuator with itself (a ring of one panel) left out.

    Examples
    --------
    >>> panel_pairs([np.array([0, 1, 2, 3])], [True]).tolist()
    [[0, 1], [0, 3], [1, 2], [2, 3]]
    >>> len(panel_pairs([np.array([0, 1, 2, 3])], [False]))
    6
    """
    parts = [np.zeros((0, 2), dtype=int)]
    for adj, edges_only in zip(adjusters, bilinear, strict=True):
        adj = np.asarray(adj, dtype=int)
        if edges_only:
            parts.append(np.column_stack([adj, np.roll(adj, -1)]))
        else:
            i, j = np.triu_indices(len(adj), 1)
            parts.append(np.column_stack([adj[i], adj[j]]))
    pairs = np.unique(np.sort(np.concatenate(parts), axis=1), axis=0)
    return pairs[pairs[:, 0] != pairs[:, 1]]


def actuator_ids(layout):
    """``B<boundary:02d>-<index:03d>`` for every actuator of a ring layout; a table
    layout's own ids.

    Parameters
    ----------
    layout : PanelLayout or TableLayout
        The panels and their actuators.

    Returns
    -------
    tuple of str
    """
    own = getattr(layout, "actuator_ids", None)
    if own is not None:
        return tuple(own)
    boundary = np.asarray(layout.actuators.boundary)
    first = np.searchsorted(boundary, boundary)  # actuators are stored boundary by boundary
    index = np.arange(len(boundary)) - first
    return tuple(f"B{b:02d}-{k:03d}" for b, k in zip(boundary, index, strict=True))
