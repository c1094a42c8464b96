"""control steps: the verdict on the indoor reading, and the plan's fallback flags

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("control_steps") as batch:
        batch.add_column(sa.Column("reading", sa.String(length=16), nullable=True))
        batch.add_column(sa.Column("flags", sa.String(length=255), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("control_steps") as batch:
        batch.drop_column("flags")
        batch.drop_column("reading")
