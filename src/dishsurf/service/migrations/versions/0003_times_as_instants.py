"""Epoch times as instants: every ``epochs.time_utc`` rewritten to its canonical UTC text.

Before, the acquisition time was kept as received: ``2026-01-01T02:00:00+02:00`` and
``2026-01-01T00:00:00Z`` were two natural keys of one instant, and text order was not
time order across offsets. The code now stores ``YYYY-MM-DDTHH:MM:SS.ffffffZ``
(:class:`dishsurf.service.archive.UtcInstant`); this revision rewrites the rows kept
before it. A stored time without an offset is taken as UTC (the column promised UTC);
a text that is no time, or two epochs of one telescope at one instant, stop the
upgrade with the content ids named, nothing rewritten.

The downgrade leaves the rows as they are: canonical texts are ISO 8601 UTC times, as
revision 0002 expects; the texts as received are not kept.

Revision ID: 0003
Revises: 0002
"""

from datetime import UTC, datetime

import sqlalchemy as sa
from alembic import op

from dishsurf.errors import InputError

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

_epochs = sa.table("epochs", sa.column("content_id"), sa.column("telescope"), sa.column("time_utc"))


def _canonical(cid, text):
    """The canonical text of a stored time (frozen here: revisions do not follow the code)."""
    try:
        t = datetime.fromisoformat(text)
        # Inside the try: an offset that carries the instant past year 1 or 9999
        # (0001-01-01T00:30:00+01:00) overflows here.
        t = t.replace(tzinfo=UTC) if t.utcoffset() is None else t.astimezone(UTC)
    except (TypeError, ValueError, OverflowError):
        raise InputError(
            f"epoch {cid}: time_utc {text!r} is not a time in years 1 to 9999 UTC; "
            "expected ISO 8601 before 0003"
        ) from None
    return t.replace(tzinfo=None).isoformat(timespec="microseconds") + "Z"


def upgrade():
    bind = op.get_bind()
    rows = bind.execute(sa.select(_epochs.c.content_id, _epochs.c.telescope, _epochs.c.time_utc))
    new, seen = {}, {}
    for cid, telescope, text in rows.all():
        t = _canonical(cid, text)
        other = seen.setdefault((telescope, t), cid)
        if other != cid:
            raise InputError(
                f"epochs {other} and {cid} of telescope {telescope!r} are both at {t}; "
                "expected one epoch per instant: remove one before upgrading"
            )
        if t != text:
            new[cid] = t
    for cid, t in new.items():
        bind.execute(_epochs.update().where(_epochs.c.content_id == cid).values(time_utc=t))


def downgrade():
    pass
