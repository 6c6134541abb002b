"""Revisions with rows present: 0003 rewrites times to their canonical UTC text, and
0002's downgrade (a table copy) runs on the archive's own engine, foreign keys on."""

import re
import sqlite3

import pytest
import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.service import archive as A
from service.service_support import BACKENDS

on_both = pytest.mark.parametrize("backend", BACKENDS)

# Plain tables: rows written as revision 0002 kept them, the code's types left out.
_epochs = sa.table(
    "epochs",
    *[
        sa.column(k)
        for k in (
            "content_id",
            "telescope",
            "time_utc",
            "is_reference",
            "state",
            "folder",
            "received_utc",
            "updated_utc",
        )
    ],
)


def _engine(database_url, tmp_path):
    return A.make_engine(database_url or f"sqlite:///{tmp_path / 'a.sqlite'}")


def _row(cid, t, telescope="demo"):
    return {
        "content_id": cid,
        "telescope": telescope,
        "time_utc": t,
        "is_reference": False,
        "state": "archived",
        "folder": f"epochs/{cid}",
        "received_utc": "2026-01-02T00:00:00.000000Z",
        "updated_utc": "2026-01-02T00:00:00.000000Z",
    }


def _times(engine):
    with engine.connect() as conn:
        q = sa.select(_epochs.c.content_id, _epochs.c.time_utc).order_by(_epochs.c.time_utc)
        return [tuple(r) for r in conn.execute(q)]


@on_both
def test_0003_rewrites_times_as_instants_and_downgrades(database_url, tmp_path):
    engine = _engine(database_url, tmp_path)
    A.upgrade(engine, "0002")
    with engine.begin() as conn:
        conn.execute(
            _epochs.insert(),
            [
                _row("a" * 64, "2026-01-01T03:00:00+02:00"),  # 01:00Z, sorts last as text
                _row("b" * 64, "2026-01-01T00:00:00Z"),
                _row("c" * 64, "2026-01-01T00:30:00"),  # no offset: the column said UTC
                _row("d" * 64, "2026-01-01T00:00:00Z", telescope="other"),
            ],
        )
    assert _times(engine)[-1][0] == "a" * 64
    A.upgrade(engine)
    assert A.current_revision(engine) == "0003"
    assert _times(engine) == [
        ("b" * 64, "2026-01-01T00:00:00.000000Z"),
        ("d" * 64, "2026-01-01T00:00:00.000000Z"),
        ("c" * 64, "2026-01-01T00:30:00.000000Z"),
        ("a" * 64, "2026-01-01T01:00:00.000000Z"),
    ]
    # The code's look-up by natural key finds a row written before with an offset.
    with engine.connect() as conn:
        q = sa.select(A.epochs.c.content_id).where(
            A.epochs.c.telescope == "demo", A.epochs.c.time_utc == "2026-01-01T01:00:00Z"
        )
        assert conn.execute(q).scalar() == "a" * 64
    A.downgrade(engine, "0002")
    assert A.current_revision(engine) == "0002"
    assert len(_times(engine)) == 4  # rows kept, in their canonical text
    engine.dispose()


@on_both
def test_0003_stops_on_two_epochs_at_one_instant_and_rewrites_nothing(database_url, tmp_path):
    engine = _engine(database_url, tmp_path)
    A.upgrade(engine, "0002")
    rows = [_row("a" * 64, "2026-01-01T02:00:00+02:00"), _row("b" * 64, "2026-01-01T00:00:00Z")]
    rows.append(_row("c" * 64, "2026-01-01T05:00:00+01:00"))
    with engine.begin() as conn:
        conn.execute(_epochs.insert(), rows)
    before = _times(engine)
    with pytest.raises(InputError, match=r"are both at 2026-01-01T00:00:00\.000000Z") as err:
        A.upgrade(engine)
    assert "a" * 64 in str(err.value) and "b" * 64 in str(err.value)
    assert A.current_revision(engine) == "0002" and _times(engine) == before
    engine.dispose()


def _measured(engine):
    """Two archived epochs, one measured against the other, with camera health."""
    with engine.begin() as conn:
        conn.execute(_epochs.insert(), [_row("r" * 64, "2026-01-01T00:00:00Z")])
        conn.execute(_epochs.insert(), [_row("e" * 64, "2026-01-01T01:00:00Z")])
        mid = conn.execute(
            sa.insert(A.measurements).values(
                epoch_id="e" * 64,
                reference_id="r" * 64,
                summary_json="{}",
                product_folder="products/ab/ab",
                product_sha256="ab" * 32,
                created_utc="2026-01-02T00:00:00.000000Z",
            )
        ).inserted_primary_key[0]
        conn.execute(sa.insert(A.camera_health).values(measurement_id=mid, camera="C1", ok=True))


def test_0002_downgrades_with_rows_referring_to_epochs_on_the_archive_engine(tmp_path):
    engine = A.make_engine(f"sqlite:///{tmp_path / 'a.sqlite'}")  # foreign keys on
    A.upgrade(engine)
    _measured(engine)
    A.downgrade(engine, "0001")
    assert A.current_revision(engine) == "0001"
    assert "attempts" not in {c["name"] for c in sa.inspect(engine).get_columns("epochs")}
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1  # on again
        assert conn.exec_driver_sql("PRAGMA foreign_key_check").all() == []
        assert conn.execute(sa.text("SELECT count(*) FROM epochs")).scalar() == 2
        got = conn.execute(sa.text("SELECT epoch_id, reference_id FROM measurements")).one()
        assert tuple(got) == ("e" * 64, "r" * 64)
        # The copied table is the one the foreign keys name: a dangling row is refused.
        with pytest.raises(sa.exc.IntegrityError):
            conn.execute(
                sa.text(
                    "INSERT INTO measurements (epoch_id, summary_json, product_folder, "
                    "product_sha256, created_utc) VALUES ('x', '{}', 'p', 's', 't')"
                )
            )
    A.upgrade(engine)
    assert A.current_revision(engine) == "0003"
    engine.dispose()


def test_a_failed_0002_downgrade_leaves_no_table_copy_and_runs_once_the_row_is_fixed(tmp_path):
    db = tmp_path / "a.sqlite"
    engine = A.make_engine(f"sqlite:///{db}")
    A.upgrade(engine)
    _measured(engine)
    # A measurement of no epoch, written with foreign keys off (by hand, or an old tool).
    raw = sqlite3.connect(db)
    raw.execute("PRAGMA foreign_keys=OFF")
    raw.execute(
        "INSERT INTO measurements (epoch_id, summary_json, product_folder, product_sha256, "
        "created_utc) VALUES ('gone', '{}', 'p', 's', 't')"
    )
    raw.commit()
    raw.close()
    with pytest.raises(InputError, match="1 rows refer to nothing after the table copy"):
        A.downgrade(engine, "0001")
    tables = set(sa.inspect(engine).get_table_names())
    assert "_alembic_tmp_epochs" not in tables and "epochs" in tables
    assert "attempts" in {c["name"] for c in sa.inspect(engine).get_columns("epochs")}
    assert A.current_revision(engine) == "0002"  # 0003's downgrade committed on its own
    with engine.begin() as conn:
        conn.execute(sa.text("DELETE FROM measurements WHERE epoch_id = 'gone'"))
    A.downgrade(engine, "0001")
    assert A.current_revision(engine) == "0001"
    assert "_alembic_tmp_epochs" not in set(sa.inspect(engine).get_table_names())
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.execute(sa.text("SELECT count(*) FROM epochs")).scalar() == 2
        assert conn.execute(sa.text("SELECT count(*) FROM measurements")).scalar() == 1
    engine.dispose()


def test_a_revision_cannot_turn_foreign_keys_off_inside_a_written_transaction(tmp_path):
    engine = A.make_engine(f"sqlite:///{tmp_path / 'a.sqlite'}")
    A.upgrade(engine)
    _measured(engine)
    from alembic import command

    # A caller's transaction already written to: the pragma would be ignored, and the
    # copy would fail on the rows (or lose them); refused in one line instead.
    with pytest.raises(InputError, match="inside a transaction"), engine.begin() as conn:
        conn.execute(sa.text("UPDATE epochs SET state = state"))
        command.downgrade(A._alembic_config(conn), "0001")
    assert A.current_revision(engine) == "0003"
    engine.dispose()


def test_0003_stops_on_a_text_that_is_no_time(tmp_path):
    engine = _engine(None, tmp_path)
    A.upgrade(engine, "0002")
    with engine.begin() as conn:
        conn.execute(
            _epochs.insert(), [_row("a" * 64, "2026-01-01T00:00:00Z"), _row("b" * 64, "T")]
        )
    with pytest.raises(InputError, match=f"epoch {'b' * 64}: time_utc 'T' is not a time"):
        A.upgrade(engine)
    assert A.current_revision(engine) == "0002"
    assert sorted(_times(engine)) == [("a" * 64, "2026-01-01T00:00:00Z"), ("b" * 64, "T")]
    engine.dispose()


@pytest.mark.parametrize("text", ["0001-01-01T00:30:00+01:00", "9999-12-31T23:30:00-01:00"])
def test_0003_stops_on_a_time_outside_the_years_of_utc(tmp_path, text):
    # Valid ISO 8601, but in UTC before year 1 or after 9999: refused in one line,
    # nothing rewritten, as for a text that is no time.
    engine = _engine(None, tmp_path)
    A.upgrade(engine, "0002")
    with engine.begin() as conn:
        conn.execute(
            _epochs.insert(), [_row("a" * 64, "2026-01-01T00:00:00+02:00"), _row("b" * 64, text)]
        )
    with pytest.raises(InputError, match=re.escape(f"epoch {'b' * 64}: time_utc '{text}'")):
        A.upgrade(engine)
    assert A.current_revision(engine) == "0002"
    assert sorted(_times(engine)) == [("a" * 64, "2026-01-01T00:00:00+02:00"), ("b" * 64, text)]
    engine.dispose()
