"""Each model call keeps its reply's ``finish_reason``, so a reply cut at ``max_tokens`` can be told from one that
ended (calls stored before have none).

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-24
"""

import sqlalchemy as sa
from alembic import op

revision = "0013"
down_revision = "0012"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("llm_calls") as batch:
        batch.add_column(sa.Column("finish_reason", sa.String(32), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("llm_calls") as batch:
        batch.drop_column("finish_reason")
