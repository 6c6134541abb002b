"""The worker's attempts per epoch, and an index for its queue (state, time).

An epoch that kills the worker each time it is measured would otherwise be taken
again forever; with ``attempts`` the worker rejects it after ``max_attempts``.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

from dishsurf.service.migrations.sqlite_foreign_keys import foreign_keys_off

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade():
    with op.batch_alter_table("epochs") as batch:
        batch.add_column(sa.Column("attempts", sa.Integer, nullable=False, server_default="0"))
        batch.create_index("ix_epochs_state_time", ["state", "time_utc"])


def downgrade():
    # The batch copy drops the epochs table, which measurements refer to.
    with foreign_keys_off(), op.batch_alter_table("epochs") as batch:
        batch.drop_index("ix_epochs_state_time")
        batch.drop_column("attempts")
