"""Fixtures of the service's tests: a fresh archive, generic-small epochs.

Loaded as a plugin by tests/conftest.py (a conftest.py here would take the module name
``conftest`` from tests/conftest.py, which other tests import helpers from).

The archive is on SQLite unless a test asks for ``backend`` (parametrised over
:data:`~service.service_support.BACKENDS`): then one PostgreSQL cluster is started for
the session, on the first such test, and each test gets a database of its own.
"""

import pytest

from dishsurf.service.archive import Archive
from dishsurf.service.audit import AuditLog
from service.service_support import KEY, retime


@pytest.fixture(scope="session")
def pg_cluster():
    """A throwaway PostgreSQL cluster (pgserver's binaries), stopped and removed at the end."""
    from service.pg_cluster import PgCluster

    cluster = PgCluster()
    try:
        yield cluster
    finally:
        cluster.stop()


@pytest.fixture(scope="session")
def pg_migrated(pg_cluster):
    """The name of a database of the cluster migrated to the newest revision, to copy.

    A copy (CREATE DATABASE ... TEMPLATE) costs less than running alembic per test.
    """
    from dishsurf.service.archive import make_engine, upgrade

    name, url = pg_cluster.new_database()
    engine = make_engine(url)
    upgrade(engine)
    engine.dispose()  # a template is copied only while no one is connected to it
    return name


@pytest.fixture
def backend():
    """The archive's database: ``"sqlite"`` unless a test parametrises it."""
    return "sqlite"


@pytest.fixture
def database_url(backend, request):
    """A URL of a database of ``backend`` (None: the archive's default SQLite).

    Empty, but for a test of an ``archive``: then on PostgreSQL a copy of the migrated
    one (the archive's migration finds it current).
    """
    if backend == "sqlite":
        yield None
        return
    cluster = request.getfixturevalue("pg_cluster")
    template = "template0"
    if "archive" in request.fixturenames:
        template = request.getfixturevalue("pg_migrated")
    name, url = cluster.new_database(template)
    yield url
    cluster.drop_database(name)


@pytest.fixture
def archive(tmp_path, database_url):
    """A fresh archive under ``tmp_path/root`` (database of ``backend``) and its audit log."""
    a = Archive(tmp_path / "root", database_url)
    yield a, AuditLog(a.engine, KEY)
    a.close()


@pytest.fixture(scope="session")
def service_epochs(tmp_path_factory):
    """generic-small: a reference and two epochs, at distinct times a minute apart."""
    from cli.epochs_support import DEFORM, TEL, cli, ok

    d = tmp_path_factory.mktemp("service-epochs")
    ok(cli("simulate", "epoch", *TEL, "--reference", "--out", d / "ref"))
    for seed in (2, 3):
        args = ["--seed", seed, *DEFORM, "--reference-dir", d / "ref", "--out", d / f"e{seed}"]
        ok(cli("simulate", "epoch", *TEL, *args))
    for i, name in enumerate(("ref", "e2", "e3")):
        retime(d / name, f"2026-06-01T12:0{i}:00Z")
    return d
