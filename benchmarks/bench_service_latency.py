"""Benchmark: ingest-to-archived latency of a running ``dishsurf serve``, and its RSS.

Starts ``dishsurf serve`` as a subprocess (temporary settings file; SQLite unless
``--database-url``, or ``--postgresql``: a throwaway cluster this script starts and
removes, ``tests/service/pg_cluster.py``), drops the reference epoch, waits for it,
then drops one epoch every ``--period-s`` for ``--minutes``, as a camera system would:
each made in a hidden folder beside the inbox (while the previous one is measured, or
all before the feed with ``--premake``) and renamed into it (one step; the manifest is
there).
Epochs are made cheaply: one reference and one template epoch are simulated once, and
each dropped epoch is the template with its own pixel noise (a slice of one noise block
at a random offset added to every frame, ``--noise-dn`` DN peak) and its own time, its
manifest's checksums and content id recomputed.

An epoch's latency is from its rename into the inbox to its row's ``updated_utc`` when
it became ``archived`` (the server's clock; the same machine), read through the API
(``/epochs/{id}``, a viewer token in the tokens file). The server's RSS (``VmRSS`` of
``/proc/PID/status``) is read once the first epoch is archived (warm: telescope and
reference read, centroids cached) and at the end. A speed probe (a 3 million step
Python loop, seconds) tells how loaded the machine was.

Prints one JSON object (and writes it to ``--out`` when given). With ``--time-take``,
no server: the parts of taking the template epoch from an inbox, timed alone
(:func:`time_take`).

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_service_latency.py --telescope qtt --minutes 2
    .venv/bin/python benchmarks/bench_service_latency.py --telescope generic-small \\
        --minutes 1 --period-s 5

Each qtt epoch is about 0.63 GB of frames: the service's retention (``--raw-cap-gb``)
keeps the archive's frames near that cap.
"""

import argparse
import hashlib
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import sqlalchemy as sa

SRC = Path(__file__).resolve().parents[1] / "src"
sys.path.insert(0, str(SRC))

from dishsurf.cli.main import main as dishsurf_main  # noqa: E402
from dishsurf.io.epoch import EPOCH_JSON, content_id  # noqa: E402
from dishsurf.service.ingest import same_file_system  # noqa: E402
from dishsurf.service.tokens import new_token  # noqa: E402


def speed_probe():
    """Seconds of a 3 million step Python loop (about 0.1 s on an idle core)."""
    t0 = time.perf_counter()
    s = 0
    for i in range(3_000_000):
        s += i
    return time.perf_counter() - t0


def render_templates(folder, telescope):
    """Simulate a reference and a template epoch of ``telescope`` once; their folders."""
    ref, tpl = folder / "ref", folder / "template"
    tel = ["--telescope", telescope, "--elevation-deg", "50"]
    if not (ref / EPOCH_JSON).exists():
        assert dishsurf_main(["simulate", "epoch", *tel, "--reference", "--out", str(ref)]) == 0
    if not (tpl / EPOCH_JSON).exists():
        deform = ["--seed", "2", "--deformation", "normal:rms_mm=0.5,corr_m=3"]
        args = [*tel, *deform, "--reference-dir", str(ref), "--out", str(tpl)]
        assert dishsurf_main(["simulate", "epoch", *args]) == 0
    return ref, tpl


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


class EpochMaker:
    """Copies of a template epoch with their own pixel noise and time (see the docstring).

    Parameters
    ----------
    template : Path
        The epoch to copy.
    noise_dn : int
        Peak of the added noise, DN (uniform integers in [-noise_dn, noise_dn]).
    seed : int
        Seed of the noise block and of the offsets.
    """

    def __init__(self, template, noise_dn, seed=0):
        self.template = Path(template)
        self.doc = json.loads((self.template / EPOCH_JSON).read_text())
        self.rng = np.random.default_rng(seed)
        biggest = max(f["bytes"] for f in self.doc["files"].values()) // 2
        # Noise as uint16 that wraps: template pixels sit above the background (100 DN)
        # and below 65535 - noise_dn, so modular addition is the signed addition.
        signed = self.rng.integers(-noise_dn, noise_dn + 1, size=2 * biggest, dtype=np.int32)
        self.noise = signed.astype(np.int64).astype(np.uint16)

    def _noisy(self, frames):
        flat = frames.reshape(-1)
        k = int(self.rng.integers(0, self.noise.size - flat.size + 1))
        flat += self.noise[k : k + flat.size]

    def make(self, dest, time_utc):
        """Write the copy at ``dest`` (a new folder), dated ``time_utc``; its content id."""
        import tifffile

        dest.mkdir(parents=True)
        doc = json.loads(json.dumps(self.doc))
        frame_files = {c["file"] for c in doc["cameras"]}
        for name in doc["files"]:
            src, out = self.template / name, dest / name
            if name not in frame_files:
                shutil.copyfile(src, out)
                continue
            shutil.copyfile(src, out)
            if name.endswith(".npy"):
                frames = np.load(out, mmap_mode="r+")
            else:
                frames = tifffile.memmap(out, mode="r+")
            self._noisy(frames)
            frames.flush()
            del frames
            doc["files"][name] = {"sha256": _sha256(out), "bytes": out.stat().st_size}
        doc["time_utc"] = time_utc
        doc.pop("content_id", None)
        doc["content_id"] = content_id(doc)
        (dest / EPOCH_JSON).write_text(json.dumps(doc, indent=1))
        return doc["content_id"]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vm_rss_bytes(pid):
    """The resident set size of process ``pid``, bytes (``VmRSS`` of /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


class Server:
    """``dishsurf serve`` as a subprocess, and its API."""

    def __init__(self, folder, *, database_url, raw_cap_bytes, poll_interval_s):
        self.port = _free_port()
        tid, self.token, digest = new_token()
        (folder / "tokens.toml").write_text(
            f'[tokens.{tid}]\nrole = "viewer"\nsha256 = "{digest}"\n'
        )
        lines = [
            f'root = "{folder / "root"}"',
            f"port = {self.port}",
            f"poll_interval_s = {poll_interval_s}",
            f'tokens_file = "{folder / "tokens.toml"}"',
            f"raw_cap_bytes = {raw_cap_bytes}",
            "rate_per_minute = 100000",  # the benchmark polls often
        ]
        if database_url:
            lines.append(f'database_url = "{database_url}"')
        (folder / "settings.toml").write_text("\n".join(lines) + "\n")
        self.inbox = folder / "root" / "inbox"
        self.log = open(folder / "serve.log", "wb")
        cmd = [sys.executable, "-m", "dishsurf", "serve", "--settings", folder / "settings.toml"]
        env = {**os.environ, "PYTHONPATH": str(SRC)}
        self.proc = subprocess.Popen(list(map(str, cmd)), env=env, stderr=self.log)

    def get(self, path):
        """The API's JSON answer at ``path``, or None (not found, not up yet)."""
        req = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}",
            headers={"Authorization": f"Bearer {self.token}"},
        )
        try:
            with urllib.request.urlopen(req, timeout=5) as r:
                return json.load(r)
        except (urllib.error.URLError, OSError):
            return None

    def wait_up(self, timeout_s=120):
        """Seconds until ``/health`` answers."""
        t0 = time.monotonic()
        while self.get("/health") is None:
            if self.proc.poll() is not None or time.monotonic() - t0 > timeout_s:
                raise RuntimeError("dishsurf serve did not start (see serve.log)")
            time.sleep(0.2)
        return time.monotonic() - t0

    def rss(self):
        return vm_rss_bytes(self.proc.pid)

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


def _utc_seconds(text):
    return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


def _time_utc(after, k):
    """The acquisition time of the k-th dropped epoch: a minute apart, after ``after``."""
    t = datetime.fromtimestamp(_utc_seconds(after) + 60.0 * (k + 1), UTC)
    return t.strftime("%Y-%m-%dT%H:%M:%SZ")


def _drop(staged, inbox):
    """Rename a made epoch into the inbox (one step); the wall time of the rename."""
    dest = inbox / staged.name.lstrip(".")
    os.rename(staged, dest)
    return time.time()


def _poll(server, pending, done):
    """Move the archived (or rejected) of ``pending`` to ``done`` with their latencies."""
    for cid in list(pending):
        row = server.get(f"/epochs/{cid}")
        if row is not None and row["state"] in ("archived", "rejected"):
            t_drop = pending.pop(cid)
            done[cid] = {
                "state": row["state"],
                "latency_s": _utc_seconds(row["updated_utc"]) - t_drop,
                "taken_s": _utc_seconds(row["received_utc"]) - t_drop,
                "reason": row["reason"],
            }


def service_seconds(root, database_url):
    """The worker's seconds per measured epoch (stage ``service_measure_s``), by time."""
    from dishsurf.service.archive import Archive, epochs, measurements, timings

    a = Archive(root, database_url, migrate=False)
    try:
        with a.engine.connect() as conn:
            q = (
                sa.select(timings.c.seconds)
                .join(measurements, measurements.c.id == timings.c.measurement_id)
                .join(epochs, epochs.c.content_id == measurements.c.epoch_id)
                .where(timings.c.stage == "service_measure_s", epochs.c.is_reference.is_(False))
                .order_by(epochs.c.time_utc)
            )
            return [float(v) for v in conn.execute(q).scalars()]
    finally:
        a.close()


def _percentile(values, q):
    return float(np.percentile(values, q)) if values else None


def run(args):
    """The benchmark's figures (see the module docstring)."""
    probe_start = speed_probe()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="dishsurf-svcbench-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ref, tpl = render_templates(Path(args.templates or work / "templates"), args.telescope)
    render_s = time.perf_counter() - t0
    run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    maker = EpochMaker(tpl, args.noise_dn, seed=args.seed)
    staging = run_dir / "root"  # beside the inbox, one file system: a drop is a rename
    staging.mkdir()
    ref_doc = json.loads((ref / EPOCH_JSON).read_text())
    ref_cid, ref_time = ref_doc["content_id"], ref_doc["time_utc"]
    n = round(args.minutes * 60 / args.period_s)
    make_s, staged = [], {}

    def make(k):
        t = time.perf_counter()
        staged[k] = (
            staging / f".e{k:05d}",
            maker.make(staging / f".e{k:05d}", _time_utc(ref_time, k)),
        )
        make_s.append(time.perf_counter() - t)

    for k in range(n if args.premake else 0):
        make(k)
    server = Server(
        run_dir,
        database_url=args.database_url,
        raw_cap_bytes=int(args.raw_cap_gb * 1e9),
        poll_interval_s=args.poll_interval_s,
    )
    try:
        start_s = server.wait_up()
        shutil.copytree(ref, staging / ".ref")
        pending, done = {ref_cid: _drop(staging / ".ref", server.inbox)}, {}
        while pending:
            _poll(server, pending, done)
            time.sleep(0.2)
        reference = done.pop(ref_cid)
        rss_warm, lateness = None, []
        t_start = time.monotonic()
        for k in range(n):
            if k not in staged:
                make(k)
            while time.monotonic() < t_start + k * args.period_s:
                _poll(server, pending, done)
                if rss_warm is None and done:
                    rss_warm = server.rss()
                time.sleep(0.1)
            lateness.append(time.monotonic() - (t_start + k * args.period_s))
            folder, cid = staged.pop(k)
            pending[cid] = _drop(folder, server.inbox)
            if k + 1 < n and k + 1 not in staged:
                make(k + 1)  # now, while the server measures: ready at the next drop
        t_end = time.monotonic()
        while pending and time.monotonic() - t_end < args.drain_s:
            _poll(server, pending, done)
            if rss_warm is None and done:
                rss_warm = server.rss()
            time.sleep(0.1)
        rss_end = server.rss()
        health = server.get("/health")
    finally:
        server.stop()
    measure_s = service_seconds(run_dir / "root", args.database_url)
    lat = sorted(d["latency_s"] for d in done.values() if d["state"] == "archived")
    out = {
        "telescope": args.telescope,
        "database": "postgresql" if args.database_url else "sqlite",
        "period_s": args.period_s,
        "minutes": args.minutes,
        "epochs_dropped": n,
        "epochs_archived": len(lat),
        "epochs_rejected": sum(d["state"] == "rejected" for d in done.values()),
        "epochs_not_done": len(pending),
        "rejected_reasons": sorted({d["reason"] for d in done.values() if d["reason"]}),
        "latency_median_s": statistics.median(lat) if lat else None,
        "latency_p95_s": _percentile(lat, 95),
        "latency_max_s": lat[-1] if lat else None,
        "latencies_s": [round(v, 3) for v in lat],
        "taken_from_inbox_s_median": statistics.median(d["taken_s"] for d in done.values())
        if done
        else None,
        "reference_latency_s": reference["latency_s"],
        "service_measure_s_median": statistics.median(measure_s) if measure_s else None,
        "service_measure_s": [round(v, 2) for v in measure_s],
        "rss_warm_bytes": rss_warm,
        "rss_end_bytes": rss_end,
        "rss_growth": rss_end / rss_warm - 1.0 if rss_warm else None,
        "server_start_s": start_s,
        "render_templates_s": render_s,
        "make_epoch_median_s": statistics.median(make_s) if make_s else None,
        "epochs_made_ahead": bool(args.premake),
        # One file system: the service renames a drop into its store instead of copying.
        "inbox_renamed": same_file_system(run_dir / "root" / "inbox", run_dir / "root" / "epochs"),
        "drop_late_s_max": max(lateness, default=None),
        "health": health,
        "speed_probe_s": {"start": probe_start, "end": speed_probe()},
        "load_average_end": os.getloadavg(),
    }
    shutil.rmtree(run_dir, ignore_errors=True)
    return out


def time_take(template, work, repeats=3):
    """Seconds of each part of taking one epoch from the inbox, the machine as it is.

    The template epoch is copied into an inbox beside a fresh archive (one file
    system) ``repeats`` times; each time its files are hashed in one thread and in
    :data:`~dishsurf.service.ingest.HASH_THREADS`, then stored by a copy (with an fsync
    per file) and, copied anew, by the rename (files and folders fsynced): once with
    the drop's files on disk already (``os.sync`` before), once just written (the
    fsync writes them, as when a camera system did not sync); and, copied anew,
    taken as the watcher does (hashed and synced at once, then renamed). Medians.
    """
    from dishsurf.service.archive import Archive
    from dishsurf.service.audit import AuditLog
    from dishsurf.service.ingest import HASH_THREADS, Inbox, verify_epoch_folder

    root = Path(tempfile.mkdtemp(prefix="take-", dir=work))
    archive = Archive(root / "root")
    inbox = Inbox(archive, AuditLog(archive.engine, b"k" * 32), root / "inbox")
    meta = json.loads((Path(template) / EPOCH_JSON).read_text())
    parts = {"hash_1_thread_s": [], f"hash_{HASH_THREADS}_threads_s": []}
    parts |= {"store_copy_s": [], "store_rename_s": [], "store_rename_unsynced_s": []}
    parts |= {"take_rename_unsynced_s": []}
    try:
        for k in range(repeats):
            how_rename = [("copy", False), ("rename", True), ("rename_unsynced", True)]
            for how, rename in [*how_rename, ("take", True)]:
                folder = inbox.inbox / f"e{k}-{how}"
                shutil.copytree(template, folder)
                if how not in ("rename_unsynced", "take"):
                    os.sync()  # the drop's own writes out of the way of the figures
                if how == "take":
                    # As the watcher takes it: synced while hashed, then renamed.
                    t = time.perf_counter()
                    verify_epoch_folder(folder, sync=True)
                    inbox.rename = True
                    assert inbox._store(folder, meta)
                    parts["take_rename_unsynced_s"].append(time.perf_counter() - t)
                    shutil.rmtree(archive.epoch_folder(meta["content_id"]))
                    continue
                if how == "copy":
                    for threads, key in ((1, "hash_1_thread_s"), (HASH_THREADS, None)):
                        t = time.perf_counter()
                        verify_epoch_folder(folder, threads=threads)
                        parts[key or f"hash_{HASH_THREADS}_threads_s"].append(
                            time.perf_counter() - t
                        )
                inbox.rename = rename
                t = time.perf_counter()
                moved = inbox._store(folder, meta)
                parts[f"store_{how}_s"].append(time.perf_counter() - t)
                assert moved == rename
                shutil.rmtree(archive.epoch_folder(meta["content_id"]))
                shutil.rmtree(folder, ignore_errors=True)
    finally:
        archive.close()
        shutil.rmtree(root, ignore_errors=True)
    return {
        "epoch_bytes": sum(f["bytes"] for f in meta["files"].values()),
        "epoch_files": len(meta["files"]),
        **{k: statistics.median(v) for k, v in parts.items()},
        "load_average": os.getloadavg(),
    }


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0, help="feed length, min (default 10)")
    p.add_argument("--period-s", type=float, default=10.0, help="one epoch per, s (default 10)")
    p.add_argument("--telescope", choices=("qtt", "generic-small"), default="qtt")
    p.add_argument("--database-url", default=None, help="default: SQLite in the root")
    p.add_argument(
        "--postgresql",
        action="store_true",
        help="start a throwaway PostgreSQL cluster (pgserver wheel) and use it",
    )
    p.add_argument("--noise-dn", type=int, default=3, help="pixel noise peak, DN (default 3)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument(
        "--poll-interval-s", type=float, default=1.0, help="the service's poll, s (default 1)"
    )
    p.add_argument(
        "--raw-cap-gb", type=float, default=4.0, help="the service's frames cap, GB (default 4)"
    )
    p.add_argument(
        "--drain-s", type=float, default=300.0, help="wait after the last drop, s (default 300)"
    )
    p.add_argument(
        "--premake",
        action="store_true",
        help="make every epoch before the feed starts (disk: epochs x epoch size)",
    )
    p.add_argument("--workdir", default=None, help="work folder (default: a new temp folder)")
    p.add_argument("--templates", default=None, help="folder of ref/ and template/ to reuse")
    p.add_argument("--out", default=None, help="JSON file to write (default: print only)")
    p.add_argument(
        "--time-take",
        action="store_true",
        help="time only the parts of taking the template epoch (hash, copy, rename); no server",
    )
    return p.parse_args(argv)


def run_on_a_cluster(args):
    """:func:`run` on a throwaway PostgreSQL cluster (``tests/service/pg_cluster.py``)."""
    sys.path.insert(0, str(SRC.parent / "tests"))
    from service.pg_cluster import PgCluster

    cluster = PgCluster()
    try:
        args.database_url = cluster.new_database()[1]
        return run(args)
    finally:
        cluster.stop()


if __name__ == "__main__":
    args = parse()
    if args.time_take:
        work = Path(args.workdir or tempfile.mkdtemp(prefix="dishsurf-svcbench-"))
        work.mkdir(parents=True, exist_ok=True)
        _, tpl = render_templates(Path(args.templates or work / "templates"), args.telescope)
        result = time_take(tpl, work)
    else:
        result = run_on_a_cluster(args) if args.postgresql else run(args)
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
