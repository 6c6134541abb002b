"""The archive: one database schema and content-addressed product folders.

Tables (SQLAlchemy Core; the same schema on SQLite, the default, and PostgreSQL):

* ``epochs``: one row per epoch taken from the inbox, keyed by its content id (the
  SHA-256 of its manifest), unique by its natural key (telescope, ``time_utc``), with
  its state: ``received -> processing -> archived | rejected`` (with a reason);
* ``measurements``: one row per archived epoch measured, with the product summary
  (``summary.json``) and the product folder, relative to the archive root;
* ``camera_health``: each camera's ``ok`` and reason, per measurement;
* ``timings``: each stage's time, per measurement;
* ``stroke_sets`` and ``alarms``: the hand-off (:mod:`dishsurf.service.handoff`);
* ``audit``: the HMAC-chained log (:mod:`dishsurf.service.audit`).

Products stay files: a measurement folder is moved to ``ROOT/products/ab/abcdef...``,
named by the SHA-256 of its files (:func:`tree_digest`), and the database holds its
path only. An epoch's frames are kept as ``ROOT/epochs/<content id>``.

SQLite runs in WAL mode with ``synchronous=FULL`` (a committed row survives a power
cut) and foreign keys on. PostgreSQL (driver psycopg 3) runs the same schema and the
same statements: times are canonical UTC text (:class:`UtcInstant`; no zone conversion), JSON
is text, booleans are the dialect's, products are files (no large binaries). Where the
two lock differently (SQLite the whole database at a transaction's first write,
PostgreSQL rows), the code does not rely on either: the audit chain takes its own lock
(:mod:`dishsurf.service.audit`), a claim updates only a row still ``received``, a
second insert of one epoch fails on its key. The schema is created and kept current by
alembic (:func:`upgrade`), whose revisions live in ``dishsurf/service/migrations``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from datetime import UTC, datetime
from pathlib import Path

import sqlalchemy as sa

from dishsurf.errors import InputError
from dishsurf.io.epoch import canonical_time_utc

__all__ = [
    "DATABASES",
    "EPOCH_STATES",
    "Archive",
    "UtcInstant",
    "database_url",
    "metadata",
    "open_archive",
    "tree_digest",
    "upgrade",
    "utc_now",
]

#: The epoch's states; ``archived`` and ``rejected`` are final.
EPOCH_STATES = ("received", "processing", "archived", "rejected")
STROKE_STATES = (
    "proposed",
    "dry-run-passed",
    "dry-run-failed",
    "applied",
    "verified",
    "verify-failed",
    "rolled-back",
)

metadata = sa.MetaData()


class UtcInstant(sa.types.TypeDecorator):
    """A time stored as its canonical UTC text (:func:`~dishsurf.io.epoch.canonical_time_utc`).

    Every value bound to the column, written or compared, is converted first: one
    instant has one text whatever offset it came with, and text order is time order
    (on SQLite and PostgreSQL alike). A time without an offset is refused.
    """

    impl = sa.String(40)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        """The canonical text of ``value``, a text or an aware datetime (None stays None)."""
        if isinstance(value, datetime):
            value = value.isoformat()  # an aware one keeps its offset, a naive one is refused
        return None if value is None else canonical_time_utc(value)

    def process_result_value(self, value, dialect):
        """The stored text as it is."""
        return value


epochs = sa.Table(
    "epochs",
    metadata,
    sa.Column("content_id", sa.String(64), primary_key=True),
    sa.Column("telescope", sa.String(200), nullable=False),
    # Revision 0003: the canonical UTC text of the acquisition time (see UtcInstant).
    sa.Column("time_utc", UtcInstant, nullable=False),
    sa.Column("elevation_deg", sa.Float),
    sa.Column("temperature_c", sa.Float),
    sa.Column("is_reference", sa.Boolean, nullable=False),
    sa.Column("state", sa.String(16), nullable=False),
    sa.Column("reason", sa.Text),
    sa.Column("folder", sa.Text, nullable=False),
    sa.Column("received_utc", sa.String(40), nullable=False),
    sa.Column("updated_utc", sa.String(40), nullable=False),
    # Revision 0002: how often a worker took it, so that an epoch that kills the
    # worker every time is rejected rather than taken forever.
    sa.Column("attempts", sa.Integer, nullable=False, server_default="0"),
    sa.UniqueConstraint("telescope", "time_utc", name="uq_epochs_natural_key"),
    sa.CheckConstraint(
        "state IN ('received', 'processing', 'archived', 'rejected')", name="ck_epochs_state"
    ),
)
# Revision 0002: the worker's queue is a scan by state.
sa.Index("ix_epochs_state_time", epochs.c.state, epochs.c.time_utc)

measurements = sa.Table(
    "measurements",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column(
        "epoch_id", sa.String(64), sa.ForeignKey("epochs.content_id"), nullable=False, unique=True
    ),
    sa.Column("reference_id", sa.String(64), sa.ForeignKey("epochs.content_id")),
    sa.Column("summary_json", sa.Text, nullable=False),
    sa.Column("product_folder", sa.Text, nullable=False),
    sa.Column("product_sha256", sa.String(64), nullable=False),
    sa.Column("created_utc", sa.String(40), nullable=False),
)

camera_health = sa.Table(
    "camera_health",
    metadata,
    sa.Column("measurement_id", sa.Integer, sa.ForeignKey("measurements.id"), primary_key=True),
    sa.Column("camera", sa.String(100), primary_key=True),
    sa.Column("ok", sa.Boolean, nullable=False),
    sa.Column("reason", sa.Text),
)

timings = sa.Table(
    "timings",
    metadata,
    sa.Column("measurement_id", sa.Integer, sa.ForeignKey("measurements.id"), primary_key=True),
    sa.Column("stage", sa.String(100), primary_key=True),
    sa.Column("seconds", sa.Float, nullable=False),
)

stroke_sets = sa.Table(
    "stroke_sets",
    metadata,
    sa.Column("sha256", sa.String(64), primary_key=True),
    sa.Column("epoch_id", sa.String(64), nullable=False),
    sa.Column("content_json", sa.Text, nullable=False),
    sa.Column("state", sa.String(20), nullable=False),
    sa.Column("dry_run_json", sa.Text),
    sa.Column("created_utc", sa.String(40), nullable=False),
    sa.Column("expires_utc", sa.String(40), nullable=False),
    sa.Column("applied_utc", sa.String(40)),
    sa.Column("verified_utc", sa.String(40)),
)

alarms = sa.Table(
    "alarms",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("time_utc", sa.String(40), nullable=False),
    sa.Column("kind", sa.String(40), nullable=False),
    sa.Column("message", sa.Text, nullable=False),
    sa.Column("cleared_utc", sa.String(40)),
)

audit = sa.Table(
    "audit",
    metadata,
    sa.Column("seq", sa.Integer, primary_key=True, autoincrement=False),
    sa.Column("time_utc", sa.String(40), nullable=False),
    sa.Column("actor", sa.String(100), nullable=False),
    sa.Column("action", sa.String(60), nullable=False),
    sa.Column("subject", sa.String(200), nullable=False),
    sa.Column("detail_json", sa.Text, nullable=False),
    sa.Column("prev_mac", sa.String(64), nullable=False),
    sa.Column("mac", sa.String(64), nullable=False),
)


def utc_now():
    """Now, UTC, ISO 8601 with microseconds and a ``Z``: sorts as text.

    The same canonical form as :class:`UtcInstant`'s.
    """
    return datetime.now(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")


def _sqlite_pragmas(dbapi_connection, _record):
    cur = dbapi_connection.cursor()
    # WAL: readers (the API) never block the worker's writes. FULL: every commit is
    # on disk before it returns, so a row the worker saw committed survives a power cut.
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=FULL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=10000")
    cur.close()


#: The databases the archive runs on: SQLAlchemy dialect and driver.
DATABASES = {"sqlite": "pysqlite", "postgresql": "psycopg"}


def database_url(url):
    """A database URL checked: SQLite or PostgreSQL through psycopg.

    Parameters
    ----------
    url : str
        ``sqlite:///PATH`` or ``postgresql+psycopg://USER[:PASSWORD]@HOST[:PORT]/DATABASE``
        (``postgresql://`` is taken as psycopg too; a Unix socket folder as
        ``?host=/run/postgresql``).

    Returns
    -------
    sqlalchemy.engine.URL

    Raises
    ------
    InputError
        Not a URL, or of another database or driver.
    """
    expected = "expected sqlite:///PATH or postgresql+psycopg://USER@HOST/DATABASE"
    try:
        parsed = sa.engine.make_url(url)
    except (sa.exc.ArgumentError, TypeError, AttributeError):
        raise InputError(f"database_url {url!r} is not a URL; {expected}") from None
    shown = parsed.render_as_string(hide_password=True)
    if parsed.drivername == "postgresql":
        parsed = parsed.set(drivername="postgresql+psycopg")
    if DATABASES.get(parsed.get_backend_name()) != parsed.get_driver_name():
        raise InputError(
            f"database_url {shown!r}: {parsed.drivername} is not supported; {expected}"
        )
    return parsed


def make_engine(url):
    """An engine for ``url`` (see :func:`database_url`), SQLite with its pragmas.

    Parameters
    ----------
    url : str
        A database URL.

    Returns
    -------
    sqlalchemy.engine.Engine
    """
    parsed = database_url(url)
    options = {}
    if parsed.get_backend_name() == "postgresql":
        # A server restarted under a running service: a dropped connection is noticed
        # and replaced when taken from the pool, not on the statement that needed it.
        options["pool_pre_ping"] = True
    engine = sa.create_engine(parsed, **options)
    if engine.dialect.name == "sqlite":
        sa.event.listen(engine, "connect", _sqlite_pragmas)
    return engine


def _alembic_config(connection):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(Path(__file__).parent / "migrations"))
    cfg.attributes["connection"] = connection
    return cfg


def upgrade(engine, revision="head"):
    """Migrate the database to ``revision`` (default: the newest).

    Parameters
    ----------
    engine : sqlalchemy.engine.Engine
        The archive's engine.
    revision : str
        An alembic revision ("head", "0001", ...).
    """
    from alembic import command

    _migrate(engine, command.upgrade, revision)


def _migrate(engine, step, revision):
    """Run an alembic command on a connection without a transaction of its own.

    On SQLite alembic then commits each revision on its own, so that a revision can
    turn foreign keys off (SQLite takes that only outside a transaction) for a table
    copy (:mod:`dishsurf.service.migrations.sqlite_foreign_keys`); the connection's
    setting is put back after. PostgreSQL runs the revisions in one transaction.
    """
    with engine.connect() as conn:
        sqlite = conn.dialect.name == "sqlite"
        fk = conn.exec_driver_sql("PRAGMA foreign_keys").scalar() if sqlite else None
        conn.commit()
        try:
            step(_alembic_config(conn), revision)
            conn.commit()
        finally:
            if sqlite:  # also after a failed revision: the pooled connection is reused
                conn.rollback()
                conn.exec_driver_sql(f"PRAGMA foreign_keys={'ON' if fk else 'OFF'}")


def downgrade(engine, revision):
    """Migrate the database down to ``revision`` ("base" drops every table)."""
    from alembic import command

    _migrate(engine, command.downgrade, revision)


def current_revision(engine):
    """The database's alembic revision, or None for an empty one."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def tree_digest(folder):
    """SHA-256 of a folder's files: each relative name and its SHA-256, sorted.

    Parameters
    ----------
    folder : str or Path
        The folder.

    Returns
    -------
    str
        64 hex digits; the same for the same files wherever the folder is.
    """
    folder = Path(folder)
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        fh = hashlib.sha256(path.read_bytes()).hexdigest()
        h.update(f"{path.relative_to(folder).as_posix()}\0{fh}\n".encode())
    return h.hexdigest()


def _fsync_dir(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class Archive:
    """The database and the folders under the archive root.

    Parameters
    ----------
    root : str or Path
        Archive root: ``epochs/``, ``products/``, ``staging/``, ``refused/``.
    url : str, optional
        Database URL; default SQLite ``ROOT/archive.sqlite``.
    migrate : bool
        Bring the schema to the newest revision (default).
    """

    def __init__(self, root, url=None, *, migrate=True):
        self.root = Path(root)
        for sub in ("epochs", "products", "staging", "refused"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.url = url or f"sqlite:///{self.root / 'archive.sqlite'}"
        self.engine = make_engine(self.url)
        if migrate:
            upgrade(self.engine)

    def close(self):
        """Release the database connections."""
        self.engine.dispose()

    # Folders ----------------------------------------------------------------------

    def epoch_folder(self, content_id):
        """Where an epoch's files are kept."""
        return self.root / "epochs" / content_id

    def staging_folder(self, name):
        """A scratch folder of this process (removed on the worker's start)."""
        return self.root / "staging" / name

    def store_products(self, folder):
        """Move a complete product folder to its content address.

        Parameters
        ----------
        folder : Path
            A complete folder (its marker written), under ``staging/``.

        Returns
        -------
        (str, str)
            The folder's digest and its path relative to the root.
        """
        digest = tree_digest(folder)
        rel = Path("products") / digest[:2] / digest
        dest = self.root / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        if dest.exists():
            # The same files are there already (content addressed): nothing to keep.
            shutil.rmtree(folder)
        else:
            os.replace(folder, dest)
            _fsync_dir(dest.parent)
        return digest, rel.as_posix()

    def sweep(self):
        """Remove what a killed process left: staging folders and unreferenced products.

        Called by the worker at its start, while no other worker runs.

        Returns
        -------
        int
            Folders removed.
        """
        removed = 0
        for p in (self.root / "staging").iterdir():
            shutil.rmtree(p, ignore_errors=True)
            removed += 1
        with self.engine.connect() as conn:
            kept = set(conn.scalars(sa.select(measurements.c.product_folder)))
        for shard in (self.root / "products").iterdir():
            for p in shard.iterdir():
                if p.relative_to(self.root).as_posix() not in kept:
                    shutil.rmtree(p, ignore_errors=True)
                    removed += 1
        return removed

    # Reads ------------------------------------------------------------------------

    def epoch(self, content_id):
        """An epoch's row as a dict, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(epochs).where(epochs.c.content_id == content_id))
            row = row.mappings().first()
        return None if row is None else dict(row)

    def epochs(self, *, state=None, limit=100):
        """Epoch rows, newest first, optionally of one state."""
        q = sa.select(epochs).order_by(epochs.c.time_utc.desc()).limit(limit)
        if state is not None:
            q = q.where(epochs.c.state == state)
        with self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    def measurement(self, content_id):
        """The measurement row of an epoch, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(measurements).where(measurements.c.epoch_id == content_id))
            row = row.mappings().first()
        return None if row is None else dict(row)

    def counts(self):
        """Epochs per state."""
        q = sa.select(epochs.c.state, sa.func.count()).group_by(epochs.c.state)
        with self.engine.connect() as conn:
            return dict.fromkeys(EPOCH_STATES, 0) | dict(conn.execute(q).all())


def open_archive(settings):
    """The archive of a :class:`~dishsurf.service.settings.Settings`, schema migrated."""
    return Archive(settings.root, settings.database_url)
