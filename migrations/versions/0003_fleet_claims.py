"""a fleet on PostgreSQL: 64-bit seconds, job leases, step claims

Seconds since the epoch become BIGINT on PostgreSQL (``integer`` ends in
January 2038); SQLite's INTEGER is 64-bit already, and its tables are not
rebuilt for a type name. Jobs get the replica that runs them and a lease;
``step_claims`` holds a replica's claim on a house's step of one slot.

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

SECONDS = {
    "houses": ("window_start_s", "created_s"),
    "samples": ("time_s", "received_s"),
    "forecasts": ("time_s", "issued_s"),
    "overrides": ("start_s", "end_s"),
    "parameter_sets": ("training_start_s", "training_end_s", "created_s"),
    "control_steps": ("slot_s", "created_s"),
    "jobs": ("training_start_s", "training_end_s", "requested_s", "started_s", "finished_s"),
}
Seconds = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def _seconds_to(type_: sa.types.TypeEngine[int], existing: sa.types.TypeEngine[int]) -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, columns in SECONDS.items():
        for column in columns:
            op.alter_column(table, column, type_=type_, existing_type=existing)


def upgrade() -> None:
    _seconds_to(sa.BigInteger(), sa.Integer())
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("claimed_by", sa.String(length=64), nullable=True))
        batch.add_column(sa.Column("lease_expires_s", Seconds, nullable=True))
    op.create_table(
        "step_claims",
        sa.Column("house_id", sa.String(length=64), nullable=False),
        sa.Column("slot_s", Seconds, nullable=False),
        sa.Column("owner", sa.String(length=64), nullable=False),
        sa.Column("lease_expires_s", Seconds, nullable=False),
        sa.ForeignKeyConstraint(["house_id"], ["houses.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("house_id", "slot_s"),
    )
    op.create_index("ix_step_claims_slot_s", "step_claims", ["slot_s"], unique=False)


def downgrade() -> None:
    op.drop_index("ix_step_claims_slot_s", table_name="step_claims")
    op.drop_table("step_claims")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("lease_expires_s")
        batch.drop_column("claimed_by")
    _seconds_to(sa.Integer(), sa.BigInteger())
