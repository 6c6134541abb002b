"""A service process whose worker writes stub products slowly: to be killed by the tests.

Usage: python service_stub.py ROOT SEED [DATABASE_URL [ANCHOR_FILE]]. Prints "ready"
once it watches the inbox (ROOT/inbox) and runs until killed. With an anchor file the
audit chain's head is anchored there each poll, as ``dishsurf serve`` does.
"""

import hashlib
import sys
import threading
import time

import numpy as np

from dishsurf.io.atomic import FolderWriter
from dishsurf.io.epoch import read_epoch_meta
from dishsurf.io.strict_json import json_text
from dishsurf.service.archive import Archive
from dishsurf.service.audit import AuditLog, start_anchoring
from dishsurf.service.ingest import Inbox, Worker, run_loop

KEY = b"0123456789abcdef0123456789abcdef"


def stub_measure(rng):
    """Products that depend on the epoch alone, written in steps with pauses between."""

    def measure(reference_dir, epoch_dir, out):
        meta = read_epoch_meta(epoch_dir)
        cid = meta["content_id"]
        strokes = np.frombuffer(hashlib.sha256(cid.encode()).digest(), dtype=np.uint8) / 100.0
        with FolderWriter(out, marker="summary.json") as w:
            time.sleep(rng.uniform(0.0, 0.1))
            w.write_text("actuators.csv", "stroke_mm\n" + "\n".join(map(repr, strokes)) + "\n")
            time.sleep(rng.uniform(0.0, 0.1))
            doc = {
                "format": "dishsurf-measurement/1",
                "epoch": cid,
                "cameras": [{"id": c["id"], "ok": True, "reason": ""} for c in meta["cameras"]],
                "timings_s": {"stub_s": 0.1},
            }
            w.write_text("summary.json", json_text(doc) + "\n")
        time.sleep(rng.uniform(0.0, 0.05))
        return []

    return measure


def main(root, seed, url=None, anchor_file=None):
    rng = np.random.default_rng(seed)
    archive = Archive(root, url or None)
    log = AuditLog(archive.engine, KEY, anchor_file=anchor_file)
    if anchor_file:
        log.anchor()
        start_anchoring(log, interval_s=0.1, stop=threading.Event())
    inbox = Inbox(archive, log, f"{root}/inbox", settle_s=1000.0)
    worker = Worker(archive, log, measure=stub_measure(rng))
    print("ready", flush=True)
    run_loop(inbox, worker, threading.Event(), poll_interval_s=0.02)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), *sys.argv[3:5])
