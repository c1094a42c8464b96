"""replicas: each live replica's lease, the membership that houses are shared over

A replica writes its row at start-up and renews its lease every third of
it; the live replicas are those whose lease has not ended. Each house
belongs to one of them by rendezvous hashing (docs/replicas.md).

Revision ID: 0006
Revises: 0005
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

Seconds = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    op.create_table(
        "replicas",
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("started_s", Seconds, nullable=False),
        sa.Column("lease_expires_s", Seconds, nullable=False),
        sa.PrimaryKeyConstraint("name"),
    )


def downgrade() -> None:
    op.drop_table("replicas")
