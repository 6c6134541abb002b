"""The error at the actuators against the number of targets, through the whole pipeline.

:mod:`dishsurf.design.target_count` answers the paper's Fig. 3 question at design level:
Gaussian noise on the normal, a linear fit, no cameras. This module asks it of the
software that will run: camera frames are rendered for a reference and a deformed
epoch with a known 3-D truth, every camera's readings are taken once
(:func:`dishsurf.photogrammetry.epoch.target_displacements`), and
:func:`dishsurf.pipeline.measure_epoch` solves the surface from a subset of them for
each target count. The error is the measured normal deviation at the actuators against
the truth after the same best-fit paraboloid
(:func:`dishsurf.pipeline.truth_after_best_fit`).

Truth (one *draw*)
    As ``dishsurf demo``: the gravity of the simulated true structure
    (:func:`dishsurf.simulate.truth.true_structure`: other shape tables, seed and a
    30 % shape error than the model the solver fits) at ``elevation_deg`` against the
    rigging elevation, 0.05 mm RMS in-surface motion (20 m correlation length), a rigid
    shift of the dish relative to the hub (0.3 mm lateral, 1 mm axial, 2 arcsec about x),
    camera drift (1 arcsec per axis, 10 ppm scale, 1 sigma) and centroid noise. Each draw
    has its own true structure (seed ``1 + draw + 1000 seed``: the demo's for the first
    draw of seed 0, never the model's 0) and its own in-surface field, drift and noise
    (seeded by ``[seed, draw]``). Each draw records how much of its truth lies outside
    the solver's basis at the actuators (:func:`dishsurf.simulate.truth.outside_basis`).
Subsets (one *trial*)
    What a designer would leave out, so that the targets kept stay spread over the dish:

    ``rings`` (the default)
        Every ring of targets (one radius of the rule, or one radius to 1 cm in a target
        table) keeps its share of the count (largest remainder), evenly spaced in azimuth:
        ``k`` of a ring's ``n`` targets (sorted by azimuth) are numbers
        ``floor((j + p) n / k)``, ``j = 0 .. k - 1``. The phase ``p`` of ring ``i`` is
        ``frac(t / trials + 0.618 i)`` in trial ``t``: ring after ring the kept targets
        move on by the golden ratio of a step, so that they do not all sit on the same
        radial lines (for the QTT, 160 targets keep every camera at least one target,
        20 targets sit on 20 different lines). A table layout's panels need not lie
        in rings (a grid of panels puts its targets on many radii, a few each): its
        radii share the count by systematic rounding with the trial's phase, which
        spreads the extra targets over all radii instead of giving them to the inner
        ones.
    ``lines``
        Whole radial lines, evenly spaced in azimuth: ``L = count / (targets per line)``
        of the ``n`` lines, numbers ``floor((j + t / trials) n / L)``. The cameras of the
        lines left out are not needed: this is the rule that saves cameras.

    The full set is one subset whatever the trial; repeated subsets are measured once.
Per run (a count, a draw and a trial)
    RMS over the actuators of (measured - true) normal deviation, over all of them, over
    those inside the target annulus (radius between the innermost and the outermost
    target) and those outside it; the RMS and the median of the reported 1-sigma over
    the actuators; whether the image-space solve left modes undetermined
    (:class:`~dishsurf.errors.DishsurfWarning`), or failed.
Headline
    Over the runs of a count: the median and the spread (smallest and largest; there are
    few runs).

The readings are taken once per draw, so a study costs a render and a target stage per
draw and one image-space solve (about 0.5 s for the QTT) per distinct subset.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from dishsurf.errors import DishsurfWarning, FitError, InputError
from dishsurf.validate import positive_int

__all__ = [
    "GOAL_RMS_M",
    "RULES",
    "PipelineCountStudy",
    "SimulatedDraw",
    "check_counts",
    "default_counts",
    "design_level_study",
    "pipeline_count_study",
    "simulate_draws",
    "subset_ids",
]

RULES = ("rings", "lines")
# The goal for the error at the actuators after the best-fit paraboloid (the part-2
# issue; tests/test_pipeline.py holds the full set to it).
GOAL_RMS_M = 0.03e-3
# Fractions of the full set that the default counts take (for the QTT's 320 targets:
# 20, 40, 80, 160, 240, 320): a factor of two apart down to one target in sixteen.
_DEFAULT_FRACTIONS = (1 / 16, 1 / 8, 1 / 4, 1 / 2, 3 / 4, 1.0)
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
# Targets of a table (no rule) within this of one radius form one ring.
_RING_TOLERANCE_M = 0.01


# --------------------------------------------------------------------------------------
# Which targets a count keeps.


def default_counts(n_targets):
    """The counts studied by default: 1/16, 1/8, 1/4, 1/2, 3/4 and all of the targets.

    Parameters
    ----------
    n_targets : int
        Targets on the dish.

    Returns
    -------
    tuple of int
        Distinct, increasing, each at least 1.

    Examples
    --------
    >>> default_counts(320)
    (20, 40, 80, 160, 240, 320)
    """
    n = positive_int(n_targets, "n_targets")
    return tuple(sorted({max(1, round(n * f)) for f in _DEFAULT_FRACTIONS}))


def _rings(tt):
    """Rows of the target table ring by ring (inner first), each sorted by azimuth."""
    if np.all(tt.radius_index >= 0):
        key = tt.radius_index
    else:
        key = np.round(tt.radius_m / _RING_TOLERANCE_M).astype(int)
    az = tt.azimuth_rad
    return [
        np.flatnonzero(key == k)[np.argsort(az[key == k], kind="stable")] for k in np.unique(key)
    ]


def _largest_remainder(sizes, count):
    """Split ``count`` over groups in proportion to ``sizes`` (Hamilton's method)."""
    sizes = np.asarray(sizes, dtype=float)
    quota = count * sizes / sizes.sum()
    share = np.floor(quota).astype(int)
    # Ties go to the inner group first (a stable sort of the remainders).
    extra = np.argsort(-(quota - share), kind="stable")[: count - share.sum()]
    share[extra] += 1
    return share


def _systematic(sizes, count, phase):
    """Split ``count`` over groups in proportion to ``sizes`` by systematic rounding.

    Group ``i`` gets ``floor(Q_i + phase) - floor(Q_{i-1} + phase)`` with ``Q_i`` the
    cumulative quota: the floor or the ceiling of its quota, the ceilings spread
    evenly over the groups in order rather than heaped on the inner ones (many small
    groups of equal size, as the radii of a grid of panels give, tie everywhere).
    """
    cum = np.concatenate([[0.0], np.cumsum(count * np.asarray(sizes, float) / np.sum(sizes))])
    cum[-1] = count  # rounding of the sum must not lose the last target
    return np.diff(np.floor(cum + phase)).astype(int)


def _evenly(n, k, phase):
    """``k`` of ``n`` positions evenly spaced, starting ``phase`` of a step in."""
    return np.floor((np.arange(k) + phase) * n / k).astype(int)


def _lines(tt, count):
    lines = np.unique(tt.line)
    if lines.size == 0 or lines[0] < 0:
        raise InputError(
            "the 'lines' rule needs targets on radial lines (a [targets] rule); this "
            "telescope lists them in a table: use the 'rings' rule"
        )
    per_line = np.bincount(tt.line)[lines]
    if np.any(per_line != per_line[0]):
        raise InputError(
            "the 'lines' rule needs the same number of targets on every radial line, got "
            f"{per_line.min()} to {per_line.max()}"
        )
    if count % per_line[0]:
        raise InputError(
            f"the 'lines' rule keeps whole radial lines of {per_line[0]} targets: count must "
            f"be a multiple of {per_line[0]}, got {count}"
        )
    return lines, count // per_line[0]


def _check_count(tel, count):
    n = len(tel.target_table)
    if isinstance(count, bool) or not np.isscalar(count) or int(count) != count:
        raise InputError(f"target count must be a whole number from 1 to {n}, got {count!r}")
    if not 1 <= int(count) <= n:
        raise InputError(
            f"target count must be from 1 to {n} (the targets of {tel.name}), got {count}"
        )
    return int(count)


def _check_rule(rule):
    if rule not in RULES:
        raise InputError(f"unknown subset rule {rule!r}; expected one of {', '.join(RULES)}")
    return rule


def subset_ids(tel, count, *, rule="rings", phase=0.0):
    """The ids of ``count`` targets spread evenly over the dish.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description whose targets are chosen from.
    count : int
        Targets to keep, 1 to the number of targets.
    rule : {"rings", "lines"}
        Every ring keeps its share, evenly spaced in azimuth and staggered from ring to
        ring; or whole radial lines, evenly spaced (module docstring).
    phase : float
        Where in a step the even spacing starts, in [0, 1): trial ``t`` of ``T`` uses
        ``t / T``.

    Returns
    -------
    tuple of str
        In the order of ``tel.target_table.ids``.

    Raises
    ------
    InputError
        A count out of range, an unknown rule, or a count the lines rule cannot make
        from whole lines.

    Examples
    --------
    >>> from dishsurf.telescope import load_telescope
    >>> tel = load_telescope("qtt")
    >>> ids = subset_ids(tel, 20)
    >>> len(ids), len({i[:3] for i in ids})  # 20 targets on 20 different radial lines
    (20, 20)
    >>> subset_ids(tel, 20, rule="lines")[:3]
    ('L01T01', 'L01T02', 'L01T03')
    """
    count = _check_count(tel, count)
    _check_rule(rule)
    phase = float(phase) % 1.0
    tt = tel.target_table
    if rule == "lines":
        lines, n_keep = _lines(tt, count)
        keep = lines[_evenly(len(lines), n_keep, phase)]
        chosen = np.isin(tt.line, keep)
    else:
        rings = _rings(tt)
        if tel.layout.kind == "rings":
            share = _largest_remainder([len(r) for r in rings], count)
        else:
            share = _systematic([len(r) for r in rings], count, phase)
        chosen = np.zeros(len(tt), dtype=bool)
        for i, (ring, k) in enumerate(zip(rings, share, strict=True)):
            if k:
                chosen[ring[_evenly(len(ring), k, (phase + i * _GOLDEN) % 1.0)]] = True
    return tuple(t for t, c in zip(tt.ids, chosen, strict=True) if c)


# --------------------------------------------------------------------------------------
# The simulated epochs and their readings.


@dataclass(frozen=True)
class SimulatedDraw:
    """One simulated truth: its epochs, its readings taken once, the truth at the actuators.

    Attributes
    ----------
    reference, epoch : dishsurf.io.epoch.Epoch
        In memory.
    field : DeformationField
        The true 3-D displacement since the reference.
    targets : EpochTargets
        Every camera's readings of every target.
    truth_m : (A,) ndarray, m
        The true normal deviation at the actuators after the best-fit paraboloid.
    seed : tuple of int
        ``(seed, draw)``, the generator's seed.
    outside : OutsideBasis
        How much of the truth lies outside the solver's basis at the actuators.
    """

    reference: object
    epoch: object
    field: object
    targets: object
    truth_m: np.ndarray
    seed: tuple
    outside: object = None


def _simulate_draw(tel, *, elevation_deg, exposures, seed):
    from dishsurf.photogrammetry.epoch import target_displacements
    from dishsurf.pipeline import truth_after_best_fit
    from dishsurf.simulate.scenarios import demo_epochs, demo_outside_basis
    from dishsurf.simulate.truth import true_structure

    # Each draw is another true structure as well as other noise: seed (0, 0) keeps the
    # demo's (seed 1), and no draw's is the model's (seed 0).
    structure = true_structure(tel, seed=1 + seed[1] + 1000 * seed[0])
    reference, epoch, field = demo_epochs(
        tel, elevation_deg=elevation_deg, exposures=exposures, seed=seed, structure=structure
    )
    targets = target_displacements(tel, reference, epoch)
    truth = np.asarray(truth_after_best_fit(tel, field.displacement), dtype=float)
    truth.flags.writeable = False
    outside = demo_outside_basis(tel, field)
    return SimulatedDraw(reference, epoch, field, targets, truth, tuple(seed), outside)


def simulate_draws(tel, *, draws=1, exposures=4, elevation_deg=20.0, seed=0, progress=None):
    """Render ``draws`` reference and deformed epoch pairs and take their readings once.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description to simulate.
    draws : int
        Independent truths (module docstring), each seeded by ``[seed, d]``: adding
        draws leaves the first ones as they were.
    exposures : int
        Exposures per camera and epoch (the QTT design takes 25; 4 keep a study quick).
    elevation_deg : float
        Elevation of the deformed epochs (the references are at the rigging elevation).
    seed : int
        Seed of the simulation.
    progress : callable, optional
        Called with ``(done, total)`` after each draw.

    Returns
    -------
    tuple of SimulatedDraw
    """
    draws = positive_int(draws, "draws")
    exposures = positive_int(exposures, "exposures")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise InputError(f"seed = {seed!r}: expected a whole number >= 0")
    out = []
    for d in range(draws):
        out.append(
            _simulate_draw(
                tel, elevation_deg=float(elevation_deg), exposures=exposures, seed=(int(seed), d)
            )
        )
        if progress:
            progress(d + 1, draws)
    return tuple(out)


# --------------------------------------------------------------------------------------
# The study.


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def _measure_subset(tel, draw, ids, inside):
    """One run: measure ``draw`` on the targets ``ids`` and compare with its truth."""
    from dishsurf.pipeline import measure_epoch

    nan = float("nan")
    run = dict.fromkeys(
        ("error", "error_inside", "error_outside", "sigma_rms", "sigma_median"), nan
    )
    keep = set(ids)
    run["n_cameras"] = len({r.camera for r in draw.targets.rows if r.id in keep})
    # Record, rather than raise, what the solve says about itself: at small counts the
    # subset may leave modes undetermined, which is a result of the study.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            m = measure_epoch(
                tel, draw.reference, draw.epoch, targets=draw.targets, use_targets=ids
            )
        except (InputError, FitError, np.linalg.LinAlgError) as exc:
            m, failure = None, f"failed: {exc}"
    run["messages"] = tuple(str(w.message) for w in caught)
    run["degenerate"] = any(issubclass(w.category, DishsurfWarning) for w in caught)
    run["n_readings"] = 0 if m is None else int(m.n_used)
    run["failed"] = m is None
    if m is None:
        run["messages"] += (failure,)
        return run
    err = m.deviation_m - draw.truth_m
    run.update(
        error=_rms(err),
        error_inside=_rms(err[inside]) if inside.any() else nan,
        error_outside=_rms(err[~inside]) if (~inside).any() else nan,
        sigma_rms=_rms(m.sigma_m),
        sigma_median=float(np.median(m.sigma_m)),
    )
    return run


def _inside_annulus(tel):
    """Actuators between the innermost and the outermost target's radius."""
    act = tel.layout.actuators.xyz(tel.focal_length_m)
    r = np.hypot(act[:, 0], act[:, 1])
    tr = tel.target_table.radius_m
    return (r >= tr.min() - 1e-6) & (r <= tr.max() + 1e-6)


def check_counts(tel, counts, *, rule="rings"):
    """The target counts a study of ``tel`` can run, checked before any simulation.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    counts : sequence of int or None
        None for :func:`default_counts`.
    rule : {"rings", "lines"}
        The lines rule also needs whole lines.

    Returns
    -------
    tuple of int

    Raises
    ------
    InputError
        Empty, repeated, out of range (1 to the number of targets), or (lines) not a
        multiple of the targets per line.

    Examples
    --------
    >>> from dishsurf.telescope import load_telescope
    >>> check_counts(load_telescope("qtt"), (20, 320), rule="lines")
    (20, 320)
    """
    _check_rule(rule)
    if counts is None:
        return default_counts(len(tel.target_table))
    try:
        values = list(counts)
    except TypeError:
        raise InputError(f"counts must be a sequence of target counts, got {counts!r}") from None
    if not values:
        raise InputError("counts must hold at least one target count")
    values = tuple(_check_count(tel, c) for c in values)
    if len(set(values)) != len(values):
        raise InputError(f"counts must be distinct, got {list(values)}")
    if rule == "lines":
        for c in values:
            _lines(tel.target_table, c)
    return values


def _readonly(a, dtype=float):
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


def _reading_sigma_rms(draws):
    """RMS of the per-reading normal sigma of the good readings, over every draw."""
    s = [r.sigma_m for d in draws for r in d.targets.rows if r.ok and np.isfinite(r.sigma_m)]
    return _rms(s) if s else float("nan")


_RUN_FIELDS = ("error", "error_inside", "error_outside", "sigma_rms", "sigma_median")


@dataclass(frozen=True)
class PipelineCountStudy:
    """The full-pipeline error at the actuators against the number of targets.

    Arrays are (K, R): K counts, R = draws x trials runs, run ``r`` being draw
    ``r // trials`` and trial ``r % trials``. Failed runs are NaN.

    Attributes
    ----------
    telescope : str
    counts : tuple of int
    rule : str
        ``"rings"`` or ``"lines"`` (module docstring).
    draws, trials, exposures : int
    elevation_deg : float
    seed : int
    error_m, error_inside_m, error_outside_m : (K, R) ndarray, m
        RMS of (measured - true) normal deviation after the best-fit paraboloid, over
        all actuators, those inside the target annulus and those outside it.
    sigma_rms_m, sigma_median_m : (K, R) ndarray, m
        RMS and median over the actuators of the reported 1-sigma.
    n_readings, n_cameras : (K, R) int ndarray
        Readings the solve used; cameras that read at least one kept target.
    degenerate, failed : (K, R) bool ndarray
        The solve left modes undetermined (it warned); the solve failed.
    messages : tuple
        ``(count, run, message)`` of every warning and failure.
    truth_rms_m : (draws,) ndarray, m
        RMS at the actuators of the true deviation after the best-fit paraboloid.
    outside_rms_m, outside_fraction : (draws,) ndarray
        RMS at the actuators of the part of each truth outside the solver's basis
        (m), and its share of the truth's RMS after the best-fit paraboloid.
    reading_sigma_rms_m : float
        RMS of the per-reading normal 1-sigma of the good readings (the noise a
        design-level study should be given).
    n_inside, n_outside : int
        Actuators inside and outside the target annulus.
    """

    telescope: str
    counts: tuple
    rule: str
    draws: int
    trials: int
    exposures: int
    elevation_deg: float
    seed: int
    error_m: np.ndarray
    error_inside_m: np.ndarray
    error_outside_m: np.ndarray
    sigma_rms_m: np.ndarray
    sigma_median_m: np.ndarray
    n_readings: np.ndarray
    n_cameras: np.ndarray
    degenerate: np.ndarray
    failed: np.ndarray
    messages: tuple
    truth_rms_m: np.ndarray
    reading_sigma_rms_m: float
    n_inside: int
    n_outside: int
    outside_rms_m: np.ndarray = None
    outside_fraction: np.ndarray = None

    def median(self, name="error_m"):
        """Median over the runs of each count of one (K, R) array; NaN where all failed.

        Parameters
        ----------
        name : str
            ``"error_m"``, ``"error_inside_m"``, ``"error_outside_m"``,
            ``"sigma_rms_m"`` or ``"sigma_median_m"``.

        Returns
        -------
        (K,) ndarray, m
        """
        return np.array([_stat(np.median, row) for row in self._array(name)])

    def spread(self, name="error_m"):
        """Smallest and largest over the runs of each count, (K, 2) ndarray, m."""
        return np.array([[_stat(np.min, row), _stat(np.max, row)] for row in self._array(name)])

    def _array(self, name):
        if name[:-2] not in _RUN_FIELDS or not name.endswith("_m"):
            raise InputError(
                f"no per-run array {name!r}; expected one of "
                + ", ".join(f + "_m" for f in _RUN_FIELDS)
            )
        return getattr(self, name)

    def to_json(self):
        """A JSON-ready dict, lengths in mm (``_mm``), NaN as None."""
        runs = []
        for k, count in enumerate(self.counts):
            for r in range(self.draws * self.trials):
                runs.append(
                    {
                        "count": count,
                        "draw": r // self.trials,
                        "trial": r % self.trials,
                        **{f"{f}_mm": _mm(getattr(self, f + "_m")[k, r]) for f in _RUN_FIELDS},
                        "n_readings": int(self.n_readings[k, r]),
                        "n_cameras": int(self.n_cameras[k, r]),
                        "degenerate": bool(self.degenerate[k, r]),
                        "failed": bool(self.failed[k, r]),
                    }
                )
        return {
            "telescope": self.telescope,
            "rule": self.rule,
            "counts": list(self.counts),
            "draws": self.draws,
            "trials": self.trials,
            "exposures": self.exposures,
            "elevation_deg": self.elevation_deg,
            "seed": self.seed,
            "truth_rms_mm": [_mm(v) for v in self.truth_rms_m],
            "truth_outside_basis_rms_mm": [_mm(v) for v in _or_nan(self.outside_rms_m)],
            "truth_outside_basis_fraction": [
                float(v) if np.isfinite(v) else None for v in _or_nan(self.outside_fraction)
            ],
            "reading_sigma_rms_mm": _mm(self.reading_sigma_rms_m),
            "n_actuators_inside": self.n_inside,
            "n_actuators_outside": self.n_outside,
            **{f"median_{f}_mm": [_mm(v) for v in self.median(f + "_m")] for f in _RUN_FIELDS},
            "spread_error_mm": [[_mm(lo), _mm(hi)] for lo, hi in self.spread("error_m")],
            "n_degenerate": [int(v) for v in self.degenerate.sum(axis=1)],
            "n_failed": [int(v) for v in self.failed.sum(axis=1)],
            "messages": [{"count": c, "run": r, "message": msg} for c, r, msg in self.messages],
            "runs": runs,
        }


def _or_nan(a):
    return [] if a is None else a


def _stat(fn, row):
    row = row[np.isfinite(row)]
    return float(fn(row)) if row.size else float("nan")


def _mm(v):
    v = float(v) * 1e3
    return v if np.isfinite(v) else None


def pipeline_count_study(
    tel,
    *,
    counts=None,
    trials=3,
    draws=1,
    rule="rings",
    exposures=4,
    elevation_deg=20.0,
    seed=0,
    progress=None,
):
    """The error at the actuators against the number of targets, through measure_epoch.

    For each draw (a simulated truth, its epochs and their readings, taken once), each
    count and each trial, :func:`dishsurf.pipeline.measure_epoch` solves the surface
    from the readings of the targets :func:`subset_ids` keeps; the result is compared
    with the truth at every actuator (module docstring).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    counts : sequence of int, optional
        Target counts, distinct, each 1 to the number of targets (default
        :func:`default_counts`; for the lines rule, multiples of the targets per line).
    trials : int
        Subsets per count and draw (phases ``t / trials`` of the even spacing).
    draws : int or sequence of SimulatedDraw
        Independent truths to simulate, or draws already made by
        :func:`simulate_draws` (then ``exposures``, ``elevation_deg`` and ``seed`` are
        theirs: pass the same values, they are only recorded).
    rule : {"rings", "lines"}
        How a count is spread over the dish (:func:`subset_ids`).
    exposures : int
        Exposures per camera and epoch, when draws are simulated here.
    elevation_deg : float
        Elevation of the deformed epochs, when draws are simulated here.
    seed : int
        Seed of the simulation, when draws are simulated here.
    progress : callable, optional
        Called with ``(done, total)`` after each draw simulated and each run.

    Returns
    -------
    PipelineCountStudy

    Raises
    ------
    InputError
        Counts out of range, repeated or (lines rule) not whole lines; trials, draws or
        exposures below 1; an unknown rule.

    Examples
    --------
    >>> from dishsurf.telescope import load_telescope
    >>> tel = load_telescope("qtt")
    >>> pipeline_count_study(tel, counts=(0,))
    Traceback (most recent call last):
    ...
    dishsurf.errors.InputError: target count must be from 1 to 320 (the targets of qtt), got 0
    """
    counts = check_counts(tel, counts, rule=rule)
    trials = positive_int(trials, "trials")
    if isinstance(draws, int | np.integer) and not isinstance(draws, bool):
        n_draws = positive_int(draws, "draws")
        made = None
    else:
        made = tuple(draws) if isinstance(draws, list | tuple) else ()
        if not made or not all(isinstance(d, SimulatedDraw) for d in made):
            raise InputError(
                f"draws must be a positive whole number or simulate_draws' result, got {draws!r}"
            )
        n_draws = len(made)
    exposures = positive_int(exposures, "exposures")
    runs_per_count = n_draws * trials
    total = (0 if made else n_draws) + len(counts) * runs_per_count
    done = 0

    def tick():
        nonlocal done
        done += 1
        if progress:
            progress(done, total)

    if made is None:
        made = simulate_draws(
            tel,
            draws=n_draws,
            exposures=exposures,
            elevation_deg=elevation_deg,
            seed=seed,
            progress=lambda d, n: tick(),
        )
    inside = _inside_annulus(tel)
    shape = (len(counts), runs_per_count)
    values = {f: np.full(shape, np.nan) for f in _RUN_FIELDS}
    ints = {f: np.zeros(shape, dtype=int) for f in ("n_readings", "n_cameras")}
    flags = {f: np.zeros(shape, dtype=bool) for f in ("degenerate", "failed")}
    messages = []
    for d, draw in enumerate(made):
        measured = {}  # a subset repeated over trials (the full set) is measured once
        for k, count in enumerate(counts):
            for t in range(trials):
                ids = subset_ids(tel, count, rule=rule, phase=t / trials)
                if ids not in measured:
                    measured[ids] = _measure_subset(tel, draw, ids, inside)
                run, r = measured[ids], d * trials + t
                for f in _RUN_FIELDS:
                    values[f][k, r] = run[f]
                for f in ints:
                    ints[f][k, r] = run[f]
                for f in flags:
                    flags[f][k, r] = run[f]
                messages.extend((count, r, msg) for msg in run["messages"])
                tick()
    return PipelineCountStudy(
        telescope=tel.name,
        counts=counts,
        rule=rule,
        draws=n_draws,
        trials=trials,
        exposures=exposures,
        elevation_deg=float(elevation_deg),
        seed=int(seed),
        **{f + "_m": _readonly(v) for f, v in values.items()},
        **{f: _readonly(v, int) for f, v in ints.items()},
        **{f: _readonly(v, bool) for f, v in flags.items()},
        messages=tuple(messages),
        truth_rms_m=_readonly([_rms(d.truth_m) for d in made]),
        outside_rms_m=_readonly([_outside(d, "outside_rms_m") for d in made]),
        outside_fraction=_readonly([_outside(d, "fraction") for d in made]),
        reading_sigma_rms_m=_reading_sigma_rms(made),
        n_inside=int(inside.sum()),
        n_outside=int((~inside).sum()),
    )


def _outside(draw, name):
    return float("nan") if draw.outside is None else float(getattr(draw.outside, name))


def design_level_study(tel, study, *, trials=1000, seed=0):
    """The design-level curve beside a pipeline study, at the readings' own noise.

    :func:`dishsurf.design.target_count.target_count_study` (equal-interval targets on
    panel corners, the six-term polynomial, whole dish) over the actuators, with the
    normal noise set to the study's :attr:`PipelineCountStudy.reading_sigma_rms_m`, at
    each count rounded to a multiple of the measurement units (its targets are shared
    equally between them). It holds noise only: the gap between the two curves is what
    the cameras, the drift, the in-surface motion and the modal model add.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    study : PipelineCountStudy
        Gives the counts and the noise.
    trials : int
        Monte Carlo trials per count (a study of 1000 takes milliseconds).
    seed : int
        Seed of the noise.

    Returns
    -------
    TargetCountStudy or None
        None when the readings give no noise (no good reading), or when the telescope
        has no rings or no measurement units to define the curve on (a table layout:
        :func:`~dishsurf.design.target_count.check_ring_layout`).
    """
    from dishsurf.design.target_count import target_count_study

    if tel.layout.kind != "rings" or tel.units is None:
        return None
    noise = study.reading_sigma_rms_m
    if not (np.isfinite(noise) and noise > 0):
        return None
    n = tel.units.count
    per_unit = len(tel.layout.panels) // n
    counts = sorted({min(max(1, round(c / n)), per_unit) * n for c in study.counts})
    return target_count_study(
        tel.layout,
        tel.focal_length_m,
        counts=counts,
        trials=trials,
        noise_m=noise,
        method="zpoly",
        n_units=n,
        unit_offset_rad=np.radians(tel.units.azimuth_offset_deg),
        rng=seed,
    )
