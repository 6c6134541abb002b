"""`dishsurf archive export|backup|restore|retain`: lines over the library, one-line errors."""

import pyarrow.parquet as pq
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.service.archive import Archive
from dishsurf.service.audit import AuditLog
from service.archive_ops_support import archive_epochs
from service.service_support import KEY


def _run(*args):
    return CliRunner().invoke(app, ["archive", *map(str, args)])


def _settings(path, root, extra=""):
    path.write_text(f'root = "{root}"\n{extra}')
    return path


def test_export_backup_restore_and_retain_from_the_command_line(tmp_path):
    root = tmp_path / "root"
    a = Archive(root)
    (root / "audit.key").write_bytes(KEY + b"\n")
    ids = archive_epochs(a, AuditLog(a.engine, KEY), tmp_path, [30.0, 40.0, 50.0])
    a.close()
    s = _settings(tmp_path / "s.toml", root, "raw_cap_bytes = 1\n")
    r = _run(
        "export",
        "--settings",
        s,
        "--what",
        "pointing",
        "--since",
        "2026-01-01T00:02:00Z",
        "--out",
        tmp_path / "p.parquet",
    )
    assert r.exit_code == 0, r.output
    assert pq.read_table(tmp_path / "p.parquet").column("pointing_el_arcsec").to_pylist() == [
        -80.0,
        -100.0,
    ]
    r = _run("backup", "--settings", s, "--out", tmp_path / "bk")
    assert r.exit_code == 0 and "3 measurements" in r.output, r.output
    fresh = _settings(tmp_path / "fresh.toml", tmp_path / "fresh")
    r = _run("restore", tmp_path / "bk", "--settings", fresh)
    assert r.exit_code == 0, r.output
    b = Archive(tmp_path / "fresh")
    assert [b.epoch(cid)["state"] for cid in ids] == ["archived"] * 4
    b.close()
    # Again into the now non-empty archive: refused in one line, exit 2.
    r = _run("restore", tmp_path / "bk", "--settings", fresh)
    assert r.exit_code == 2 and "not empty" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert _run("restore", tmp_path / "bk", "--settings", fresh, "--force").exit_code == 0
    r = _run("retain", "--settings", s)
    assert r.exit_code == 0 and r.output.startswith("3 epochs' frames deleted"), r.output
    r = _run("export", "--settings", s, "--until", "soon", "--out", tmp_path / "x.parquet")
    assert r.exit_code == 2 and "--until 'soon' is not a time" in r.output
