"""``dishsurf serve``: the API, the inbox watcher and the worker, in one process."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from dishsurf.cli.errors import friendly

__all__ = ["serve_command"]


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
    import uvicorn

    from dishsurf.service.api import create_app
    from dishsurf.service.archive import open_archive
    from dishsurf.service.audit import AuditLog
    from dishsurf.service.ingest import Inbox, Worker, start_background
    from dishsurf.service.settings import load_settings

    s = load_settings(settings)
    archive = open_archive(s)
    log = AuditLog(archive.engine, s.audit_key())
    inbox = Inbox(archive, log, s.inbox, settle_s=s.settle_s)
    worker = Worker(archive, log, max_attempts=s.max_attempts, raw_cap_bytes=s.raw_cap_bytes)
    thread, stop = start_background(inbox, worker, poll_interval_s=s.poll_interval_s)
    # No controller is connected here yet: the hand-off routes answer 503.
    app = create_app(s, archive, log)
    try:
        uvicorn.run(app, host=host or s.host, port=port or s.port, log_level="warning")
    finally:
        stop.set()
        thread.join()
        archive.close()
