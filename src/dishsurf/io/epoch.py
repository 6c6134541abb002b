"""The epoch directory: every camera's frames of one epoch, described by ``epoch.json``.

Layout::

    epoch.json        format "dishsurf-epoch/1", telescope, time_utc, elevation_deg,
                      temperature_c, reference, exposures, seed and one entry per camera:
                      {"id", "file", "kind": "full" | "roi", "width_px", "height_px", ...}
    <id>.tif          full frames: one uncompressed, contiguous (memory-mappable) TIFF,
                      shape (n, H, W) uint16
    <id>.roi.npy      ROI readout: windows (K, n, h, w) uint16 (memory-mapped on reading)
    <id>.origins.npy  their origins (K, 2) int (u0, v0)
    truth.json        optional: what a simulator knows (never read by the measurement)

``epoch.json`` is written last, so a directory without it is an unfinished epoch.
Reading never stops at one bad camera: a missing, truncated, unreadable or wrong-size
file marks that camera failed, with a one-line reason, and the rest is read.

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

import json
import math
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.photogrammetry.frames import RoiFrames, TiffFrames

__all__ = [
    "EPOCH_FORMAT",
    "EPOCH_JSON",
    "TRUTH_JSON",
    "Epoch",
    "epoch_in_memory",
    "read_epoch",
    "read_epoch_meta",
    "read_truth",
    "write_epoch",
]

EPOCH_FORMAT = "dishsurf-epoch/1"
EPOCH_JSON = "epoch.json"
TRUTH_JSON = "truth.json"

# Keys of epoch.json that write_epoch fills itself.
_OWN_KEYS = ("format", "telescope", "cameras")


def _plain(value):
    """numpy values to JSON-ready Python values; non-finite floats become None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def _write_json(path, data):
    """Write JSON through a temporary file so that a reader never sees half of it."""
    text = json.dumps(_plain(data), indent=1, allow_nan=False)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _safe_id(camera_id):
    cam = str(camera_id)
    if not cam or cam != Path(cam).name or cam.startswith("."):
        raise InputError(f"camera id {camera_id!r} cannot name a file")
    return cam


def write_epoch(out_dir, *, telescope_name, meta, frames, truth=None, camera_meta=None):
    """Write one epoch directory.

    Parameters
    ----------
    out_dir : str or Path
        The directory (created if needed; files of the same names are replaced).
    telescope_name : str
        Name of the telescope description the frames belong to.
    meta : dict
        ``elevation_deg`` (required), ``time_utc`` (ISO 8601; default now),
        ``temperature_c``, ``reference`` (bool), ``exposures`` (default from the
        frames), ``seed``; any other keys are kept as they are.
    frames : dict
        Camera id -> ``(n, H, W)`` uint16 array (full frames; a 2-D array is one
        exposure) or :class:`~dishsurf.photogrammetry.frames.RoiFrames`.
    truth : dict, optional
        Written as ``truth.json`` when given.
    camera_meta : dict, optional
        Camera id -> dict of extra keys for its ``epoch.json`` entry (for example a
        simulator's ``exposure_scale_dn_m2``).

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

    out.mkdir(parents=True, exist_ok=True)
    for entry, payload in prepared:
        path = out / entry["file"]
        if payload[0] == "full":
            # contiguous: one uncompressed strip run, which TiffFrames memory-maps.
            # minisblack: tifffile would take an (n, H, W) stack with n = 3 or 4 for RGB.
            tifffile.imwrite(path, payload[1], contiguous=True, photometric="minisblack")
        else:
            # Plain .npy, memory-mapped on reading: only the windows measured are read.
            np.save(path, payload[2])
            np.save(out / entry["origins_file"], payload[1])
    if truth is not None:
        _write_json(out / TRUTH_JSON, truth)
    doc = {
        "format": EPOCH_FORMAT,
        "telescope": str(telescope_name),
        "time_utc": meta.pop("time_utc", None) or _now_utc(),
        "elevation_deg": meta.pop("elevation_deg"),
        "temperature_c": meta.pop("temperature_c", None),
        "reference": bool(meta.pop("reference", False)),
        "exposures": n_exp,
        "seed": meta.pop("seed", None),
    }
    meta.pop("exposures", None)
    doc.update(meta)
    doc["cameras"] = [entry for entry, _ in prepared]
    path = out / EPOCH_JSON
    _write_json(path, doc)
    return path


def _now_utc():
    return datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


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
    """

    path: Path
    meta: dict
    cameras: dict
    sources: dict
    failed: dict

    @property
    def reference(self):
        """Whether this is a reference epoch."""
        return bool(self.meta.get("reference", False))

    @property
    def exposures(self):
        """Exposures per camera."""
        return self.meta.get("exposures")


def _load_meta(directory):
    path = directory / EPOCH_JSON
    if not path.is_file():
        raise InputError(f"{directory}: no {EPOCH_JSON} (not an epoch directory, or unfinished)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: expected a JSON object")
    if meta.get("format") != EPOCH_FORMAT:
        raise InputError(f"{path}: format is {meta.get('format')!r}, expected {EPOCH_FORMAT!r}")
    for key, kind in (("telescope", str), ("cameras", list)):
        if not isinstance(meta.get(key), kind):
            raise InputError(f"{path}: {key} missing or not a {kind.__name__}")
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
        if entry["id"] in cameras:
            raise InputError(f"{path}: camera {entry['id']!r} is listed twice")
        cameras[str(entry["id"])] = entry
    return meta, cameras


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


def read_epoch(directory, *, telescope=None):
    """Read an epoch directory; bad cameras are reported, not raised.

    Parameters
    ----------
    directory : str or Path
        The epoch directory.
    telescope : dishsurf.telescope.Telescope, optional
        When given: the epoch must be of this telescope, every frame must have its
        camera's sensor size, cameras it does not know fail, and its cameras that the
        epoch lacks are listed as failed.

    Returns
    -------
    Epoch

    Raises
    ------
    InputError
        ``epoch.json`` missing or malformed, or of another telescope.
    """
    d = Path(directory)
    meta, cameras = _load_meta(d)
    if telescope is not None and meta["telescope"] != telescope.name:
        raise InputError(
            f"{d}: an epoch of telescope {meta['telescope']!r}, not {telescope.name!r}"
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
    return Epoch(d, meta, cameras, sources, failed)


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
