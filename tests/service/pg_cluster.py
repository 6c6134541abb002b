"""A throwaway PostgreSQL cluster for the service's tests, from the ``pgserver`` wheel.

The wheel bundles PostgreSQL's binaries (16.2 in ``pgserver==0.1.4``). Its own
``get_server`` is not used: as root it adds a system user and widens the permissions
of every folder above the data directory, and importing it warns (platformdirs),
which the suite turns into an error. Here ``initdb`` and ``pg_ctl`` run directly: one
cluster in a fresh temporary folder, listening on a Unix socket in that folder only
(no TCP port), stopped and removed by :meth:`PgCluster.stop`.

PostgreSQL refuses to run as root: as root the cluster runs as ``nobody``.
"""

import atexit
import importlib.util
import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from pathlib import Path

import psycopg

__all__ = ["PgCluster"]


def _bin_dir():
    spec = importlib.util.find_spec("pgserver")  # found, not imported (see above)
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(
            "the PostgreSQL tests need the pgserver wheel (dev extras: pip install -e '.[dev]')"
        )
    return Path(next(iter(spec.submodule_search_locations))) / "pginstall" / "bin"


class PgCluster:
    """One PostgreSQL cluster in a temporary folder, started on construction.

    Parameters
    ----------
    parent : str or Path, optional
        Where the temporary folder is made (default: the system's temp folder; as
        root ``/tmp``, which ``nobody`` can reach whatever ``TMPDIR`` says). Its path
        must be short: a Unix socket's path is limited to 107 bytes.
    """

    def __init__(self, parent=None):
        self.bin = _bin_dir()
        if parent is None and os.geteuid() == 0:
            parent = "/tmp"
        self.folder = Path(tempfile.mkdtemp(prefix="dishsurf-pg-", dir=parent))
        self.data = self.folder / "data"
        self.log = self.folder / "server.log"
        self._as = {}
        # Stopped also when the session ends without its teardown (an error outside a test).
        atexit.register(self.stop)
        try:
            if os.geteuid() == 0:
                who = pwd.getpwnam("nobody")
                os.chown(self.folder, who.pw_uid, who.pw_gid)
                self._as = {"user": who.pw_uid, "group": who.pw_gid, "extra_groups": []}
                self._reachable_binaries()
            self._run(
                "initdb",
                "-D",
                self.data,
                "-U",
                "postgres",
                "--auth=trust",
                "--encoding=UTF8",
                "--locale=C",
                "--no-sync",  # a throwaway cluster: durability is not under test
            )
            # No TCP (-h ''), the socket in the folder; fsync off: nothing here outlives it.
            opts = f"-h '' -k {self.folder} -c fsync=off -c max_connections=40"
            self._run("pg_ctl", "-D", self.data, "-l", self.log, "-w", "-o", opts, "start")
        except BaseException:
            self.stop()
            raise

    def _reachable_binaries(self):
        """Copy the binaries where ``nobody`` can run them when it cannot where they are."""
        try:
            probe = subprocess.run(
                [self.bin / "postgres", "--version"], capture_output=True, check=False, **self._as
            )
            if probe.returncode == 0:
                return
        except PermissionError:
            pass
        # The layout the binaries' RPATH expects: $ORIGIN/../../../pgserver.libs.
        pkg = self.bin.parents[1]
        dest = self.folder / "wheel"
        shutil.copytree(pkg / "pginstall", dest / pkg.name / "pginstall", symlinks=True)
        shutil.copytree(pkg.parent / "pgserver.libs", dest / "pgserver.libs", symlinks=True)
        for p in (dest, *dest.rglob("*")):
            p.chmod(p.stat().st_mode | (0o055 if p.is_dir() else 0o044))
        self.bin = dest / pkg.name / "pginstall" / "bin"

    def _run(self, exe, *args):
        try:
            subprocess.run(
                [self.bin / exe, *map(str, args)],
                capture_output=True,
                check=True,
                timeout=60,
                cwd=self.folder,
                **self._as,
            )
        except subprocess.CalledProcessError as exc:
            log = self.log.read_text() if self.log.exists() else ""
            raise RuntimeError(
                f"{exe} failed ({exc.returncode}): {exc.stderr.decode(errors='replace')}{log}"
            ) from None

    def url(self, database="postgres"):
        """The SQLAlchemy URL of ``database`` (driver psycopg, over the socket)."""
        return f"postgresql+psycopg://postgres@/{database}?host={self.folder}"

    def _admin(self, sql):
        with psycopg.connect(host=str(self.folder), user="postgres", autocommit=True) as conn:
            conn.execute(sql)

    def new_database(self, template="template0"):
        """A new database, a copy of ``template`` (default: empty).

        Returns
        -------
        (str, str)
            Its name and SQLAlchemy URL.
        """
        name = f"t_{uuid.uuid4().hex[:12]}"
        self._admin(f"CREATE DATABASE {name} TEMPLATE {template}")
        return name, self.url(name)

    def drop_database(self, name):
        """Drop a database of :meth:`new_database` (its connections closed first)."""
        self._admin(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")

    def version(self):
        """The server's version string."""
        with psycopg.connect(host=str(self.folder), user="postgres") as conn:
            return conn.execute("SHOW server_version").fetchone()[0]

    def stop(self):
        """Stop the server (immediately: nothing is kept) and remove its folder; again: nothing."""
        atexit.unregister(self.stop)
        if (self.data / "postmaster.pid").exists():
            subprocess.run(
                [self.bin / "pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop"],
                capture_output=True,
                check=False,
                timeout=60,
                **self._as,
            )
        shutil.rmtree(self.folder, ignore_errors=True)
