"""``dishsurf serve``: the API, the inbox watcher and the worker, in one process."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dishsurf.cli.errors import friendly

__all__ = ["archive_app", "serve_command"]


@friendly
def serve_command(
    settings: Annotated[Path, typer.Option(help="The service's settings (TOML; docs/service.md).")],
    host: Annotated[
        str | None,
        typer.Option(help="Address to listen on (default: the settings' host, 127.0.0.1)."),
    ] = None,
    port: Annotated[
        int | None,
        typer.Option(help="Port to listen on, count (default: the settings' port, 8750)."),
    ] = None,
):
    """Archive the epochs dropped into the inbox and serve the archive over HTTP."""
    import threading

    import uvicorn

    from dishsurf.service.adapters import connect
    from dishsurf.service.api import create_app
    from dishsurf.service.archive import open_archive
    from dishsurf.service.audit import AuditLog, start_anchoring
    from dishsurf.service.ingest import Inbox, Worker, start_background
    from dishsurf.service.settings import load_settings

    s = load_settings(settings)
    archive = open_archive(s)
    log = AuditLog(archive.engine, s.audit_key(), anchor_file=s.audit_anchor_file)
    log.anchor()
    # A folder still being written is hashed again once per poll, not per look.
    inbox = Inbox(archive, log, s.inbox, settle_s=s.settle_s, recheck_s=s.poll_interval_s)
    worker = Worker(archive, log, max_attempts=s.max_attempts, raw_cap_bytes=s.raw_cap_bytes)
    # Without a controller (settings: controller = "none") the hand-off routes answer 503.
    handoff, outbox = connect(s, archive, log)
    thread, stop = start_background(inbox, worker, poll_interval_s=s.poll_interval_s)
    app = create_app(s, archive, log, handoff=handoff, outbox=outbox, loop_alive=thread.is_alive)
    # The inbox and the worker append to the chain too: its head is anchored each poll.
    anchor_stop = threading.Event()
    anchoring = start_anchoring(log, interval_s=s.poll_interval_s, stop=anchor_stop)
    try:
        uvicorn.run(app, host=host or s.host, port=port or s.port, log_level="warning")
    finally:
        stop.set()
        anchor_stop.set()
        thread.join()
        anchoring.join()
        log.anchor()
        archive.close()


# `dishsurf archive ...`: the archive's export, backup, restore and retention, run
# beside a running `dishsurf serve` (another process, the same settings file).
archive_app = typer.Typer(
    help="The service's archive: Parquet export, online backup, restore, retention."
)

_SETTINGS_HELP = "The service's settings (TOML; docs/service.md): its root and database."


@archive_app.command("export")
@friendly
def export_command(
    settings: Annotated[Path, typer.Option(help=_SETTINGS_HELP)],
    out: Annotated[Path, typer.Option(help="The Parquet file to write (its folder must exist).")],
    what: Annotated[
        str, typer.Option(help="The series: rms, pointing, feed or cameras (docs/service.md).")
    ] = "rms",
    since: Annotated[
        str | None,
        typer.Option(help="First epoch time, ISO 8601 UTC (default: from the first epoch)."),
    ] = None,
    until: Annotated[
        str | None,
        typer.Option(help="End time, ISO 8601 UTC, excluded (default: to the last epoch)."),
    ] = None,
):
    """Write a time series of the measured epochs to a Parquet file, one row per epoch."""
    from dishsurf.service.archive import open_archive
    from dishsurf.service.export import export_series, parse_utc
    from dishsurf.service.settings import load_settings

    t0 = None if since is None else parse_utc(since, option="--since")
    t1 = None if until is None else parse_utc(until, option="--until")
    archive = open_archive(load_settings(settings))
    try:
        n = export_series(archive, what, out, since=t0, until=t1)
    finally:
        archive.close()
    typer.echo(f"{out}: {n} rows of {what}")


@archive_app.command("backup")
@friendly
def backup_command(
    settings: Annotated[Path, typer.Option(help=_SETTINGS_HELP)],
    out: Annotated[
        Path, typer.Option(help="The backup folder: new, empty or an earlier backup (updated).")
    ],
):
    """Back the archive up while the service runs: its database, products and epochs."""
    from dishsurf.service.archive import open_archive
    from dishsurf.service.backup import backup
    from dishsurf.service.settings import load_settings

    archive = open_archive(load_settings(settings))
    try:
        manifest = backup(archive, out)
    finally:
        archive.close()
    rows = manifest["rows"]
    typer.echo(
        f"{out}: {rows['epochs']} epochs, {rows['measurements']} measurements, "
        f"{manifest['folders_copied']} folders copied"
    )


@archive_app.command("restore")
@friendly
def restore_command(
    backup_dir: Annotated[
        Path, typer.Argument(help="A folder written by dishsurf archive backup.")
    ],
    settings: Annotated[
        Path, typer.Option(help="The settings of the archive to restore into (root, database).")
    ],
    force: Annotated[
        bool,
        typer.Option(help="Restore into an archive that is not empty (its rows are replaced)."),
    ] = False,
):
    """Restore a backup into the archive the settings name (empty, unless --force)."""
    from dishsurf.service.backup import restore
    from dishsurf.service.settings import load_settings

    s = load_settings(settings)
    manifest = restore(
        backup_dir,
        s.root,
        s.database_url,
        force=force,
        key=s.audit_key(),
        anchor_file=s.audit_anchor_file,
    )
    typer.echo(f"{s.root}: restored {manifest['rows']['epochs']} epochs from {backup_dir}")
    if manifest["audit_problem"]:
        typer.echo(
            f"audit chain: does not verify under {s.audit_key_file} "
            f"({manifest['audit_problem']}); not anchored"
        )
    else:
        where = f"anchored at entry {manifest['anchored_seq']} in {s.audit_anchor_file}"
        typer.echo(f"audit chain: 'restored-from-backup' appended, {where}")


@archive_app.command("retain")
@friendly
def retain_command(settings: Annotated[Path, typer.Option(help=_SETTINGS_HELP)]):
    """Delete the oldest epochs' frames above the settings' raw_cap_bytes (products kept)."""
    from dishsurf.service.archive import open_archive
    from dishsurf.service.audit import AuditLog
    from dishsurf.service.retention import enforce_retention
    from dishsurf.service.settings import load_settings

    s = load_settings(settings)
    archive = open_archive(s)
    try:
        done = enforce_retention(archive, AuditLog(archive.engine, s.audit_key()), s.raw_cap_bytes)
    finally:
        archive.close()
    typer.echo(
        f"{len(done.deleted)} epochs' frames deleted, {done.freed_bytes} bytes freed, "
        f"{done.raw_bytes} bytes of frames kept"
    )
