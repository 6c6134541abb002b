"""Simulated terrestrial-laser-scanner clouds of a paraboloid section, with their truth.

A scanner at a station (on the feed arm near the focus, on a mast at the rim, or on the
ground in front of the dish) sweeps an angular grid over an on- or off-axis section of
a parent paraboloid. Each beam hits the section (or nothing: a miss, a back face, a
shadow); its range carries noise that grows with range and incidence, a scale error and
an offset. Beams whose footprint straddles a panel gap or the rim return a *mixed
pixel*: a range between the panel and what lies behind it. Other structures (feed arm,
legs, ground) return clusters of points metres off the surface. Several stations are
registered into the frame of the first, which is the frame of the written cloud.

The dish frame is that of DESIGN.md s3: vertex at the origin, +z toward the focus,
``z = (x^2 + y^2) / 4F``; the aperture is the circle of ``diameter_m`` centred
``offset_m`` from the parent axis along +x.

Noise model (per beam, range r, incidence i between the beam and the surface normal)::

    sigma_range = range_noise_m * (1 + r / noise_range_m) / sqrt(cos i)
    measured range = (1 + range_scale) * r + range_offset_m + N(0, sigma_range)

so the component along the normal is ``range_noise_m * (1 + r / noise_range_m) *
sqrt(cos i)``: a beam at grazing incidence is noisier in range but sees less of it
along the normal.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from dishsurf.errors import InputError
from dishsurf.geometry.frames import DishPose, axis_angles
from dishsurf.geometry.paraboloid import normal_distance, sag

__all__ = [
    "KINDS",
    "STATION_KINDS",
    "ScanCloud",
    "Station",
    "StationScan",
    "random_station",
    "scan_cloud",
    "station_scans",
    "write_scan",
    "write_station_scans",
]

STATION_KINDS = ("feed-arm", "rim", "ground")
# What each point is, by its code in ScanCloud.kind.
KINDS = ("surface", "mixed-pixel", "structure")
SURFACE, MIXED, STRUCTURE = 0, 1, 2

# The largest angle of the sweep from the station's look direction: a scanner's field
# of view is wide, but not a full sphere in one grid without a singular pole.
_MAX_SWEEP_RAD = np.radians(80.0)
_MIN_RANGE_M = 1.5  # scanners return nothing closer


@dataclass(frozen=True)
class Station:
    """A scanner placement, in the dish frame.

    Attributes
    ----------
    kind : str
        One of :data:`STATION_KINDS`.
    position_m : (3,) ndarray
        The scanner's origin in the dish frame, m.
    rotation : (3, 3) ndarray
        Columns are the scanner's x, y, z axes in the dish frame (any pose).
    """

    kind: str
    position_m: np.ndarray
    rotation: np.ndarray

    def as_dict(self):
        """The station for a truth file (m, dimensionless)."""
        return {
            "kind": self.kind,
            "position_dish_m": self.position_m.tolist(),
            "rotation_scanner_to_dish": self.rotation.tolist(),
        }


@dataclass(frozen=True)
class ScanCloud:
    """A simulated scanner cloud in the frame of the first station, and its truth.

    Attributes
    ----------
    points_m : (N, 3) ndarray
        Measured points in the first station's scanner frame, m.
    pose : DishPose
        The true dish frame in that frame (the rotation about the axis, which a
        paraboloid of revolution does not see, is not kept).
    focal_length_m : float
        The parent paraboloid's focal length.
    focal_length_scanned_m : float
        The focal length the cloud shows: ``focal_length_m * (1 + range_scale)`` (a
        scale about the station maps a paraboloid onto one of scaled F; a range
        offset is not a similarity and is left out).
    kind : (N,) int ndarray
        Index into :data:`KINDS` of each point.
    station : (N,) int ndarray
        Which station measured it.
    offset_m : (N,) ndarray
        Its true orthogonal distance from the surface before noise, m (0 on the
        surface, positive toward the focus).
    outlier : (N,) bool ndarray
        ``|offset_m| > outlier_threshold_m``: points a fit should reject.
    normal_noise_m : (N,) ndarray
        The range noise of each point projected on the surface normal, m.
    stations : tuple of Station
    settings : dict
        The arguments of :func:`scan_cloud` (SI units).
    """

    points_m: np.ndarray
    pose: DishPose
    focal_length_m: float
    focal_length_scanned_m: float
    kind: np.ndarray
    station: np.ndarray
    offset_m: np.ndarray
    outlier: np.ndarray
    normal_noise_m: np.ndarray
    stations: tuple
    settings: dict = field(default_factory=dict)

    @property
    def surface(self):
        """(N,) bool: the points on the surface (not mixed pixels, not structures)."""
        return self.kind == SURFACE

    def truth_document(self):
        """The truth beside a written cloud: pose, F, stations and per-point labels."""
        return {
            "format": "dishsurf-scan-truth/1",
            "note": (
                "points are in the first station's scanner frame; the dish frame has its "
                "vertex at the origin and +z toward the focus; offset_m is each point's "
                "orthogonal distance from the surface before noise, positive toward the "
                "focus; outlier = |offset_m| > outlier_threshold_m"
            ),
            "focal_length_m": self.focal_length_m,
            "focal_length_scanned_m": self.focal_length_scanned_m,
            "rotation_x_rad": self.pose.rotation_x_rad,
            "rotation_y_rad": self.pose.rotation_y_rad,
            "vertex_m": self.pose.translation_m.tolist(),
            "axis": self.pose.axis.tolist(),
            "settings": self.settings,
            "stations": [s.as_dict() for s in self.stations],
            "n_points": len(self.points_m),
            "n_outliers": int(self.outlier.sum()),
            "kinds": list(KINDS),
            "kind": self.kind.tolist(),
            "station": self.station.tolist(),
            "outlier": self.outlier.astype(int).tolist(),
            "offset_m": np.round(self.offset_m, 6).tolist(),
            "normal_noise_m": np.round(self.normal_noise_m, 7).tolist(),
        }


def _aperture_point(focal_length_m, offset_m, diameter_m, radius_fraction, phi):
    x = offset_m + radius_fraction * diameter_m / 2 * np.cos(phi)
    y = radius_fraction * diameter_m / 2 * np.sin(phi)
    return np.array([x, y, sag(x, y, focal_length_m)])


def random_station(kind, *, focal_length_m, offset_m, diameter_m, rng):
    """A scanner placement of this kind, with a random position nearby and a random pose.

    ``feed-arm``: within a few metres of the parent focus. ``rim``: on a 3-8 m mast at
    the rim, at a random azimuth. ``ground``: in front of the dish, 0.8-1.3 apertures
    from its centre toward the focus, turned up to 20 deg aside.

    Parameters
    ----------
    kind : str
        One of :data:`STATION_KINDS`.
    focal_length_m, offset_m, diameter_m : float
        The parent paraboloid and the section (see :func:`scan_cloud`).
    rng : numpy.random.Generator
        Source of the position and pose.

    Returns
    -------
    Station
    """
    f = focal_length_m
    centre = _aperture_point(f, offset_m, diameter_m, 0.0, 0.0)
    if kind == "feed-arm":
        position = np.array([0.0, 0.0, f]) + rng.normal(0.0, 2.0, 3)
    elif kind == "rim":
        rim = _aperture_point(f, offset_m, diameter_m, 1.0, rng.uniform(0, 2 * np.pi))
        position = rim + [0.0, 0.0, rng.uniform(3.0, 8.0)]
    elif kind == "ground":
        toward = np.array([0.0, 0.0, f]) - centre
        toward /= np.linalg.norm(toward)
        turn = Rotation.from_rotvec(rng.normal(0.0, 1.0, 3) * np.radians(20.0) / np.sqrt(3))
        position = centre + turn.apply(toward) * rng.uniform(0.8, 1.3) * diameter_m
    else:
        raise InputError(
            f"unknown station kind {kind!r}; expected one of {', '.join(STATION_KINDS)}"
        )
    rotation = Rotation.random(random_state=rng).as_matrix()
    return Station(kind, position, rotation)


def _intersect(origin, directions, focal_length_m, offset_m, diameter_m):
    """Range to the first aperture hit of each ray, NaN for a miss or a back face."""
    f = focal_length_m
    d = directions
    s = origin
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (s[0] * d[:, 0] + s[1] * d[:, 1]) - 4 * f * d[:, 2]
    c = s[0] ** 2 + s[1] ** 2 - 4 * f * s[2]
    disc = b * b - 4 * a * c
    ok = disc >= 0
    root = np.sqrt(np.where(ok, disc, 0.0))
    # The stable pair of roots: no cancellation, and a ray along the axis (a = 0) works.
    q = -0.5 * (b + np.copysign(root, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.sort(np.column_stack([q / a, c / q]), axis=1)
    out = np.full(len(d), np.nan)
    pending = ok.copy()
    for k in range(2):
        tk = t[:, k]
        hit = s + tk[:, None] * d
        inside = (hit[:, 0] - offset_m) ** 2 + hit[:, 1] ** 2 <= (diameter_m / 2) ** 2
        first = pending & np.isfinite(tk) & (tk > _MIN_RANGE_M) & inside
        # The panel is opaque: the first aperture hit is what the beam sees; from
        # behind (the convex side) it is the back of a panel, not the surface.
        normal_z = d[:, 2] - (hit[:, 0] * d[:, 0] + hit[:, 1] * d[:, 1]) / (2 * f)
        out[first & (normal_z < 0)] = tk[first & (normal_z < 0)]
        pending &= ~first
    return out


def _look_frame(origin, target):
    """Rotation whose x axis points from ``origin`` to ``target`` (columns in the dish frame)."""
    x = target - origin
    x /= np.linalg.norm(x)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def _grid_directions(look, u_range, v_range, step):
    u = np.arange(u_range[0], u_range[1], step)
    v = np.arange(v_range[0], v_range[1], step)
    uu, vv = np.meshgrid(u, v)
    uu, vv = uu.ravel(), vv.ravel()
    local = np.column_stack([np.cos(vv) * np.cos(uu), np.cos(vv) * np.sin(uu), np.sin(vv)])
    return local @ look.T


def _sweep(station, n_points, section, rng):
    """Directions of an angular grid over the section from the station, about n hits."""
    f, offset, diameter = section
    samples = np.array(
        [
            _aperture_point(f, offset, diameter, np.sqrt(q), phi)
            for q, phi in rng.uniform([0, 0], [1, 2 * np.pi], (400, 2))
        ]
    )
    look = _look_frame(station.position_m, samples.mean(axis=0))
    rel = (samples - station.position_m) @ look
    u = np.arctan2(rel[:, 1], rel[:, 0])
    v = np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))
    margin = 0.02
    u_range = np.clip([u.min() - margin, u.max() + margin], -_MAX_SWEEP_RAD, _MAX_SWEEP_RAD)
    v_range = np.clip([v.min() - margin, v.max() + margin], -_MAX_SWEEP_RAD, _MAX_SWEEP_RAD)
    step = np.sqrt(np.ptp(u_range) * np.ptp(v_range) / (4 * n_points))
    for _ in range(3):
        d = _grid_directions(look, u_range, v_range, step)
        hits = np.count_nonzero(np.isfinite(_intersect(station.position_m, d, *section)))
        if hits == 0:
            raise InputError(f"the {station.kind} station at {station.position_m} sees no surface")
        step *= np.sqrt(hits / n_points)
    return _grid_directions(look, u_range, v_range, step)


def _shadowed(origin, directions, ranges, occluders):
    """Beams that pass through an occluding sphere before they reach the surface."""
    out = np.zeros(len(directions), dtype=bool)
    for centre, radius in occluders:
        rel = centre - origin
        along = directions @ rel
        miss2 = rel @ rel - along**2
        out |= (miss2 < radius**2) & (along > 0) & (along < ranges)
    return out


def _edge_distance(hit, offset_m, diameter_m, panel_m):
    """Distance of each hit from the nearest panel gap (a square grid) or the rim, m."""
    gx = np.abs((hit[:, 0] + panel_m / 2) % panel_m - panel_m / 2)
    gy = np.abs((hit[:, 1] + panel_m / 2) % panel_m - panel_m / 2)
    rim = diameter_m / 2 - np.hypot(hit[:, 0] - offset_m, hit[:, 1])
    gap = np.minimum(gx, gy)
    return gap, rim


def _structures(n, section, rng):
    """Returns of other structures: clusters 5-70 m off the surface, in the dish frame.

    Most (60 %) lie in one tight cluster near the parent axis, where feed legs and the
    receiver room sit; the rest in two looser clusters above random aperture points.
    """
    f, offset, diameter = section
    if n == 0:
        return np.zeros((0, 3))
    counts = [round(0.6 * n)]
    counts.append((n - counts[0]) // 2)
    counts.append(n - sum(counts))
    blocks = []
    for k, m in enumerate(counts):
        size = rng.uniform(0.2, 0.6) if k == 0 else rng.uniform(0.5, 2.0)
        if k == 0:
            centre = np.array([*rng.uniform(-3, 3, 2), rng.uniform(55.0, 70.0)])
        else:
            p = _aperture_point(f, offset, diameter, np.sqrt(rng.uniform()), rng.uniform(0, 6.3))
            normal = np.array([-p[0] / (2 * f), -p[1] / (2 * f), 1.0])
            normal /= np.linalg.norm(normal)
            side = 1.0 if rng.uniform() < 0.7 else -1.0
            centre = p + side * normal * rng.uniform(5.0 + 3 * size, 70.0)
        blocks.append(centre + rng.normal(0.0, size, (m, 3)))
    return np.vstack(blocks)


def scan_cloud(
    *,
    focal_length_m=60.0,
    offset_m=54.0,
    diameter_m=100.0,
    stations=("feed-arm",),
    n_points=56_000,
    range_noise_m=1e-3,
    noise_range_m=100.0,
    range_scale=0.0,
    range_offset_m=0.0,
    panel_m=2.5,
    footprint_m=3e-3,
    divergence_rad=0.3e-3,
    mixed_probability=0.5,
    gap_depth_m=0.6,
    structure_fraction=0.02,
    n_shadows=3,
    outlier_threshold_m=0.01,
    seed=0,
):
    """Simulate a terrestrial-laser-scanner cloud of a paraboloid section.

    Parameters
    ----------
    focal_length_m : float
        Parent paraboloid's focal length, m.
    offset_m : float
        Aperture centre's distance from the parent axis (along dish +x), m; 0 on axis.
    diameter_m : float
        Aperture diameter, m.
    stations : sequence of str or Station
        Scanner stations (kinds of :data:`STATION_KINDS`, placed by
        :func:`random_station`, or given). The cloud is in the first one's frame.
    n_points : int
        About how many surface points in all, split evenly over the stations.
    range_noise_m, noise_range_m : float
        Range noise at zero range, m, and the range over which it doubles, m (see the
        module docstring).
    range_scale, range_offset_m : float
        Range scale error (dimensionless) and offset (m) of every return.
    panel_m : float
        Panel size of the square panel grid, m: its gaps make mixed pixels.
    footprint_m, divergence_rad : float
        Beam footprint at the exit, m, and its growth with range, rad.
    mixed_probability : float
        Chance that a beam whose footprint straddles a gap or the rim is mixed.
    gap_depth_m : float
        Depth behind a panel gap of what a mixed beam also sees (the backup
        structure), m; behind the rim it is 2-30 m.
    structure_fraction : float
        Returns of other structures, as a fraction of the surface points.
    n_shadows : int
        Occluding spheres (feed legs, cables) between each station and the surface.
    outlier_threshold_m : float
        A point farther than this from the surface is flagged an outlier, m.
    seed : int
        Seed of every random choice.

    Returns
    -------
    ScanCloud

    Examples
    --------
    >>> cloud = scan_cloud(n_points=3000, seed=1)
    >>> bool(2500 < cloud.surface.sum() < 3500), cloud.focal_length_m
    (True, 60.0)
    """
    _check(focal_length_m, offset_m, diameter_m, n_points, structure_fraction)
    settings = {k: v for k, v in locals().items() if k != "stations"}
    rng = np.random.default_rng(seed)
    section = (float(focal_length_m), float(offset_m), float(diameter_m))
    placed = [
        s
        if isinstance(s, Station)
        else random_station(
            s, focal_length_m=focal_length_m, offset_m=offset_m, diameter_m=diameter_m, rng=rng
        )
        for s in stations
    ]
    if not placed:
        raise InputError("no station: give at least one (feed-arm, rim or ground)")
    blocks = [
        _scan_from(st, k, n_points // len(placed), section, settings, rng)
        for k, st in enumerate(placed)
    ]
    dish = np.vstack([b[0] for b in blocks])
    kind = np.concatenate([b[1] for b in blocks])
    station = np.concatenate([b[2] for b in blocks])
    clean = np.vstack([b[3] for b in blocks])
    noise_n = np.concatenate([b[4] for b in blocks])
    n_struct = round(structure_fraction * np.count_nonzero(kind == SURFACE))
    struct = _structures(n_struct, section, rng)
    dish = np.vstack([dish, struct])
    clean = np.vstack([clean, struct])
    kind = np.concatenate([kind, np.full(n_struct, STRUCTURE)])
    station = np.concatenate([station, rng.integers(0, len(placed), n_struct)])
    noise_n = np.concatenate([noise_n, np.zeros(n_struct)])
    offset = normal_distance(clean, focal_length_m)
    offset[kind == SURFACE] = 0.0  # exactly on the surface, to rounding
    first = placed[0]
    scanner = (dish - first.position_m) @ first.rotation
    # The true dish frame in the scanner frame: X_scan = R^T X_dish - R^T S.
    axis = first.rotation.T @ [0.0, 0.0, 1.0]
    pose = DishPose(*axis_angles(axis), -first.rotation.T @ first.position_m)
    order = rng.permutation(len(scanner))  # a file in no telling order
    return ScanCloud(
        points_m=scanner[order],
        pose=pose,
        focal_length_m=float(focal_length_m),
        focal_length_scanned_m=float(focal_length_m * (1.0 + range_scale)),
        kind=kind[order],
        station=station[order],
        offset_m=offset[order],
        outlier=np.abs(offset[order]) > outlier_threshold_m,
        normal_noise_m=noise_n[order],
        stations=tuple(placed),
        settings=settings,
    )


def _check(focal_length_m, offset_m, diameter_m, n_points, structure_fraction):
    for name, v in (("focal length", focal_length_m), ("aperture diameter", diameter_m)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"the {name} must be a positive number of metres, got {v}")
    if not (np.isfinite(offset_m) and offset_m >= 0):
        raise InputError(f"the aperture offset must be >= 0 m, got {offset_m}")
    if not (isinstance(n_points, int | np.integer) and n_points >= 100):
        raise InputError(f"the number of points must be an integer >= 100, got {n_points}")
    if not 0 <= structure_fraction < 1:
        raise InputError(f"the structure fraction must be in [0, 1), got {structure_fraction}")


def _scan_from(station, index, n_points, section, s, rng):
    """One station's returns in the dish frame: points, kind, clean points, normal noise."""
    f, offset, diameter = section
    d = _sweep(station, n_points, section, rng)
    rng_true = _intersect(station.position_m, d, *section)
    seen = np.isfinite(rng_true)
    d, rng_true = d[seen], rng_true[seen]
    hit = station.position_m + rng_true[:, None] * d
    # Occluders sit on random beams, 30-80 % of the way to the surface.
    pick = rng.integers(0, len(d), s["n_shadows"])
    occluders = [
        (station.position_m + rng.uniform(0.3, 0.8) * rng_true[k] * d[k], rng.uniform(0.3, 1.5))
        for k in pick
    ]
    keep = ~_shadowed(station.position_m, d, rng_true, occluders)
    d, rng_true, hit = d[keep], rng_true[keep], hit[keep]
    normal = np.column_stack([-hit[:, 0] / (2 * f), -hit[:, 1] / (2 * f), np.ones(len(hit))])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    cos_i = np.clip(-np.einsum("ij,ij->i", d, normal), 1e-3, 1.0)
    # Mixed pixels: the footprint straddles a gap (backup structure behind) or the rim
    # (whatever lies far behind the dish).
    half_footprint = 0.5 * (s["footprint_m"] + s["divergence_rad"] * rng_true)
    gap, rim = _edge_distance(hit, offset, diameter, s["panel_m"])
    near_gap = gap * cos_i < half_footprint
    near_rim = rim * cos_i < half_footprint
    mixed = (near_gap | near_rim) & (rng.uniform(size=len(d)) < s["mixed_probability"])
    depth = np.where(near_rim, rng.uniform(2.0, 30.0, len(d)), s["gap_depth_m"])
    extra = np.where(mixed, rng.uniform(0.0, 1.0, len(d)) * depth, 0.0)
    sigma = s["range_noise_m"] * (1 + rng_true / s["noise_range_m"]) / np.sqrt(cos_i)
    noise = rng.normal(0.0, 1.0, len(d)) * sigma
    measured = (1 + s["range_scale"]) * (rng_true + extra) + s["range_offset_m"] + noise
    clean = station.position_m + (rng_true + extra)[:, None] * d
    points = station.position_m + measured[:, None] * d
    kind = np.where(mixed, MIXED, SURFACE)
    noise_normal = np.where(mixed, 0.0, -noise * cos_i)
    return points, kind, np.full(len(d), index), clean, noise_normal


def write_scan(cloud, path):
    """Write the cloud as CSV (header ``x,y,z``, m) and its truth beside it.

    Parameters
    ----------
    cloud : ScanCloud
        The simulated cloud.
    path : pathlib.Path
        The CSV; the truth goes to ``<stem>.truth.json`` in the same folder.

    Returns
    -------
    pathlib.Path
        The truth file.
    """
    from dishsurf.io.atomic import atomic_path

    truth = path.with_name(path.stem + ".truth.json")
    with atomic_path(path, option="--out") as tmp:
        np.savetxt(tmp, cloud.points_m, fmt="%.6f", delimiter=",", header="x,y,z", comments="")
    with atomic_path(truth, option="--out") as tmp:
        tmp.write_text(json.dumps(cloud.truth_document()))
    return truth


@dataclass(frozen=True)
class StationScan:
    """One station's returns and target centres, in that station's own frame.

    Attributes
    ----------
    points_m : (N, 3) ndarray
        The station's points, its scanner frame, m.
    target_ids : tuple of str
        The targets it saw.
    target_xyz_m : (T, 3) ndarray
        Their measured centres, its scanner frame, m.
    target_sigma_m : (T,) ndarray
        The isotropic 1-sigma drawn for each centre, m.
    """

    points_m: np.ndarray
    target_ids: tuple
    target_xyz_m: np.ndarray
    target_sigma_m: np.ndarray


def _target_positions(settings, n_targets, rng):
    """Sphere-target centres on the section: two thirds near the rim, a third inside."""
    f, offset, diameter = (settings[k] for k in ("focal_length_m", "offset_m", "diameter_m"))
    n_rim = (2 * n_targets + 2) // 3
    fraction = np.r_[np.full(n_rim, 0.9), np.full(n_targets - n_rim, 0.45)]
    phi = rng.uniform(0, 2 * np.pi, n_targets)
    pts = np.array(
        [_aperture_point(f, offset, diameter, a, b) for a, b in zip(fraction, phi, strict=True)]
    )
    # The sphere's centre sits 70 mm in front of the panel, along +z near enough.
    return pts + [0.0, 0.0, 0.07]


def station_scans(cloud, *, n_targets=12, target_sigma_m=0.3e-3, miss_probability=0.15, seed=0):
    """Split a cloud into its stations' own frames, with the targets each one measured.

    The cloud's stations were registered perfectly into the first's frame by the
    simulation; a real scanner gives each station's cloud in its own frame, tied by
    targets seen from several stations. Each station measures each target (a sphere's
    fitted centre) with isotropic noise ``target_sigma_m * (1 + range / 100 m)``,
    and misses it with ``miss_probability`` (kept when that would leave it fewer than
    four).

    Parameters
    ----------
    cloud : ScanCloud
        A cloud from :func:`scan_cloud`.
    n_targets : int
        Targets placed on the section (at least 4).
    target_sigma_m : float
        Centre noise at zero range, m.
    miss_probability : float
        Chance that a station does not see a given target.
    seed : int
        Seed of the placement and the noise.

    Returns
    -------
    targets_dish_m : (n_targets, 3) ndarray
        The true centres in the dish frame.
    scans : list of StationScan
    """
    if n_targets < 4:
        raise InputError(f"registration needs at least 4 targets, got {n_targets}")
    rng = np.random.default_rng(seed)
    truth = _target_positions(cloud.settings, n_targets, rng)
    ids = [f"T{i + 1:02d}" for i in range(n_targets)]
    first = cloud.stations[0]
    dish = cloud.points_m @ first.rotation.T + first.position_m
    scans = []
    for k, st in enumerate(cloud.stations):
        seen = rng.uniform(size=n_targets) >= miss_probability
        if seen.sum() < 4:
            seen[rng.permutation(n_targets)[:4]] = True
        local = (truth[seen] - st.position_m) @ st.rotation
        sigma = target_sigma_m * (1 + np.linalg.norm(local, axis=1) / 100.0)
        scans.append(
            StationScan(
                points_m=(dish[cloud.station == k] - st.position_m) @ st.rotation,
                target_ids=tuple(np.array(ids)[seen]),
                target_xyz_m=local + rng.normal(0.0, 1.0, local.shape) * sigma[:, None],
                target_sigma_m=sigma,
            )
        )
    return truth, scans


def write_station_scans(scans, path):
    """Write each station's cloud and its targets beside the combined cloud.

    Station k (1-based) goes to ``<stem>.station<k>.csv`` (header ``x,y,z``, m) and
    ``<stem>.station<k>.targets.csv`` (a survey file: ``# unit: mm``,
    ``id,x,y,z,sigma``).

    Parameters
    ----------
    scans : list of StationScan
        From :func:`station_scans`.
    path : pathlib.Path
        The combined cloud's path.

    Returns
    -------
    list of (pathlib.Path, pathlib.Path)
        Each station's cloud and target file.
    """
    from dishsurf.io.atomic import atomic_path, write_text

    written = []
    for k, scan in enumerate(scans, start=1):
        cloud_path = path.with_name(f"{path.stem}.station{k}.csv")
        targets_path = path.with_name(f"{path.stem}.station{k}.targets.csv")
        with atomic_path(cloud_path, option="--out") as tmp:
            np.savetxt(tmp, scan.points_m, fmt="%.6f", delimiter=",", header="x,y,z", comments="")
        rows = ["# unit: mm", "id,x,y,z,sigma"] + [
            f"{q},{x * 1e3:.4f},{y * 1e3:.4f},{z * 1e3:.4f},{s * 1e3:.4f}"
            for q, (x, y, z), s in zip(
                scan.target_ids, scan.target_xyz_m, scan.target_sigma_m, strict=True
            )
        ]
        write_text(targets_path, "\n".join(rows) + "\n", option="--out")
        written.append((cloud_path, targets_path))
    return written
