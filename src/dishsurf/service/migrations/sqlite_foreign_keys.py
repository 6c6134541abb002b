"""SQLite's foreign keys turned off around a revision's table copy (alembic batch mode).

A batch operation on SQLite copies a table, drops the old one and renames the copy.
With foreign keys on (the archive's engine turns them on), dropping a table that rows
of another table refer to fails. SQLite takes ``PRAGMA foreign_keys`` only outside a
transaction, which is why :func:`dishsurf.service.archive.upgrade` leaves alembic to
commit each revision on its own on SQLite.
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
    yield
    broken = bind.exec_driver_sql("PRAGMA foreign_key_check").all()
    if broken:
        raise InputError(f"{len(broken)} rows refer to nothing after the table copy")
    # Turning them on again here would be ignored too (the copy opened a transaction):
    # archive.upgrade and downgrade restore the connection's setting after the commit.
