"""The archive's schema on SQLite and PostgreSQL: pragmas, alembic revisions up and down
with data, the types that differ between the two."""

import json

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from dishsurf.errors import InputError
from dishsurf.service import archive as A
from dishsurf.service.archive import open_archive
from dishsurf.service.settings import load_settings
from service.service_support import BACKENDS

on_both = pytest.mark.parametrize("backend", BACKENDS)


def _engine(database_url, tmp_path):
    return A.make_engine(database_url or f"sqlite:///{tmp_path / 'a.sqlite'}")


def test_sqlite_is_wal_full_and_sound(archive):
    a, _ = archive
    with a.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"


@on_both
def test_upgrade_from_empty_gives_the_schema_of_the_code(database_url, tmp_path):
    engine = _engine(database_url, tmp_path)
    assert A.current_revision(engine) is None
    A.upgrade(engine)
    assert A.current_revision(engine) == "0003"
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), A.metadata)
    assert diff == []
    engine.dispose()


def _epoch_row(cid, t):
    return {
        "content_id": cid,
        "telescope": "demo",
        "time_utc": t,
        "is_reference": False,
        "state": "received",
        "folder": f"epochs/{cid}",
        "received_utc": t,
        "updated_utc": t,
    }


@on_both
def test_upgrade_from_the_first_revision_keeps_the_data_and_downgrades(database_url, tmp_path):
    engine = _engine(database_url, tmp_path)
    A.upgrade(engine, "0001")
    cols = {c["name"] for c in sa.inspect(engine).get_columns("epochs")}
    assert "attempts" not in cols
    with engine.begin() as conn:
        conn.execute(
            sa.table("epochs", *[sa.column(k) for k in _epoch_row("a", "t")]).insert(),
            [
                _epoch_row("a" * 64, "2026-01-01T00:00:00Z"),
                _epoch_row("b" * 64, "2026-01-01T00:01:00Z"),
            ],
        )
    A.upgrade(engine)
    with engine.connect() as conn:
        rows = conn.execute(sa.select(A.epochs).order_by(A.epochs.c.time_utc)).mappings().all()
        diff = compare_metadata(MigrationContext.configure(conn), A.metadata)
    assert [r["content_id"][0] for r in rows] == ["a", "b"]
    assert [r["attempts"] for r in rows] == [0, 0]  # the new column's default on old rows
    assert diff == []
    indexes = {i["name"] for i in sa.inspect(engine).get_indexes("epochs")}
    assert "ix_epochs_state_time" in indexes
    A.downgrade(engine, "0001")
    assert "attempts" not in {c["name"] for c in sa.inspect(engine).get_columns("epochs")}
    with engine.connect() as conn:
        assert conn.execute(sa.text("SELECT count(*) FROM epochs")).scalar() == 2
    A.downgrade(engine, "base")
    assert set(sa.inspect(engine).get_table_names()) == {"alembic_version"}
    engine.dispose()


@on_both
def test_natural_key_is_unique(archive):
    a, _ = archive
    with a.engine.begin() as conn:
        conn.execute(sa.insert(A.epochs).values(**_epoch_row("a" * 64, "2026-01-01T00:00:00Z")))
    try:
        with a.engine.begin() as conn:
            # The same instant written with another offset: the same key.
            row = _epoch_row("b" * 64, "2026-01-01T01:00:00+01:00")
            conn.execute(sa.insert(A.epochs).values(**row))
    except sa.exc.IntegrityError:
        pass
    else:
        raise AssertionError("a second epoch under the same telescope and time was stored")


def test_products_are_content_addressed(archive, tmp_path):
    a, _ = archive
    for n in (1, 2):
        stage = a.staging_folder(f"p{n}")
        stage.mkdir()
        (stage / "summary.json").write_text("{}\n")
        digest, rel = a.store_products(stage)
        assert not stage.exists()
    assert rel == f"products/{digest[:2]}/{digest}"
    assert A.tree_digest(a.root / rel) == digest
    assert len(list((a.root / "products").rglob("summary.json"))) == 1


@on_both
def test_the_types_that_differ_read_back_the_same(archive, backend):
    # Booleans (SQLite 0/1, PostgreSQL boolean), times (ISO text: no zone conversion by
    # a server in another time zone), JSON kept as text (non-ASCII, an escaped NUL,
    # floats to the last bit, 1 MB), floats (REAL and double precision).
    a, _ = archive
    times = ["2026-01-01T00:00:59.999999Z", "2026-01-01T00:01:00.000000Z", A.utc_now()]
    summary = {
        "note": "µm, Ø 25 m, 天线",
        "nul": "a\u0000b",
        "x": [0.1 + 0.2, 1e-300, -0.0, 2.0**-1074],
        "big": "r" * (1 << 20),
    }
    text = json.dumps(summary)
    with a.engine.begin() as conn:
        for k, t in enumerate(times):
            row = _epoch_row(f"{k}" * 64, t) | {"is_reference": k == 1, "elevation_deg": 0.1 + 0.2}
            conn.execute(sa.insert(A.epochs).values(**row))
        mid = conn.execute(
            sa.insert(A.measurements).values(
                epoch_id="0" * 64,
                summary_json=text,
                product_folder="products/ab/ab",
                product_sha256="ab" * 32,
                created_utc=times[0],
            )
        ).inserted_primary_key[0]
        conn.execute(
            sa.insert(A.camera_health),
            [
                {"measurement_id": mid, "camera": "C1", "ok": True},
                {"measurement_id": mid, "camera": "C2", "ok": False, "reason": "dark"},
            ],
        )
    with a.engine.connect() as conn:
        if backend == "postgresql":
            conn.exec_driver_sql("SET TIME ZONE 'Pacific/Chatham'")  # UTC+12:45 or +13:45
        rows = conn.execute(sa.select(A.epochs).order_by(A.epochs.c.time_utc)).mappings().all()
        refs = conn.scalars(
            sa.select(A.epochs.c.content_id).where(A.epochs.c.is_reference.is_(True))
        ).all()
        health = dict(conn.execute(sa.select(A.camera_health.c.camera, A.camera_health.c.ok)).all())
        stored = conn.scalar(sa.select(A.measurements.c.summary_json))
    assert [r["time_utc"] for r in rows] == times  # text order is time order
    assert [r["received_utc"] for r in rows] == times  # byte for byte
    assert [type(r["is_reference"]) for r in rows] == [bool] * 3
    assert [r["is_reference"] for r in rows] == [False, True, False]
    assert refs == ["1" * 64]
    assert health == {"C1": True, "C2": False} and type(health["C2"]) is bool
    assert all(r["elevation_deg"] == 0.1 + 0.2 for r in rows)
    assert stored == text and json.loads(stored) == summary
    # Large binaries are not in the database on either: products stay files.
    kinds = {type(c.type) for t in A.metadata.tables.values() for c in t.columns}
    assert not any(issubclass(k, sa.LargeBinary) for k in kinds)


@on_both
def test_the_settings_url_picks_the_database(database_url, backend, tmp_path):
    # postgresql:// is taken as psycopg; no database_url is SQLite under the root.
    line = "" if database_url is None else f'database_url = "{database_url}"'
    line = line.replace("postgresql+psycopg://", "postgresql://")
    (tmp_path / "s.toml").write_text(f'root = "root"\n{line}\n')
    a = open_archive(load_settings(tmp_path / "s.toml"))
    try:
        assert a.engine.dialect.name == backend and a.engine.dialect.driver in A.DATABASES.values()
        assert A.current_revision(a.engine) == "0003" and a.counts()["received"] == 0
        assert (backend == "sqlite") == (tmp_path / "root" / "archive.sqlite").exists()
    finally:
        a.close()


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("mysql://u@h/db", "mysql is not supported"),
        ("postgresql+psycopg2://u:secret@h/db", "psycopg2 is not supported"),
        ("not a url", "is not a URL"),
    ],
)
def test_a_database_url_of_another_kind_is_refused_at_load(tmp_path, url, why):
    (tmp_path / "s.toml").write_text(f'root = "root"\ndatabase_url = "{url}"\n')
    with pytest.raises(InputError, match=why) as err:
        load_settings(tmp_path / "s.toml")
    assert "secret" not in str(err.value) and "expected sqlite:///PATH" in str(err.value)
