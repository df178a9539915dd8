"""Indexes of the questions waiting (partial: ``status = 'pending'``), by id and by when the human model answers them:
with 10,000 waiting, a routing round read and sorted every one of them on PostgreSQL whenever the planner had no fresh
statistics of the table (a backlog just asked), where it now reads the few it offers.

Revision ID: 0018
Revises: 0017
Create Date: 2026-12-24
"""

import sqlalchemy as sa
from alembic import op

revision = "0018"
down_revision = "0017"
branch_labels = None
depends_on = None

INDEXES = {"ix_questions_pending": "id", "ix_questions_pending_model_after": "model_after"}


def upgrade() -> None:
    pending = sa.text("status = 'pending'")
    for name, column in INDEXES.items():
        op.create_index(name, "questions", [column], sqlite_where=pending, postgresql_where=pending)


def downgrade() -> None:
    for name in INDEXES:
        op.drop_index(name, "questions")
