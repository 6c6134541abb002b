"""Study: the service killed at seeded random moments ends with every epoch archived once.

A service process (``tests/service/service_stub.py``: the inbox watcher and the worker
of ``dishsurf serve``, its measurement a stub that writes the same products slowly, in
steps; the audit chain anchored each poll) is started, fed a few epochs from the
inbox, and SIGKILLed after a seeded random delay, ``--kills`` times; then started once
more, fed the rest, and left to finish. ``--epochs`` counts the reference epoch. The
checks, on SQLite and on PostgreSQL (a throwaway cluster of the ``pgserver`` wheel,
started and removed by this script, ``tests/service/pg_cluster.py``):

* exactly ``--epochs`` epochs, all ``archived``, each archived once in the audit chain;
* one measurement row per measured epoch, no duplicate, each naming a complete product
  folder (its ``summary.json`` of that epoch; the folder named by its files' digest);
  no product or staging folder that no row names (``Archive.sweep`` finds nothing);
* ``PRAGMA integrity_check`` ok (SQLite);
* the audit chain verifies, its anchor file included.

Prints one JSON object per database: the figures and the seconds taken.

Usage (from the repository root)::

    .venv/bin/python scripts/study_service_kills.py --epochs 200 --kills 50
    .venv/bin/python scripts/study_service_kills.py --epochs 40 --kills 10 --backend sqlite
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import sqlalchemy as sa

HERE = Path(__file__).resolve().parent
SRC, STUB = HERE.parent / "src", HERE.parent / "tests" / "service"
sys.path[:0] = [str(SRC), str(STUB.parent)]

from dishsurf.service.archive import Archive, audit, epochs, measurements, tree_digest  # noqa: E402
from dishsurf.service.audit import AuditLog  # noqa: E402
from service.service_support import KEY, drop, fake_epoch  # noqa: E402


def _start(root, seed, url, anchor):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), str(STUB)])}
    cmd = [sys.executable, str(STUB / "service_stub.py"), str(root), str(seed), url or "", anchor]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, env=env)
    if p.stdout.readline().strip() != b"ready":
        raise RuntimeError("the service stub did not start")
    return p


def _kill(p):
    p.send_signal(signal.SIGKILL)
    p.wait()
    p.stdout.close()


def _time_utc(k):
    """The k-th epoch's time: a minute apart, after the reference's (2026-01-01T00:00:00Z)."""
    return f"2026-01-{1 + k // 1440:02d}T{(k // 60) % 24:02d}:{k % 60:02d}:30Z"


def feed_and_kill(folder, url, n_epochs, n_kills, seed):
    """Run the schedule (see the module docstring); the archive's root and the figures."""
    rng = np.random.default_rng(seed)
    root, anchor = folder / "root", folder / "audit.anchor"
    (root / "inbox").mkdir(parents=True)
    sources = [fake_epoch(folder / "src" / "ref", "2026-01-01T00:00:00Z", reference=True)]
    sources += [
        fake_epoch(folder / "src" / f"e{k:04d}", _time_utc(k), seed=k) for k in range(1, n_epochs)
    ]
    per_run = -(-n_epochs // (n_kills + 1))  # drops per run, the last run takes the rest
    pending = list(sources)
    starts, delays = [], []
    for run in range(n_kills):
        t0 = time.perf_counter()
        p = _start(root, run, url, anchor)
        starts.append(time.perf_counter() - t0)
        for src in pending[:per_run]:
            drop(src, root / "inbox")
        del pending[:per_run]
        delays.append(float(rng.uniform(0.1, 1.5)))
        time.sleep(delays[-1])
        _kill(p)
    p = _start(root, n_kills, url, anchor)
    for src in pending:
        drop(src, root / "inbox")
    a = Archive(root, url, migrate=False)
    t0 = time.monotonic()
    while (
        time.monotonic() - t0 < 600
        and sum(a.counts()[s] for s in ("archived", "rejected")) < n_epochs
    ):
        time.sleep(0.2)
    time.sleep(0.5)  # the anchoring (each 0.1 s) catches up with the chain's head
    _kill(p)
    return (
        a,
        anchor,
        {"start_s_median": float(np.median(starts)), "kill_delay_s_mean": float(np.mean(delays))},
    )


def check(a, anchor, backend, n_epochs):
    """The checks of the module docstring: a dict of figures and booleans."""
    out = {"counts": a.counts()}
    with a.engine.connect() as conn:
        if backend == "sqlite":
            out["integrity_check"] = conn.exec_driver_sql("PRAGMA integrity_check").scalar()
        rows = conn.execute(sa.select(measurements)).mappings().all()
        out["epoch_rows"] = conn.execute(sa.select(sa.func.count()).select_from(epochs)).scalar()
        actions = conn.execute(sa.select(audit.c.action, audit.c.subject)).all()
    archived = [s for act, s in actions if act == "epoch-archived"]
    out["requeued_after_a_kill"] = sum(act == "epoch-requeued" for act, _ in actions)
    out["measurement_rows"] = len(rows)
    out["duplicate_measurements"] = len(rows) - len({r["epoch_id"] for r in rows})
    out["archived_once_in_audit"] = len(archived) == len(set(archived)) == n_epochs
    complete = 0
    for r in rows:
        folder = a.root / r["product_folder"]
        summary = json.loads((folder / "summary.json").read_text())
        digest = tree_digest(folder)
        complete += summary["epoch"] == r["epoch_id"] and (
            folder.name == r["product_sha256"] == digest
        )
    out["complete_product_folders"] = complete
    out["product_folders"] = len(list((a.root / "products").glob("*/*")))
    out["orphans_swept"] = a.sweep()
    chain = AuditLog(a.engine, KEY, anchor_file=anchor).verify()
    out["audit_ok"] = bool(chain.ok)
    out["audit_entries"] = len(actions)
    out["anchored_seq"] = chain.anchored_seq
    n = n_epochs - 1
    out["ok"] = (
        out["counts"] == {"received": 0, "processing": 0, "archived": n_epochs, "rejected": 0}
        and out["epoch_rows"] == n_epochs
        and out["measurement_rows"] == n == complete == out["product_folders"]
        and out["duplicate_measurements"] == 0
        and out["archived_once_in_audit"]
        and out["orphans_swept"] == 0
        and out["audit_ok"]
        and out["anchored_seq"] is not None
        and out.get("integrity_check", "ok") == "ok"
    )
    return out


def run(backend, n_epochs, n_kills, seed):
    """One database's figures (see the module docstring)."""
    t0 = time.perf_counter()
    cluster = None
    with tempfile.TemporaryDirectory(prefix="dishsurf-kills-") as d:
        try:
            url = None
            if backend == "postgresql":
                from service.pg_cluster import PgCluster

                cluster = PgCluster()
                url = cluster.new_database()[1]
            a, anchor, timing = feed_and_kill(Path(d), url, n_epochs, n_kills, seed)
            try:
                figures = check(a, anchor, backend, n_epochs)
            finally:
                a.close()
        finally:
            if cluster is not None:
                cluster.stop()
    return {
        "backend": backend,
        "epochs": n_epochs,
        "kills": n_kills,
        "seed": seed,
        **figures,
        **timing,
        "seconds": time.perf_counter() - t0,
        "load_average": os.getloadavg(),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--epochs", type=int, default=200, help="epochs, the reference counted")
    p.add_argument("--kills", type=int, default=50, help="SIGKILLs (default 50)")
    p.add_argument("--seed", type=int, default=0, help="the kill schedule's seed (default 0)")
    p.add_argument("--backend", choices=("sqlite", "postgresql", "both"), default="both")
    args = p.parse_args(argv)
    backends = ("sqlite", "postgresql") if args.backend == "both" else (args.backend,)
    ok = True
    for b in backends:
        result = run(b, args.epochs, args.kills, args.seed)
        print(json.dumps(result), flush=True)
        ok &= result["ok"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
