"""houses: the MPC horizon and the re-identification's training days as settings

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.add_column(
            sa.Column("horizon_slots", sa.Integer(), nullable=False, server_default="96")
        )
        batch.add_column(sa.Column("training_days", sa.Float(), nullable=False, server_default="7"))


def downgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.drop_column("training_days")
        batch.drop_column("horizon_slots")
