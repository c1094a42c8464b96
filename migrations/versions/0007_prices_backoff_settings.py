"""prices per slot, learned back-offs per house and version; the back-off, peak and command
settings of a house; the setpoint a step sent and the power it expected

Revision ID: 0007
Revises: 0006

Houses stored before get the defaults of a new one: the back-off at its 95 % quantile,
no peak term, commands of power.
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

Seconds = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.add_column(
            sa.Column("backoff_quantile", sa.Float(), nullable=True, server_default="0.95")
        )
        batch.add_column(sa.Column("peak_weight_per_kw", sa.Float(), nullable=True))
        batch.add_column(
            sa.Column("command", sa.String(16), nullable=False, server_default="power")
        )
    # A nullable column: SQLite adds it in place, no copy of the steps' table.
    op.add_column("control_steps", sa.Column("setpoint_c", sa.Float(), nullable=True))
    op.add_column("control_steps", sa.Column("expected_w", sa.Float(), nullable=True))
    op.create_table(
        "prices",
        sa.Column(
            "house_id",
            sa.String(64),
            sa.ForeignKey("houses.id", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("slot_s", Seconds, nullable=False),
        sa.Column("price_per_kwh", sa.Float(), nullable=False),
        sa.Column("received_s", Seconds, nullable=False),
        sa.PrimaryKeyConstraint("house_id", "slot_s"),
    )
    op.create_table(
        "backoffs",
        sa.Column(
            "house_id",
            sa.String(64),
            sa.ForeignKey("houses.id", ondelete="CASCADE"),
            nullable=False,
        ),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("learned_s", Seconds, nullable=False),
        sa.Column("quantile", sa.Float(), nullable=False),
        sa.Column("by_lead_k", sa.JSON(), nullable=False),
        sa.Column("by_clock_k", sa.JSON(), nullable=True),
        sa.Column("readings", sa.Integer(), nullable=False),
        sa.Column("created_s", Seconds, nullable=False),
        sa.PrimaryKeyConstraint("house_id", "version"),
    )


def downgrade() -> None:
    op.drop_table("backoffs")
    op.drop_table("prices")
    with op.batch_alter_table("control_steps") as batch:
        batch.drop_column("expected_w")
        batch.drop_column("setpoint_c")
    with op.batch_alter_table("houses") as batch:
        batch.drop_column("command")
        batch.drop_column("peak_weight_per_kw")
        batch.drop_column("backoff_quantile")
