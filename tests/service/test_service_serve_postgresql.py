"""``dishsurf serve`` on PostgreSQL: a process against the test cluster archives a drop."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import sqlalchemy as sa

from dishsurf.service.archive import epochs
from dishsurf.service.tokens import new_token
from service.service_support import drop, fake_epoch
from service.test_service_serve import _free_port

SRC = Path(__file__).parents[2] / "src"


def _get(url, token=None):
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=1) as r:
        return json.load(r)


def _until(what, timeout_s):
    """``what()``'s first true answer within ``timeout_s`` (connection errors: again)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            answer = what()
            if answer:
                return answer
        except OSError:
            pass
        time.sleep(0.1)
    return None


@pytest.mark.parametrize("backend", ["postgresql"])
def test_serve_on_postgresql_archives_a_drop_seen_through_the_api(tmp_path, database_url):
    port = _free_port()
    tid, token, digest = new_token()
    (tmp_path / "tokens.toml").write_text(f'[tokens.{tid}]\nrole = "viewer"\nsha256 = "{digest}"\n')
    (tmp_path / "settings.toml").write_text(
        f'root = "root"\nport = {port}\npoll_interval_s = 0.1\n'
        f'database_url = "{database_url}"\ntokens_file = "tokens.toml"\n'
    )
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    cmd = [sys.executable, "-m", "dishsurf", "serve", "--settings", str(tmp_path / "settings.toml")]
    p = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    try:
        src = fake_epoch(tmp_path / "r", "2026-01-01T00:00:00Z", reference=True)
        cid = json.loads((src / "epoch.json").read_text())["content_id"]
        drop(src, tmp_path / "root/inbox")
        row = _until(
            lambda: (e := _get(f"{base}/epochs/{cid}", token))["state"] == "archived" and e,
            timeout_s=12,
        )
        health = _get(f"{base}/health")
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(timeout=20)
        err = p.stderr.read().decode(errors="replace")
        p.stderr.close()
    assert row is not None, err
    assert row["content_id"] == cid and row["is_reference"]
    assert health["ok"] and health["epochs"]["archived"] == 1, health
    # The rows are in PostgreSQL (no SQLite file made beside them).
    assert not (tmp_path / "root" / "archive.sqlite").exists()
    engine = sa.create_engine(database_url)
    try:
        with engine.connect() as conn:
            state = conn.execute(
                sa.select(epochs.c.state).where(epochs.c.content_id == cid)
            ).scalar()
    finally:
        engine.dispose()
    assert state == "archived"
