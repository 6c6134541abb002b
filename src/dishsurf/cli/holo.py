"""``dishsurf holo``: simulate a holography beam map, invert one into a surface map.

Maps travel as ``dishsurf-beammap/1`` files (:mod:`dishsurf.io.beam_map`): FITS for
``.fits`` / ``.fit``, text otherwise. A simulated map's truth goes beside it in
``<map>.truth.npz``: ``truth_x_m``, ``truth_y_m``, ``truth_normal_m`` (NaN off the
reflecting aperture), ``truth_pointing_uv``, ``truth_defocus_m``, ``truth_feed_xy_m``.
``holo invert`` also reads (and ``simulate`` writes, for an ``.npz`` name) the
interim ``.npz`` (``format = "dishsurf-holo-npz/0"``:
``values``, ``u``, ``v``, ``frequency_hz``, ``boresight``, ``boresight_time``,
``snr`` and ``source_distance_m`` (NaN when unknown / at infinity), ``telescope``
and the truth keys above); ``--strokes`` turns the map into actuator strokes
(:mod:`dishsurf.holography.handoff`).
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from dishsurf.cli.errors import friendly
from dishsurf.errors import InputError
from dishsurf.holography.aperture import require_on_axis
from dishsurf.telescope import PRESETS, load_telescope

__all__ = ["FORMAT", "TRUTH_SUFFIX", "app", "read_any_beam", "read_beam_npz"]

FORMAT = "dishsurf-holo-npz/0"
TRUTH_SUFFIX = ".truth.npz"
_TRUTH_KEYS = (
    "truth_x_m",
    "truth_y_m",
    "truth_normal_m",
    "truth_pointing_uv",
    "truth_defocus_m",
    "truth_feed_xy_m",
)

app = typer.Typer(
    help="Microwave holography: simulate a complex beam map, invert it to a surface map.",
    no_args_is_help=True,
)

TelescopeOpt = Annotated[
    str, typer.Option("--telescope", "-t", help=f"A preset ({', '.join(PRESETS)}) or a TOML file.")
]


FeedPhaseOpt = Annotated[
    str | None,
    typer.Option(
        "--feed-phase-rad",
        metavar="C2,C4",
        help="The feed's own phase pattern c2 theta^2 + c4 theta^4 (theta the angle off "
        "the feed's axis, rad), as two numbers C2,C4; rad (default: none, the feed's "
        "phase flat).",
    ),
]


def _feed_phase(text):
    """``"C2,C4"`` as two finite floats (rad), or None."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        values = ()
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise InputError(f"--feed-phase-rad {text!r}: expected two numbers C2,C4 in rad")
    return values


def _finite_positive(name, value):
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{name} {value!r}: expected a finite number > 0")


@app.command("simulate")
@friendly
def simulate(
    telescope: TelescopeOpt,
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="The beam map to write: FITS for .fits, the interim format for .npz, else "
            "dishsurf-beammap/1 text.",
        ),
    ],
    frequency_ghz: Annotated[float, typer.Option(help="Observing frequency, GHz (> 0).")] = 12.0,
    snr: Annotated[
        float | None,
        typer.Option(
            help="Peak voltage over the RMS complex noise per sample, dimensionless "
            "(default: no noise)."
        ),
    ] = None,
    deformation: Annotated[
        list[str] | None,
        typer.Option(
            help="Surface deformation spec, repeatable, e.g. normal:rms_mm=0.1,corr_m=3 "
            "(dishsurf simulate's kinds; default: none)."
        ),
    ] = None,
    map_size: Annotated[int, typer.Option(min=8, help="Map samples per axis, count (even).")] = 64,
    defocus_mm: Annotated[
        float, typer.Option(help="Axial feed (or subreflector) offset along +z, mm.")
    ] = 0.0,
    drift_rad: Annotated[
        float, typer.Option(help="Reference phase drift over the map (linear in time), rad.")
    ] = 0.0,
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the noise and fields, dimensionless.")
    ] = 0,
    elevation_deg: Annotated[
        float, typer.Option(help="Elevation of the map centre recorded in the file, deg (0-90).")
    ] = 45.0,
    centre_az_deg: Annotated[
        float, typer.Option(help="Azimuth of the map centre recorded in the file, deg (0-360).")
    ] = 180.0,
    time_utc: Annotated[
        str | None,
        typer.Option(help="Start of the map, ISO 8601 UTC (default: now)."),
    ] = None,
    sample_time_s: Annotated[
        float, typer.Option(help="Time per map sample recorded in the file, s (> 0).")
    ] = 0.1,
    jitter_cells: Annotated[
        float,
        typer.Option(
            help="RMS offset of every sample from its raster point along u and v, in raster "
            "cells; dimensionless (> 0 writes scattered samples; default 0: the raster).",
        ),
    ] = 0.0,
    source_distance_m: Annotated[
        float | None,
        typer.Option(
            help="Distance of the source, m, the feed refocused for it (default: at infinity).",
        ),
    ] = None,
    feed_phase_rad: FeedPhaseOpt = None,
):
    """Simulate a complex far-field raster of a description, its truth beside it."""
    from dishsurf.io.atomic import check_output_file, write_bytes
    from dishsurf.io.beam_map import BeamMapRecord, write_beam_map
    from dishsurf.simulate.beams import simulate_beam_map
    from dishsurf.simulate.deformation import parse_deformation

    _finite_positive("--frequency-ghz", frequency_ghz)
    if snr is not None:
        _finite_positive("--snr", snr)
    if source_distance_m is not None:
        _finite_positive("--source-distance-m", source_distance_m)
    if not (math.isfinite(jitter_cells) and 0 <= jitter_cells <= 1):
        raise InputError(f"--jitter-cells {jitter_cells!r}: expected 0 to 1 raster cells")
    feed_phase = _feed_phase(feed_phase_rad)
    if jitter_cells and out.suffix.lower() == ".npz":
        raise InputError("--jitter-cells with an .npz --out: the interim .npz holds rasters only")
    if map_size % 2:
        raise InputError(f"--map-size {map_size}: expected an even number of samples")
    if time_utc is None:
        from datetime import UTC, datetime

        time_utc = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    tel = load_telescope(telescope)
    require_on_axis(tel)
    inputs = [telescope] if Path(telescope).is_file() else []
    truth_path = out.with_name(out.name + TRUTH_SUFFIX)
    check_output_file(out, inputs=inputs, option="--out")
    if out.suffix.lower() != ".npz":
        check_output_file(truth_path, inputs=inputs, option="--out")
    rng = np.random.default_rng(seed)
    field = parse_deformation(
        deformation or [],
        focal_length_m=tel.focal_length_m,
        radius_m=tel.optics.diameter_m / 2.0,
        rng=rng,
    )
    sim = simulate_beam_map(
        tel,
        frequency_hz=frequency_ghz * 1e9,
        n=map_size,
        deviation=None if not deformation else field,
        defocus_m=defocus_mm * 1e-3,
        drift_rad=drift_rad,
        snr=snr,
        rng=rng,
        jitter_cells=jitter_cells,
        source_distance_m=source_distance_m,
        feed_phase_rad=feed_phase,
    )
    try:
        record = BeamMapRecord(
            sim.beam_map,
            telescope=tel.name,
            time_utc=time_utc,
            elevation_deg=elevation_deg,
            centre_az_deg=centre_az_deg,
            sample_time_s=sample_time_s,
            source="simulated",
        )
    except InputError as exc:
        raise InputError(f"the options give a bad map: {exc}") from None
    truth = {
        "truth_x_m": sim.truth_x_m,
        "truth_y_m": sim.truth_y_m,
        "truth_normal_m": sim.truth_normal_m,
        "truth_pointing_uv": sim.pointing_uv,
        "truth_defocus_m": sim.defocus_m,
        "truth_feed_xy_m": sim.feed_xy_m,
    }
    if out.suffix.lower() == ".npz":
        _write_interim(out, record, truth, snr)
    else:
        buf = io.BytesIO()
        np.savez(buf, **truth)
        # The truth first: the map is what a reader looks for, so it comes last.
        write_bytes(truth_path, buf.getvalue(), option="--out")
        write_beam_map(out, record, option="--out")
    rms_um = float(np.sqrt(np.nanmean(sim.truth_normal_m**2))) * 1e6
    kind = f"{map_size} x {map_size} map"
    if jitter_cells:
        kind = f"{map_size * map_size} samples (jitter {jitter_cells:g} cells) for a {kind}"
    if source_distance_m is not None:
        kind += f", source at {source_distance_m:g} m"
    print(
        f"wrote {out}: {kind} of {tel.name} at {frequency_ghz:g} GHz, "
        f"SNR {'inf' if snr is None else f'{snr:g}'}, true normal RMS {rms_um:.1f} um"
    )


def _write_interim(out, record, truth, snr):
    """The interim .npz (truth inside), for scripts written before dishsurf-beammap/1."""
    from dishsurf.io.atomic import write_bytes

    b = record.beam
    buf = io.BytesIO()
    np.savez(
        buf,
        format=FORMAT,
        telescope=record.telescope,
        values=b.values,
        u=b.u,
        v=b.v,
        frequency_hz=b.frequency_hz,
        boresight=b.boresight,
        boresight_time=b.boresight_time,
        snr=np.nan if snr is None else snr,
        source_distance_m=np.nan,
        **truth,
    )
    write_bytes(out, buf.getvalue(), option="--out")
    print(f"note: {out} is the interim {FORMAT}, without provenance; .txt or .fits write "
          "dishsurf-beammap/1")  # fmt: skip


def read_beam_npz(path):
    """A :class:`~dishsurf.holography.BeamMap` and the file's other arrays from an .npz.

    Raises
    ------
    InputError
        Not a readable ``dishsurf-holo-npz/0`` file, or a key missing.
    """
    from dishsurf.holography import BeamMap

    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz beam map ({exc})") from None
    if str(data.get("format", "")) != FORMAT:
        raise InputError(f"{path}: format {data.get('format')!r}, expected {FORMAT!r}")
    missing = [k for k in ("values", "u", "v", "frequency_hz") if k not in data]
    if missing:
        raise InputError(f"{path}: missing {', '.join(missing)}")

    def _opt(key):
        value = float(data.get(key, np.nan))
        return None if math.isnan(value) else value

    beam = BeamMap(
        data["values"],
        data["u"],
        data["v"],
        float(data["frequency_hz"]),
        data.get("boresight", np.zeros(0, complex)),
        data.get("boresight_time", np.zeros(0)),
        source_distance_m=_opt("source_distance_m"),
        snr=_opt("snr"),
    )
    return beam, data


def read_any_beam(path):
    """A beam map from a ``dishsurf-beammap/1`` file (text or FITS) or an interim .npz.

    Returns
    -------
    beam : BeamMap
    record : BeamMapRecord or None
        The file's provenance (None for an .npz).
    truth : dict
        The simulator's truth arrays (the .npz's own, or ``<map>.truth.npz``
        beside a beam-map file), empty when there is none.
    """
    from dishsurf.io.beam_map import read_beam_map

    path = Path(path)
    head = b""
    if path.is_file():
        with open(path, "rb") as fh:
            head = fh.read(4)
    if head.startswith(b"PK"):  # a zip: the interim .npz
        beam, data = read_beam_npz(path)
        return beam, None, {k: data[k] for k in _TRUTH_KEYS if k in data}
    record = read_beam_map(path)
    truth = {}
    side = path.with_name(path.name + TRUTH_SUFFIX)
    if side.is_file():
        try:
            with np.load(side, allow_pickle=False) as z:
                truth = {k: z[k] for k in _TRUTH_KEYS if k in z.files}
        except (OSError, ValueError) as exc:
            raise InputError(f"{side}: not a readable truth file ({exc})") from None
    return record.beam, record, truth


@app.command("invert")
@friendly
def invert_command(
    beam_file: Annotated[
        Path,
        typer.Argument(help="A beam map: dishsurf-beammap/1 text or FITS, or an interim .npz."),
    ],
    telescope: TelescopeOpt,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            help="Also draw the surface and predicted error maps to this PNG (default: none)."
        ),
    ] = None,
    amplitude_floor_db: Annotated[
        float, typer.Option(help="Mask pixels this far below the aperture's peak amplitude, dB.")
    ] = 20.0,
    strokes: Annotated[
        Path | None,
        typer.Option(
            help="Also write the correcting strokes per actuator to this CSV, mm, readable "
            "by dishsurf measure --reference-map (default: none)."
        ),
    ] = None,
    samples_per_side: Annotated[
        int,
        typer.Option(
            min=1, help="Panel samples per side for --strokes, count (as dishsurf measure)."
        ),
    ] = 2,
    near_field_correct: Annotated[
        bool,
        typer.Option(
            "--near-field-correct",
            help="Remove the near-field path of the map's source_distance_m (the feed "
            "refocused for it) before the term fit; default off: a near source is refused.",
        ),
    ] = False,
    feed_phase_rad: Annotated[
        str | None,
        typer.Option(
            "--feed-phase-rad",
            metavar="C2,C4",
            help="The feed's own phase pattern c2 theta^2 + c4 theta^4 (theta the angle off "
            "the feed's axis, rad), measured on a range, as two numbers C2,C4; rad; removed "
            "before the term fit (default: none, the pattern is read as surface).",
        ),
    ] = None,
):
    """Invert a beam map into a normal surface-error map: RMS, Ruze, terms removed."""
    from dishsurf.holography import invert
    from dishsurf.holography.inversion import without_terms
    from dishsurf.io.atomic import check_output_file

    _finite_positive("--amplitude-floor-db", amplitude_floor_db)
    feed_phase = _feed_phase(feed_phase_rad)
    for option, target in (("--plot", plot), ("--strokes", strokes)):
        if target is not None:
            check_output_file(target, inputs=[beam_file], option=option)
    tel = load_telescope(telescope)
    require_on_axis(tel)
    beam, record, truth = read_any_beam(beam_file)
    if record is not None and record.telescope != tel.name:
        raise InputError(
            f"{beam_file} is a map of {record.telescope}, expected one of {tel.name} (--telescope)"
        )
    res = invert(
        tel,
        beam,
        amplitude_floor_db=amplitude_floor_db,
        near_field_corrected=record is not None and record.near_field_corrected,
        near_field_correct=near_field_correct,
        feed_phase_rad=feed_phase,
    )
    doc = {"telescope": tel.name, **res.summary()}
    if record is not None:
        doc.update(
            elevation_deg=record.elevation_deg,
            time_utc=record.time_utc,
            source=record.source,
        )
    t = truth.get("truth_normal_m")
    if t is not None and t.shape == res.normal_m.shape:
        # The truth loses the terms the inversion removed; what is left is noise and
        # the map's resolution.
        err = res.normal_m - without_terms(tel, res, t)
        err = err[np.isfinite(err)]
        doc["truth_difference_rms_um"] = float(np.sqrt(np.mean(err**2))) * 1e6
    if strokes is not None:
        doc["correction"] = _write_strokes(tel, res, record, beam_file, strokes, samples_per_side)
    if plot is not None:
        _plot(res, plot)
        doc["plot"] = str(plot)
    if as_json:
        print(json.dumps(doc, indent=1))
        return
    print(
        f"{tel.name} at {doc['frequency_ghz']:g} GHz: resolution {doc['resolution_m']:.3g} m, "
        f"{doc['pixels_kept']} pixels"
    )
    print(
        f"  normal RMS {doc['rms_normal_um']:.1f} um, half-path RMS "
        f"{doc['rms_half_path_um']:.1f} um, "
        f"weighted {doc['weighted_half_path_rms_um']:.1f} um -> Ruze {doc['ruze_efficiency']:.4f}"
    )
    print(
        f"  removed: pointing ({doc['pointing_u_arcsec']:.2f}, {doc['pointing_v_arcsec']:.2f}) "
        f"arcsec (u, v), defocus {doc['defocus_mm']:.3f} mm, feed ({doc['feed_x_mm']:.3f}, "
        f"{doc['feed_y_mm']:.3f}) mm; median predicted sigma {doc['median_sigma_normal_um']:.1f} um"
    )
    if "truth_difference_rms_um" in doc:
        print(f"  against the truth: {doc['truth_difference_rms_um']:.1f} um RMS")
    if strokes is not None:
        c = doc["correction"]
        fc = ", ".join(f"{v:+.3f}" for v in c["feed_correction_mm"])
        xel, el = c["beam_feed_in_place_xel_el_arcsec"]
        print(
            f"  strokes: {c['surface_best_fit']['n_actuators']} actuators, RMS "
            f"{c['surface_best_fit']['stroke_rms_mm']:.4f} mm; pointing "
            f"of the beam with the feed in place ({xel:+.2f}, {el:+.2f}) arcsec (xel, el), "
            f"feed correction {fc} mm, piston {c['piston_mm']:+.4f} mm; predicted residual "
            f"{c['residual_half_path_rms_mm']:.4f} mm half-path RMS; written to {strokes}"
        )


def _write_strokes(tel, res, record, beam_file, path, samples_per_side):
    """Strokes from the map to ``path`` (a reference map for ``dishsurf measure``)."""
    from dishsurf.actuators.corrections import stroke_csv_text
    from dishsurf.holography.handoff import correct_from_map
    from dishsurf.io.atomic import write_text

    hc = correct_from_map(tel, res, samples_per_side=samples_per_side)
    header = {
        "source": f"dishsurf holo invert {Path(beam_file).name}"
        + ("" if record is None else f" ({record.source})"),
        "telescope": tel.name,
        "frequency_ghz": repr(res.frequency_hz / 1e9),
        "elevation_deg": None if record is None else repr(float(record.elevation_deg)),
        "time_utc": None if record is None else record.time_utc,
    }
    write_text(path, stroke_csv_text(hc.correction.strokes, header=header), option="--strokes")
    return hc.summary()


def _plot(res, path):
    """The normal error and its predicted sigma, um, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dishsurf.io.atomic import write_bytes

    ext = [res.x_m[0], res.x_m[-1], res.y_m[0], res.y_m[-1]]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    for ax, data, title in (
        (axes[0], res.normal_m, "normal error, um"),
        (axes[1], res.sigma_normal_m, "predicted sigma, um"),
    ):
        im = ax.imshow(data * 1e6, origin="lower", extent=ext)
        ax.set(title=title, xlabel="x, m", ylabel="y, m")
        fig.colorbar(im, ax=ax)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    write_bytes(path, buf.getvalue(), option="--plot")


@app.command("oof")
@friendly
def oof_command(
    in_focus: Annotated[
        Path, typer.Option("--in-focus", help="The in-focus power map, text u rad, v rad, power.")
    ],
    minus: Annotated[
        Path, typer.Option("--minus", help="The map at -defocus, text u rad, v rad, power.")
    ],
    plus: Annotated[
        Path, typer.Option("--plus", help="The map at +defocus, text u rad, v rad, power.")
    ],
    telescope: Annotated[
        str,
        typer.Option(
            "--telescope",
            "-t",
            help=f"A preset ({', '.join(PRESETS)}) or a TOML file (default: srt).",
        ),
    ] = "srt",
    order: Annotated[
        int, typer.Option(min=1, max=10, help="Highest Zernike radial order, count (1-10).")
    ] = 3,
    defocus_mm: Annotated[
        float, typer.Option(help="Subreflector (feed) offset of the plus map along +z, mm.")
    ] = 27.0,
    frequency_ghz: Annotated[float, typer.Option(help="Observing frequency, GHz (> 0).")] = 22.23,
    taper_db: Annotated[
        float | None,
        typer.Option(help="Fix the Gaussian edge taper, dB (default: free, 0-40 dB)."),
    ] = None,
    resample: Annotated[
        int,
        typer.Option(
            min=0,
            help="Refits for each of the noise and the systematic sigma, count (0: none, "
            "else >= 2).",
        ),
    ] = 10,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="Also draw the phase map and the residuals to this PNG (default: none)."),
    ] = None,
    strokes: Annotated[
        Path | None,
        typer.Option(
            help="Also write the actuator strokes from the last order's normal map to this "
            "CSV, mm (default: none)."
        ),
    ] = None,
):
    """Fit Zernike aperture phases, orders 1..N, to three power maps in and out of focus."""
    from dishsurf.holography.oof import fit_oof
    from dishsurf.io.atomic import check_output_file

    _finite_positive("--frequency-ghz", frequency_ghz)
    _finite_positive("--defocus-mm", defocus_mm)
    if resample == 1:
        raise InputError("--resample 1: one refit has no spread, expected 0 (none) or >= 2")
    for option, target in (("--plot", plot), ("--strokes", strokes)):
        if target is not None:
            check_output_file(target, inputs=[in_focus, minus, plus], option=option)
    tel = load_telescope(telescope)
    require_on_axis(tel)
    maps = _three_maps(minus, in_focus, plus, defocus_mm, frequency_ghz)
    fits = fit_oof(tel, maps, order=order, taper_db=taper_db, resample=resample,
                   rng=np.random.default_rng(0))  # fmt: skip
    doc = {
        "telescope": tel.name,
        "frequency_ghz": frequency_ghz,
        "defocus_mm": [-defocus_mm, 0.0, defocus_mm],
        "maps": [str(minus), str(in_focus), str(plus)],
        "focal_length_m": tel.focal_length_m,
        "aperture_radius_m": tel.optics.diameter_m / 2.0,
        "definitions": {
            "phase": "phi = sum K Z_nm (rad), Z unit RMS on the aperture disc (Noll)",
            "illumination": "Gaussian taper 10^(-T rho^2/20), T "
            + ("fixed" if taper_db is not None else "free"),
            "far_field": "direct DFT at the map samples on a 48 x 48 aperture grid",
            "weighting": "maps min-max normalised, every pixel equal weight",
            "residual": "RMS over all pixels of normalised data - model, per map (-, 0, +)",
            "rms_path": "illumination-weighted RMS of the path error, piston and tilt removed",
            "rms_path_no_defocus": "as rms_path, defocus (r^2) also removed",
            "rms_normal": "normal surface error, dn = phi lambda sqrt(1+(r/2F)^2)/(4 pi), "
            "F the primary's focal length, piston and tilt removed",
            "sigma_resampled": "noise: std of refits to model + the residual's part beyond "
            "the band limit D / lambda (cycles / rad), scaled to the whole band, a random "
            "sign per pixel; noise_sigma_per_map its RMS (min-max normalised units)",
            "sigma_systematic": "the smooth misfit: refits to model + the residual's part "
            "within D / lambda resampled in 10 x 10 pixel blocks, less the noise's "
            "covariance",
            "sigma_discretisation": "the aperture grid: |K - K'| / sqrt(2), K' the refit "
            "on a 72 x 72 grid; each coefficient gets the RMS of that over its radial order",
            "sigma_total": "the three in quadrature; the strokes' sigma",
            "coefficients_pyoof": "pyoof's K(n, l), waves: phi = 2 pi sum K U_nl, U Born & "
            "Wolf unnormalised (R(1) = 1); K_pyoof = K N_nm / (2 pi), N = sqrt(n+1) (m = 0) "
            "or sqrt(2(n+1)); the same phase map, on the same x, y",
        },
        "orders": [f.summary() for f in fits],
    }
    last = fits[-1]
    if plot is not None:
        _plot_oof(last, maps, plot)
        doc["plot"] = str(plot)
    if strokes is not None and last.converged:  # no strokes from a fit that did not
        doc["strokes"] = _normal_map_strokes(
            tel, last, "oof", [minus, in_focus, plus], frequency_ghz, strokes
        )
    if as_json:
        print(json.dumps(doc, indent=1))
    else:
        for f in fits:
            res = ", ".join(f"{r:.4f}" for r in f.residual_rms)
            print(
                f"order {f.order}: residual per map (-, 0, +) {res}; path RMS "
                f"{f.rms_path_m * 1e6:.0f} um, normal RMS {f.rms_normal_m * 1e6:.0f} um, "
                f"phase efficiency {f.efficiency:.3f}, taper {f.taper_db:.1f} dB, "
                f"{f.seconds:.2f} s"
                + (f"; at a bound: {', '.join(f.at_bound)}" if f.at_bound else "")
            )
        if "strokes" in doc:
            c = doc["strokes"]["surface_best_fit"]
            print(f"strokes: {c['n_actuators']} actuators, written to {strokes}")
    if not all(f.converged for f in fits):
        bad = [f.order for f in fits if not f.converged]
        raise typer.Exit(_not_converged(bad))


def _three_maps(minus, in_focus, plus, defocus_mm, frequency_ghz):
    """The three rasters as OofMaps (minus, in focus, plus), one grid or a one-line error."""
    from dishsurf.holography.oof import OofMaps
    from dishsurf.io.beam_map import read_power_raster

    rasters = [read_power_raster(p) for p in (minus, in_focus, plus)]
    u, v, _ = rasters[0]
    for path, (ui, vi, _) in zip((in_focus, plus), rasters[1:], strict=True):
        if (
            ui.shape != u.shape
            or vi.shape != v.shape
            or not (np.allclose(ui, u, atol=1e-7) and np.allclose(vi, v, atol=1e-7))
        ):
            raise InputError(f"{path}: its (u, v) grid differs from {minus}'s, expected one raster")
    dz = defocus_mm * 1e-3
    return OofMaps(u, v, np.array([r[2] for r in rasters]), np.array([-dz, 0.0, dz]),
                   frequency_ghz * 1e9)  # fmt: skip


@app.command("retrieve")
@friendly
def retrieve_command(
    in_focus: Annotated[
        Path, typer.Option("--in-focus", help="The in-focus power map, text u rad, v rad, power.")
    ],
    minus: Annotated[
        Path, typer.Option("--minus", help="The map at -defocus, text u rad, v rad, power.")
    ],
    plus: Annotated[
        Path, typer.Option("--plus", help="The map at +defocus, text u rad, v rad, power.")
    ],
    telescope: Annotated[
        str,
        typer.Option(
            "--telescope",
            "-t",
            help=f"A preset ({', '.join(PRESETS)}) or a TOML file (default: srt).",
        ),
    ] = "srt",
    defocus_mm: Annotated[
        float, typer.Option(help="Subreflector (feed) offset of the plus map along +z, mm.")
    ] = 27.0,
    frequency_ghz: Annotated[float, typer.Option(help="Observing frequency, GHz (> 0).")] = 22.23,
    taper_db: Annotated[
        float | None,
        typer.Option(
            help="Fix the Gaussian edge taper, dB (default: the one, 0-30 dB, that misfits least)."
        ),
    ] = None,
    starts: Annotated[
        int,
        typer.Option(min=1, help="Starts: zero phase, then smooth random ones, count."),
    ] = 5,
    noise_draws: Annotated[
        int,
        typer.Option(
            min=0, help="Noise replicas of the maps for the sigmas, count (0: none, else >= 2)."
        ),
    ] = 10,
    strokes: Annotated[
        Path | None,
        typer.Option(
            help="Also write the actuator strokes from the map to this CSV (default: none)."
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
):
    """Retrieve the aperture phase from the three maps by Misell's algorithm."""
    from dishsurf.holography.misell import retrieve_phase
    from dishsurf.io.atomic import check_output_file

    _finite_positive("--frequency-ghz", frequency_ghz)
    _finite_positive("--defocus-mm", defocus_mm)
    if strokes is not None:
        check_output_file(strokes, inputs=[in_focus, minus, plus], option="--strokes")
    tel = load_telescope(telescope)
    require_on_axis(tel)
    maps = _three_maps(minus, in_focus, plus, defocus_mm, frequency_ghz)
    res = retrieve_phase(tel, maps, starts=starts, noise_draws=noise_draws,
                         taper_db="fit" if taper_db is None else taper_db)  # fmt: skip
    doc = {
        "telescope": tel.name,
        "frequency_ghz": frequency_ghz,
        "defocus_mm": [-defocus_mm, 0.0, defocus_mm],
        "maps": [str(minus), str(in_focus), str(plus)],
        "definitions": {
            "misfit": "RMS of model - measured amplitude over the measured pixels, all maps, "
            "relative to the measured",
            "rms_path": "illumination-weighted RMS of the path error, piston and tilt removed",
            "rms_normal": "normal surface error, dn = phi lambda sqrt(1+(r/2F)^2)/(4 pi), "
            "F the primary's focal length, piston and tilt removed",
            "zernike": "illumination-weighted projection of the phase on Z_nm, orders 1-5 "
            "(Noll unit RMS), rad",
            "sigmas": "spread over the starts within 5 % of the best misfit and over "
            "replicas with the maps' border noise added",
        },
        **res.summary(),
    }
    if strokes is not None and res.converged:  # no strokes from a retrieval that did not
        doc["strokes"] = _normal_map_strokes(
            tel, res, "retrieve", [minus, in_focus, plus], frequency_ghz, strokes
        )
    if as_json:
        print(json.dumps(doc, indent=1))
    else:
        best = res.starts[res.best]
        print(
            f"Misell: {len(best.misfit)} iterations, misfit {best.final_misfit:.4f}, taper "
            f"{res.taper_db:.1f} dB; path RMS {res.rms_path_m * 1e6:.0f} um, normal RMS "
            f"{res.rms_normal_m * 1e6:.0f} um, phase efficiency {res.efficiency:.3f}, "
            f"{res.seconds:.1f} s"
        )
        if strokes is not None and res.converged:
            print(f"strokes: {strokes}")
    if not res.converged:
        import sys

        print(f"error: the retrieval did not converge within {len(res.starts[res.best].misfit)} "
              "iterations", file=sys.stderr)  # fmt: skip
        raise typer.Exit(3)


def _normal_map_strokes(tel, res, command, maps, frequency_ghz, path):
    """Strokes from an OOF or Misell normal map to ``path``; the stage's summary."""
    from dishsurf.actuators.corrections import stroke_csv_text
    from dishsurf.holography.handoff import correct_normal_map
    from dishsurf.io.atomic import write_text

    corr, n = correct_normal_map(tel, res)
    header = {
        "source": f"dishsurf holo {command} " + " ".join(Path(m).name for m in maps),
        "telescope": tel.name,
        "frequency_ghz": repr(float(frequency_ghz)),
    }
    write_text(path, stroke_csv_text(corr.strokes, header=header), option="--strokes")
    return {"file": str(path), "n_panel_samples": n, "surface_best_fit": corr.summary()}


def _not_converged(orders):
    import sys

    print(f"error: the fit did not converge at order {', '.join(map(str, orders))}",
          file=sys.stderr)  # fmt: skip
    return 3


def _plot_oof(fit, maps, path):
    """The phase map and data, model, residual of each map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dishsurf.io.atomic import write_bytes

    data = maps.normalised
    fig, axes = plt.subplots(3, 4, figsize=(14, 10))
    ext = [fit.x_m[0], fit.x_m[-1], fit.x_m[0], fit.x_m[-1]]
    for d, label in enumerate(("minus", "in focus", "plus")):
        for j, (img, title) in enumerate(
            ((data[d], "data"), (fit.model[d], "model"), (data[d] - fit.model[d], "residual"))
        ):
            im = axes[d, j].imshow(img, origin="lower")
            axes[d, j].set_title(f"{label}: {title}")
            fig.colorbar(im, ax=axes[d, j])
    im = axes[0, 3].imshow(fit.normal_m * 1e6, origin="lower", extent=ext)
    axes[0, 3].set(title=f"normal error, um (order {fit.order})", xlabel="x, m", ylabel="y, m")
    fig.colorbar(im, ax=axes[0, 3])
    for ax in axes[1:, 3]:
        ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    write_bytes(path, buf.getvalue(), option="--plot")
