"""the upper limit's learned back-off: a house setting and its stored margins

Revision ID: 0008
Revises: 0007

Houses stored before keep the upper limit as it was (no margin).
"""

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.add_column(
            sa.Column("backoff_upper", sa.Boolean(), nullable=False, server_default=sa.false())
        )
    # Nullable columns: SQLite adds them in place.
    op.add_column("backoffs", sa.Column("up_by_lead_k", sa.JSON(), nullable=True))
    op.add_column("backoffs", sa.Column("up_by_clock_k", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("backoffs") as batch:
        batch.drop_column("up_by_clock_k")
        batch.drop_column("up_by_lead_k")
    with op.batch_alter_table("houses") as batch:
        batch.drop_column("backoff_upper")
