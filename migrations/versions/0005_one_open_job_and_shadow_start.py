"""one open job per house in the database; new houses wait in shadow for their own model

Revision ID: 0005
Revises: 0004

Open jobs that a race left beside an older open one of the same house are
ended as ``failed`` first (the oldest stays queued), so that the partial
unique index can be built over the existing rows.
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

OPEN = "status IN ('queued', 'running')"


def upgrade() -> None:
    op.execute(
        "UPDATE jobs SET status = 'failed', error = 'a second open job of its house' "
        f"WHERE {OPEN} AND id NOT IN (SELECT MIN(id) FROM jobs WHERE {OPEN} GROUP BY house_id)"
    )
    op.create_index(
        "uq_jobs_open_per_house",
        "jobs",
        ["house_id"],
        unique=True,
        sqlite_where=sa.text(OPEN),
        postgresql_where=sa.text(OPEN),
    )
    with op.batch_alter_table("houses") as batch:
        batch.add_column(
            sa.Column(
                "shadow_until_identified",
                sa.Boolean(),
                nullable=False,
                server_default=sa.false(),
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.drop_column("shadow_until_identified")
    op.drop_index("uq_jobs_open_per_house", table_name="jobs")
