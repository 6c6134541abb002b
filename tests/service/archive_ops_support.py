"""Helpers of the archive's export, retention and backup tests: epochs measured by a stub."""

import json
from pathlib import Path

from dishsurf.service.ingest import Inbox, Worker
from service.service_support import drop, fake_epoch, retime


def stub_measure(reference_dir, epoch_dir, out):
    """Products whose numbers are a known function of the epoch's elevation (the truth).

    RMS 0.01 mm per degree of elevation, pointing -2 arcsec per degree in elevation,
    the feed moved 0.1 mm per degree along z; camera C2 fails above 60 deg.
    """
    meta = json.loads((Path(epoch_dir) / "epoch.json").read_text())
    el = meta["elevation_deg"]
    cameras = [{"id": "C1", "ok": True}, {"id": "C2", "ok": el <= 60, "reason": "glare"}]
    summary = {
        "rms_normal_targets_mm": 0.01 * el,
        "rms_normal_actuators_mm": 0.02 * el,
        "n_targets_used": int(el),
        "pointing_el_arcsec": -2.0 * el,
        "pointing_xel_arcsec": 1.0,
        "feed_correction_mm": [0.0, 0.0, 0.1 * el],
        "cameras": cameras,
        "timings_s": {"solve_s": 0.01},
    }
    out.mkdir(parents=True)
    (out / "surface.csv").write_text(f"el,{el}\n")
    (out / "summary.json").write_text(json.dumps(summary))
    return []


def drop_epochs(inbox, made, elevations, *, start_minute=1, reference=True):
    """Drop a reference at 00:00 (optional) and one epoch per elevation, a minute apart.

    Returns the content ids, reference first.
    """
    ids = []
    if reference:
        ref = fake_epoch(made / "ref", "2026-01-01T00:00:00Z", reference=True)
        ids.append(retime(ref, "2026-01-01T00:00:00Z"))
        drop(ref, inbox.inbox)
    for i, el in enumerate(elevations, start_minute):
        e = fake_epoch(made / f"e{i}", "x", seed=i)
        ids.append(retime(e, f"2026-01-01T{i // 60:02d}:{i % 60:02d}:00Z", elevation_deg=el))
        drop(e, inbox.inbox)
    return ids


def archive_epochs(a, log, tmp_path, elevations, **worker_options):
    """A reference and one epoch per elevation (see :func:`drop_epochs`), all archived."""
    inbox = Inbox(a, log, tmp_path / "inbox")
    ids = drop_epochs(inbox, tmp_path / "made", elevations)
    inbox.scan()
    worker = Worker(a, log, measure=stub_measure, **worker_options)
    while worker.process_one() is not None:
        pass
    return ids
