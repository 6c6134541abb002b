"""SQLite's foreign keys turned off around a revision's table copy (alembic batch mode).

A batch operation on SQLite copies a table, drops the old one and renames the copy.
With foreign keys on (the archive's engine turns them on), dropping a table that rows
of another table refer to fails. SQLite takes ``PRAGMA foreign_keys`` only outside a
transaction, which is why :func:`dishsurf.service.archive.upgrade` leaves alembic to
commit each revision on its own on SQLite. The block then runs in one transaction of
its own: a check that fails after the copy rolls the copy back with it.
"""

import contextlib

from alembic import op

from dishsurf.errors import InputError


@contextlib.contextmanager
def foreign_keys_off():
    """Foreign keys off on SQLite for the block, and every row's references checked after.

    Raises
    ------
    InputError
        On SQLite inside a transaction already written to (the pragma would be
        ignored), or rows left referring to nothing by the block.
    """
    bind = op.get_bind()
    if bind.dialect.name != "sqlite":
        yield
        return
    bind.exec_driver_sql("PRAGMA foreign_keys=OFF")
    if bind.exec_driver_sql("PRAGMA foreign_keys").scalar():
        raise InputError(
            "SQLite foreign keys cannot be turned off inside a transaction; expected this "
            "revision run through dishsurf.service.archive.upgrade or downgrade"
        )
    # Python's sqlite3 opens its transaction at the first write of data, not at DDL:
    # without this no-op write the copy's CREATE TABLE would commit on its own, and a
    # failed check below would leave the copy behind for every later run to trip on.
    bind.exec_driver_sql("UPDATE alembic_version SET version_num = version_num")
    yield
    broken = bind.exec_driver_sql("PRAGMA foreign_key_check").all()
    if broken:
        raise InputError(f"{len(broken)} rows refer to nothing after the table copy")
    # Turning them on again here would be ignored too (the copy opened a transaction):
    # archive.upgrade and downgrade restore the connection's setting after the commit.
