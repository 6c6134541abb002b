"""The epoch directory: every camera's frames of one epoch, described by ``epoch.json``.

Layout::

    epoch.json        format "dishsurf-epoch/2", telescope, time_utc, elevation_deg,
                      temperature_c, reference, exposures, seed, optional weather
                      (:data:`WEATHER_FIELDS`) and one entry per camera:
                      {"id", "file", "kind": "full" | "roi", "width_px", "height_px", ...};
                      "files": {name: {"sha256", "bytes"}} of every other file,
                      "geometry_digest" (:func:`geometry_digest` of the telescope the
                      frames were taken with) and "content_id" (SHA-256 of the rest
                      of epoch.json in canonical form: the epoch's identity)
    <id>.tif          full frames: one uncompressed, contiguous (memory-mappable) TIFF,
                      shape (n, H, W) uint16
    <id>.roi.npy      ROI readout: windows (K, n, h, w) uint16 (memory-mapped on reading)
    <id>.origins.npy  their origins (K, 2) int (u0, v0)
    truth.json        optional: what a simulator knows (never read by the measurement)

``epoch.json`` is the completion marker: written last, so a directory without it is
an unfinished epoch, and :func:`write_epoch` writes the whole folder aside and swaps
it in (:class:`dishsurf.io.atomic.FolderWriter`). Reading never stops at one bad
camera: a missing, truncated, unreadable, wrong-size or (with ``verify``) altered file
marks that camera failed, with a one-line reason, and the rest is read. Epochs of
format ``dishsurf-epoch/1`` (no checksums, no geometry digest) are read with a
warning.

Examples
--------
>>> import tempfile
>>> frames = {"C1": np.zeros((2, 4, 6), dtype=np.uint16)}
>>> with tempfile.TemporaryDirectory() as d:
...     _ = write_epoch(d, telescope_name="demo", meta={"elevation_deg": 45.0}, frames=frames)
...     ep = read_epoch(d)
...     ep.sources["C1"].shape, ep.failed
((2, 4, 6), {})
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.io.atomic import FolderWriter, recover, require_complete
from dishsurf.io.strict_json import finite_or_none, json_text
from dishsurf.photogrammetry.frames import RoiFrames, TiffFrames

__all__ = [
    "EPOCH_FORMAT",
    "EPOCH_JSON",
    "TRUTH_JSON",
    "WEATHER_FIELDS",
    "Epoch",
    "canonical_time_utc",
    "content_id",
    "epoch_in_memory",
    "epoch_weather",
    "geometry_digest",
    "read_epoch",
    "read_epoch_meta",
    "read_truth",
    "write_epoch",
]

EPOCH_FORMAT = "dishsurf-epoch/2"
# Read with a warning: no checksums, no geometry digest, no content id.
_OLD_FORMATS = ("dishsurf-epoch/1",)
EPOCH_JSON = "epoch.json"
TRUTH_JSON = "truth.json"

# Optional weather of the epoch (numbers; absent in files written before them):
# temperature gradients along the local vertical and away from the dish axis as the
# sensors read them and the sensors' 1-sigma per component (the measurement corrects
# refraction by them: dishsurf.photogrammetry.refraction), the turbulence jitter of
# one exposure's centroid and the exposure cadence (dishsurf.simulate.atmosphere).
WEATHER_FIELDS = (
    "temperature_c",
    "vertical_gradient_k_per_m",
    "radial_gradient_k_per_m",
    "gradient_sigma_k_per_m",
    "turbulence_px",
    "exposure_interval_s",
)
# Keys of epoch.json that write_epoch fills itself.
_OWN_KEYS = ("format", "telescope", "cameras", "files", "content_id", "geometry_digest")
# Decimals of the canonical geometry: 1 um, 1e-9 rad, 1e-6 of a pixel or mm.
_DECIMALS = 6


def _sha256(path):
    """SHA-256 of a file, hex, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _canonical(doc):
    """``doc`` as canonical JSON bytes: sorted keys, no spaces, non-finite as null."""
    plain = finite_or_none(doc)
    return json.dumps(plain, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def content_id(doc):
    """The identity of an epoch: SHA-256 of its ``epoch.json`` without ``content_id``.

    The manifest lists every file's SHA-256, so this id changes with any byte of the
    epoch, and only then.
    """
    return hashlib.sha256(
        _canonical({k: v for k, v in doc.items() if k != "content_id"})
    ).hexdigest()


def geometry_digest(telescope):
    """SHA-256 of a telescope's acquisition geometry in canonical form.

    What the frames of an epoch depend on: each mounted camera's id, sensor, lens
    (focal length, pixel size, principal point, distortion) and pose; each target's
    and reference target's id and position. Not the description's text: adding
    fields that do not change this geometry (optics, a structure model) keeps the
    epochs of a telescope valid. Lengths are rounded to 1 um and angles to 1e-9 rad
    (as rotation-matrix elements), so float noise does not change the digest.

    Parameters
    ----------
    telescope : dishsurf.telescope.Telescope
        The description.

    Returns
    -------
    str
        64 hex digits.
    """

    def r(values):
        return np.round(np.asarray(values, dtype=float), _DECIMALS).tolist()

    cameras = []
    for mc in telescope.cameras_mounted:
        k, pose = mc.camera.intrinsics, mc.camera.pose
        cameras.append(
            {
                "id": mc.id,
                "sensor_px": [int(k.width_px), int(k.height_px)],
                "focal_length_mm": r(k.focal_length_m * 1e3),
                "pixel_size_um": r(k.pixel_size_m * 1e6),
                "principal_point_px": None
                if k.principal_point_px is None
                else r(k.principal_point_px),
                "distortion": r(k.distortion),
                "centre_m": r(pose.centre_m),
                "rotation": r(pose.rotation.as_matrix()),
            }
        )
    tt, rt = telescope.target_table, telescope.reference_table
    doc = {
        "cameras": cameras,
        "targets": [[i, *r(p)] for i, p in zip(tt.ids, tt.xyz_m, strict=True)],
        "references": [[i, *r(p)] for i, p in zip(rt.ids, rt.xyz_m, strict=True)],
    }
    return hashlib.sha256(_canonical(doc)).hexdigest()


def _safe_id(camera_id):
    cam = str(camera_id)
    if not cam or cam != Path(cam).name or cam.startswith("."):
        raise InputError(f"camera id {camera_id!r} cannot name a file")
    return cam


def write_epoch(
    out_dir,
    *,
    telescope_name,
    meta,
    frames,
    truth=None,
    camera_meta=None,
    geometry_digest=None,
):
    """Write one epoch directory, whole or not at all.

    The folder is written aside and swapped in for ``out_dir``
    (:class:`~dishsurf.io.atomic.FolderWriter`): an existing ``out_dir`` is replaced
    whole, never mixed with the new epoch. Refusing to replace a user's folder is the
    caller's choice (:func:`dishsurf.io.atomic.check_output_folder`).

    Parameters
    ----------
    out_dir : str or Path
        The directory. Its parent must exist.
    telescope_name : str
        Name of the telescope description the frames belong to.
    meta : dict
        ``elevation_deg`` (required), ``time_utc`` (ISO 8601; default now),
        ``temperature_c``, ``reference`` (bool), ``exposures`` (default from the
        frames), ``seed``; the optional weather numbers of :data:`WEATHER_FIELDS`
        (written only when given); any other keys are kept as they are.
    frames : dict
        Camera id -> ``(n, H, W)`` uint16 array (full frames; a 2-D array is one
        exposure) or :class:`~dishsurf.photogrammetry.frames.RoiFrames`.
    truth : dict, optional
        Written as ``truth.json`` when given.
    camera_meta : dict, optional
        Camera id -> dict of extra keys for its ``epoch.json`` entry (for example a
        simulator's ``exposure_scale_dn_m2``).
    geometry_digest : str, optional
        :func:`geometry_digest` of the telescope the frames were taken with; readers
        given a telescope then refuse an epoch of another geometry.

    Returns
    -------
    Path
        The path of ``epoch.json``.

    Raises
    ------
    InputError
        Frames that are not 16-bit, of inconsistent exposure counts, a missing
        ``elevation_deg``, or keys in ``meta`` that the writer owns.
    """
    out = Path(out_dir)
    meta = dict(meta)
    clash = [k for k in _OWN_KEYS if k in meta]
    if clash:
        raise InputError(f"meta must not set {', '.join(clash)}: write_epoch fills them")
    if "elevation_deg" not in meta:
        raise InputError("meta needs elevation_deg")
    epoch_weather(meta)
    camera_meta = dict(camera_meta or {})
    prepared = []
    counts = set()
    for cam_id, data in frames.items():
        cam = _safe_id(cam_id)
        if isinstance(data, RoiFrames):
            origins = np.asarray(data.origins)
            windows = np.asarray(data.windows)
            if windows.dtype != np.uint16 or windows.ndim != 4:
                raise InputError(f"camera {cam}: ROI windows must be (K, n, h, w) uint16")
            if origins.shape != (windows.shape[0], 2):
                raise InputError(f"camera {cam}: ROI origins must be ({windows.shape[0]}, 2)")
            n = windows.shape[1]
            entry = {
                "id": cam,
                "file": f"{cam}.roi.npy",
                "origins_file": f"{cam}.origins.npy",
                "kind": "roi",
                "width_px": int(data.width_px),
                "height_px": int(data.height_px),
            }
            prepared.append((entry, ("roi", origins.astype(np.int64), windows)))
        else:
            arr = np.asarray(data)
            if arr.ndim == 2:
                arr = arr[None]
            if arr.dtype != np.uint16 or arr.ndim != 3:
                raise InputError(
                    f"camera {cam}: frames must be (n, H, W) uint16, got {arr.dtype} {arr.shape}"
                )
            n = arr.shape[0]
            entry = {
                "id": cam,
                "file": f"{cam}.tif",
                "kind": "full",
                "width_px": int(arr.shape[2]),
                "height_px": int(arr.shape[1]),
            }
            prepared.append((entry, ("full", arr)))
        extra = dict(camera_meta.get(cam_id, {}))
        if set(extra) & set(entry):
            raise InputError(
                f"camera {cam}: camera_meta must not set {sorted(set(extra) & set(entry))}"
            )
        entry.update(extra)
        counts.add(n)
    if len(counts) > 1:
        raise InputError(f"cameras hold different numbers of exposures: {sorted(counts)}")
    n_exp = counts.pop() if counts else meta.get("exposures")
    if meta.get("exposures", n_exp) != n_exp:
        raise InputError(f"meta says {meta['exposures']} exposures, the frames hold {n_exp}")

    import tifffile

    files = {}
    with FolderWriter(out, marker=EPOCH_JSON) as w:

        def record(name):
            path = w.staging / name
            files[name] = {"sha256": _sha256(path), "bytes": path.stat().st_size}

        for entry, payload in prepared:
            if payload[0] == "full":
                # contiguous: one uncompressed strip run, which TiffFrames memory-maps.
                # minisblack: tifffile would take an (n, H, W) stack with n = 3 or 4 as RGB.
                tifffile.imwrite(
                    w.path(entry["file"]), payload[1], contiguous=True, photometric="minisblack"
                )
                record(entry["file"])
            else:
                # Plain .npy, memory-mapped on reading: only the windows measured are read.
                np.save(w.path(entry["file"]), payload[2])
                np.save(w.path(entry["origins_file"]), payload[1])
                record(entry["file"])
                record(entry["origins_file"])
        if truth is not None:
            w.write_text(TRUTH_JSON, json_text(truth, indent=1) + "\n")
            record(TRUTH_JSON)
        doc = {
            "format": EPOCH_FORMAT,
            "telescope": str(telescope_name),
            "time_utc": meta.pop("time_utc", None) or _now_utc(),
            "elevation_deg": meta.pop("elevation_deg"),
            "temperature_c": meta.pop("temperature_c", None),
            "reference": bool(meta.pop("reference", False)),
            "exposures": n_exp,
            "seed": meta.pop("seed", None),
            "geometry_digest": geometry_digest,
        }
        meta.pop("exposures", None)
        doc.update(meta)
        doc["cameras"] = [entry for entry, _ in prepared]
        doc["files"] = files
        doc["content_id"] = content_id(doc)
        w.write_text(EPOCH_JSON, json_text(doc, indent=1) + "\n")
    return out / EPOCH_JSON


def _now_utc():
    return datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def canonical_time_utc(text, *, what="time_utc"):
    """An ISO 8601 time with its offset as the one canonical UTC text of its instant.

    ``YYYY-MM-DDTHH:MM:SS.ffffffZ``, always 27 characters: two texts of one instant
    (``2026-01-01T02:00:00+02:00`` and ``2026-01-01T00:00:00Z``) give the same text,
    and text order is time order, so a database compares and sorts them as text.

    Parameters
    ----------
    text : str
        An ISO 8601 date and time with ``Z`` or a ``+HH:MM`` offset.
    what : str
        The name used in the message.

    Returns
    -------
    str

    Raises
    ------
    InputError
        Not an ISO 8601 time, or one without an offset (local time of an unknown zone).

    Examples
    --------
    >>> canonical_time_utc("2026-01-01T02:00:00+02:00")
    '2026-01-01T00:00:00.000000Z'
    """
    expected = "expected ISO 8601 with its offset such as 2026-01-01T00:00:00Z"
    try:
        t = datetime.fromisoformat(text)
    except (TypeError, ValueError):
        raise InputError(f"{what} {text!r} is not a time; {expected}") from None
    if t.utcoffset() is None:
        raise InputError(f"{what} {text!r} has no offset (Z or +HH:MM); {expected}")
    try:
        t = t.astimezone(UTC)
    except OverflowError:
        raise InputError(f"{what} {text!r} is out of range in UTC; {expected}") from None
    # isoformat pads the year to four digits, strftime's %Y does not everywhere.
    return t.replace(tzinfo=None).isoformat(timespec="microseconds") + "Z"


@dataclass(frozen=True)
class Epoch:
    """One epoch directory as read.

    Attributes
    ----------
    path : Path
        The directory.
    meta : dict
        ``epoch.json`` as written (its ``cameras`` list included).
    cameras : dict
        Camera id -> its ``epoch.json`` entry.
    sources : dict
        Camera id -> :class:`~dishsurf.photogrammetry.frames.FrameSource` for every
        camera that was read.
    failed : dict
        Camera id -> one-line reason for every camera that could not be read (with a
        telescope: also its cameras that the epoch lacks).
    notes : tuple of str
        One-line notes of the reading, e.g. an epoch of the geometry a calibration
        calibrates, read with the calibrated description.
    """

    path: Path
    meta: dict
    cameras: dict
    sources: dict
    failed: dict
    notes: tuple = ()

    @property
    def reference(self):
        """Whether this is a reference epoch."""
        return bool(self.meta.get("reference", False))

    @property
    def exposures(self):
        """Exposures per camera."""
        return self.meta.get("exposures")

    @property
    def content_id(self):
        """The epoch's identity (SHA-256 of its manifest), None for format /1."""
        return self.meta.get("content_id")


def _load_meta(directory):
    recover(directory, marker=EPOCH_JSON)
    require_complete(directory, EPOCH_JSON, what="epoch")
    path = directory / EPOCH_JSON
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(
            f"{path} line {line}: byte 0x{data[exc.start]:02x} is not UTF-8; expected UTF-8 JSON"
        ) from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path} line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: expected a JSON object")
    fmt = meta.get("format")
    if fmt in _OLD_FORMATS:
        warnings.warn(
            f"{path}: format {fmt}, read without checksums or geometry check; "
            f"write it again as {EPOCH_FORMAT}",
            DishsurfWarning,
            stacklevel=3,
        )
    elif fmt != EPOCH_FORMAT:
        raise InputError(f"{path}: format is {fmt!r}, expected {EPOCH_FORMAT!r}")
    for key, kind in (("telescope", str), ("cameras", list)):
        if not isinstance(meta.get(key), kind):
            raise InputError(f"{path}: {key} missing or not a {kind.__name__}")
    if fmt == EPOCH_FORMAT:
        _check_manifest(path, meta)
    n = meta.get("exposures")
    if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 1):
        raise InputError(f"{path}: exposures = {n!r}, expected a positive integer")
    cameras = {}
    for i, entry in enumerate(meta["cameras"]):
        if not isinstance(entry, dict):
            raise InputError(f"{path}: cameras[{i}] is not an object")
        missing = [k for k in ("id", "file", "kind", "width_px", "height_px") if k not in entry]
        if missing:
            raise InputError(f"{path}: cameras[{i}] lacks {', '.join(missing)}")
        if not isinstance(entry["id"], str) or not entry["id"]:
            raise InputError(
                f"{path}: cameras[{i}].id = {entry['id']!r}, expected a camera id string"
            )
        if entry["id"] in cameras:
            raise InputError(
                f"{path}: cameras[{i}].id = {entry['id']!r} is listed twice, expected each "
                "camera once"
            )
        cameras[entry["id"]] = entry
    return meta, cameras


def _check_manifest(path, meta):
    """The /2 manifest's own fields: files, content id, digest, all well formed."""
    files = meta.get("files")
    if not isinstance(files, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("sha256"), str) and isinstance(v.get("bytes"), int)
        for v in files.values()
    ):
        raise InputError(f"{path}: files must map each file to {{sha256, bytes}}")
    digest = meta.get("geometry_digest")
    if digest is not None and not isinstance(digest, str):
        raise InputError(f"{path}: geometry_digest = {digest!r}, expected a hex string or null")
    if meta.get("content_id") != content_id(meta):
        raise InputError(
            f"{path}: content_id does not match the manifest (epoch.json was edited); "
            "an epoch is not to be changed after it was written"
        )


def _check_file(directory, meta, name, verify):
    """Refuse a file the /2 manifest does not list, or whose size or hash differ."""
    files = meta.get("files")
    if files is None:  # format /1
        return
    if name not in files:
        raise InputError(f"{name} is not in the manifest of {EPOCH_JSON}")
    path = directory / name
    if not path.is_file():
        return  # the camera's reader names the missing file
    size = path.stat().st_size
    if size != files[name]["bytes"]:
        how = "truncated" if size < files[name]["bytes"] else "longer than written"
        raise InputError(
            f"{name} is {how} ({size} bytes, the manifest says {files[name]['bytes']})"
        )
    if verify and _sha256(path) != files[name]["sha256"]:
        raise InputError(f"{name} does not match its SHA-256 in {EPOCH_JSON} (altered)")


def _sensor_size(entry, telescope):
    """(width, height) to expect, and a reason when the entry disagrees with the telescope."""
    w, h = entry["width_px"], entry["height_px"]
    if not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in (w, h)):
        return None, f"width_px, height_px = {w!r}, {h!r}: expected positive integers"
    if telescope is None:
        return (w, h), None
    tw, th = telescope.camera(entry["id"]).spec.sensor_px
    if (w, h) != (tw, th):
        return None, (f"epoch.json gives {w} x {h} px, the telescope's sensor is {tw} x {th} px")
    return (w, h), None


def _open_full(directory, entry, size, n):
    cam = entry["id"]
    path = directory / entry["file"]
    if not path.is_file():
        raise InputError(f"camera {cam}: no frame file {entry['file']}")
    w, h = size
    if n is not None:
        need = 2 * n * w * h
        have = path.stat().st_size
        if have < need:
            raise InputError(
                f"camera {cam}: {entry['file']} is truncated ({have} bytes, "
                f"{n} frames of {w} x {h} px need {need})"
            )
    src = TiffFrames(cam, str(path), expected_shape=(h, w))
    if n is not None and src.n_exposures != n:
        raise InputError(
            f"camera {cam}: {entry['file']} holds {src.n_exposures} exposures, not {n}"
        )
    return src


def _open_roi(directory, entry, size, n):
    cam = entry["id"]
    path = directory / entry["file"]
    if not path.is_file():
        raise InputError(f"camera {cam}: no ROI file {entry['file']}")
    origins_file = entry.get("origins_file")
    if not origins_file or not (directory / origins_file).is_file():
        raise InputError(f"camera {cam}: no ROI origins file {origins_file}")
    try:
        origins = np.load(directory / origins_file, allow_pickle=False)
        windows = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"camera {cam}: cannot read {entry['file']} ({exc})") from None
    if windows.dtype != np.uint16 or windows.ndim != 4:
        raise InputError(
            f"camera {cam}: {entry['file']} windows are {windows.dtype} {windows.shape}, "
            "expected (K, n, h, w) uint16"
        )
    k = windows.shape[0]
    if origins.shape != (k, 2) or not np.issubdtype(origins.dtype, np.integer):
        raise InputError(
            f"camera {cam}: {entry['file']} origins are {origins.dtype} {origins.shape}, "
            f"expected ({k}, 2) integers"
        )
    if n is not None and windows.shape[1] != n:
        raise InputError(
            f"camera {cam}: {entry['file']} holds {windows.shape[1]} exposures, not {n}"
        )
    w, h = size
    rh, rw = windows.shape[2:]
    if k and (
        origins.min() < 0 or np.any(origins[:, 0] + rw > w) or np.any(origins[:, 1] + rh > h)
    ):
        raise InputError(
            f"camera {cam}: {entry['file']} has ROIs of {rw} x {rh} px outside the "
            f"{w} x {h} px sensor"
        )
    return RoiFrames(cam, origins.astype(np.int64), windows, w, h)


def read_epoch(directory, *, telescope=None, verify=False, accept_geometry=False):
    """Read an epoch directory; bad cameras are reported, not raised.

    Parameters
    ----------
    directory : str or Path
        The epoch directory.
    telescope : dishsurf.telescope.Telescope, optional
        When given: the epoch must be of this telescope, every frame must have its
        camera's sensor size, cameras it does not know fail, and its cameras that the
        epoch lacks are listed as failed; and the epoch's geometry digest must be
        the telescope's, or one its calibration descends from (its parent or an
        ancestor in ``[calibration]``: the epoch is then read with the calibrated
        geometry, and :attr:`Epoch.notes` says so).
    verify : bool
        Check every file's SHA-256 against the manifest (reads every byte; without
        it, files are checked by size).
    accept_geometry : bool
        Read an epoch whose geometry digest is not the telescope's.

    Returns
    -------
    Epoch

    Raises
    ------
    InputError
        ``epoch.json`` missing, malformed or edited, of another telescope, or (unless
        ``accept_geometry``) of another camera and target geometry.
    """
    d = Path(directory)
    meta, cameras = _load_meta(d)
    if telescope is not None and meta["telescope"] != telescope.name:
        raise InputError(
            f"{d}: an epoch of telescope {meta['telescope']!r}, not {telescope.name!r}"
        )
    digest = meta.get("geometry_digest")
    notes = []
    if telescope is not None and digest is not None and not accept_geometry:
        current = geometry_digest(telescope)
        lineage = tuple(getattr(telescope, "geometry_lineage", ()))
        if digest != current and digest in lineage:
            k = lineage.index(digest)
            which = "the parent" if k == 0 else f"ancestor {k}"
            notes.append(
                f"{d.name}: taken with geometry {digest[:12]}, {which} of calibration "
                f"{telescope.calibration.id!r} ({telescope.calibration.date}); read with the "
                f"calibrated geometry {current[:12]}"
            )
        elif digest != current:
            raise InputError(
                f"{d}: taken with another camera and target geometry than telescope "
                f"{telescope.name!r} describes now (geometry digest {digest[:12]}, "
                f"expected {current[:12]}"
                + (
                    f" or one of its calibration's lineage, {len(lineage)} digests"
                    if lineage
                    else ""
                )
                + "); pass --accept-geometry to read it anyway"
            )
    known = None if telescope is None else {mc.id for mc in telescope.cameras_mounted}
    n = meta.get("exposures")
    sources, failed = {}, {}
    for cam, entry in cameras.items():
        try:
            if known is not None and cam not in known:
                raise InputError(f"camera {cam}: not a camera of telescope {telescope.name}")
            name = entry["file"]
            if not isinstance(name, str) or not name or Path(name).name != name:
                raise InputError(f"camera {cam}: file {name!r} is not a plain file name")
            size, reason = _sensor_size(entry, telescope)
            if reason:
                raise InputError(f"camera {cam}: {reason}")
            for key in ("file", "origins_file"):
                if key in entry:
                    try:
                        _check_file(d, meta, entry[key], verify)
                    except InputError as exc:
                        raise InputError(f"camera {cam}: {exc}") from None
            if entry["kind"] == "full":
                sources[cam] = _open_full(d, entry, size, n)
            elif entry["kind"] == "roi":
                sources[cam] = _open_roi(d, entry, size, n)
            else:
                raise InputError(f"camera {cam}: kind {entry['kind']!r}, expected 'full' or 'roi'")
        except InputError as exc:
            failed[cam] = str(exc)
    if known is not None:
        for mc in telescope.cameras_mounted:
            if mc.id not in cameras:
                failed[mc.id] = f"camera {mc.id}: not in {EPOCH_JSON}"
    return Epoch(d, meta, cameras, sources, failed, tuple(notes))


def read_epoch_meta(directory):
    """An epoch directory's ``epoch.json``, validated, without opening any frames.

    What a command needs to find the telescope before it reads the epoch with it.

    Parameters
    ----------
    directory : str or Path
        The epoch directory.

    Returns
    -------
    dict

    Raises
    ------
    InputError
        ``epoch.json`` missing or malformed.
    """
    meta, _ = _load_meta(Path(directory))
    return meta


def epoch_weather(meta):
    """The weather numbers an ``epoch.json`` records (:data:`WEATHER_FIELDS`).

    Parameters
    ----------
    meta : dict
        ``epoch.json`` as read (or a writer's ``meta``).

    Returns
    -------
    dict
        Field -> float of the fields present and not null; empty for files without.

    Examples
    --------
    >>> epoch_weather({"temperature_c": 12.5, "turbulence_px": None})
    {'temperature_c': 12.5}
    """
    out = {}
    for key in WEATHER_FIELDS:
        value = meta.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or value != value:
            raise InputError(f"epoch.json {key} must be a number, got {value!r}")
        out[key] = float(value)
    return out


def read_truth(directory):
    """The ``truth.json`` of an epoch directory, or None when it has none.

    Parameters
    ----------
    directory : str or Path
        The epoch directory.

    Returns
    -------
    dict or None

    Raises
    ------
    InputError
        The file exists but is not valid JSON.
    """
    path = Path(directory) / TRUTH_JSON
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None


def epoch_in_memory(telescope_name, frames, *, meta=None):
    """An :class:`Epoch` of frames held in memory (a simulation not written to disk).

    Parameters
    ----------
    telescope_name : str
        The telescope the frames are of.
    frames : dict
        Camera id -> ``(n, H, W)`` uint16 array or
        :class:`~dishsurf.photogrammetry.frames.RoiFrames`.
    meta : dict, optional
        Extra ``epoch.json``-like entries (elevation_deg, ...).

    Returns
    -------
    Epoch
    """
    from dishsurf.photogrammetry.frames import ArrayFrames

    cams = [{"id": k} for k in frames]
    doc = {**(meta or {}), "telescope": telescope_name, "cameras": cams}
    sources = {k: v if isinstance(v, RoiFrames) else ArrayFrames(k, v) for k, v in frames.items()}
    return Epoch(None, doc, {c["id"]: c for c in cams}, sources, {})
