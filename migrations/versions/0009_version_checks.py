"""each version's check of its fast path against the reference, by the settings it held for

Revision ID: 0009
Revises: 0008

A version stored before has none: its next build checks it, and stores the verdict.
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # A nullable column: SQLite adds it in place.
    op.add_column("parameter_sets", sa.Column("mpc_checks", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("parameter_sets") as batch:
        batch.drop_column("mpc_checks")
