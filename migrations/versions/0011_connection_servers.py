"""Each volunteer connection records the server process it is on (the key of the advisory lock that process holds on
PostgreSQL), so that the connections of a process that died are told apart from the live ones.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-19
"""

import sqlalchemy as sa
from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("volunteer_connections", sa.Column("server_key", sa.BigInteger(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("volunteer_connections") as batch:
        batch.drop_column("server_key")
