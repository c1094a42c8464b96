"""what heats each house: resistance (COP 1), or a heat pump's datasheet

Revision ID: 0010
Revises: 0009

A house stored before is heated by resistance, as the paper's: the server default.
"""

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.add_column(
            sa.Column(
                "heat_source",
                sa.JSON(),
                nullable=False,
                server_default=sa.text("""'{"kind": "resistance"}'"""),
            )
        )


def downgrade() -> None:
    with op.batch_alter_table("houses") as batch:
        batch.drop_column("heat_source")
